//! Sampling design: which measurement configurations a scanner should take for a material
//! class (`btfgpu design`, `docs/method.md#sampling-design`).
//!
//! The candidates are every camera x LED x turntable angle a device description allows,
//! with the turntable at its own angles and at finer steps over the same range. Under the
//! class model each configuration adds one row `a = S U` (interpolated sampling, as the
//! reconstruction uses) to the Y channel, and an rgb one also to U and V. A set of
//! configurations leaves each channel the posterior covariance
//! `sigma^2 (A^T A + lambda^2 I)^-1` ([`crate::solve::confidence`]), and the expected
//! squared error of the reconstruction, summed over every view-light row, is
//! `sigma^2 trace(U (A^T A + lambda^2 I)^-1 U^T)`. The design is greedy A-optimal: starting
//! from the prior alone it adds, one at a time, the unused candidate with the largest
//! reduction of that trace (summed over the channels it samples, equal noise per channel)
//! per unit of cost, by a rank-one (Sherman-Morrison) update, until the budget is spent.
//! A mono image costs 1 and an rgb image `rgb_cost` (default 1: the device takes either
//! with one exposure; set it higher where color takes several).
//!
//! With the class's training materials ([`design_with`]) the greedy step is
//! cross-validated instead: each material is left out in turn against a basis of the
//! others, and the step adds the candidate that most lowers the error of reconstructing
//! the left-out materials, so the part of a material outside the class model (which the
//! noise model does not see, and which dominates held-out errors) counts.

use crate::limits::MAX_CANDIDATES;
use std::path::Path;

use faer::linalg::solvers::DenseSolveCore;
use faer::{Mat, Par};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::basis::Basis;
use crate::capture::device::{Configuration, Device};
use crate::capture::{Entry, Kind};
use crate::directions::{Direction, Interpolation};
use crate::formats::dfmf::FactorizedBtf;
use crate::solve::{Lambda, Sampling, SolveError};

/// The `format` of a capture plan.
pub const PLAN_FORMAT: &str = "btfgpu-capture-plan";

/// Errors of the design.
#[derive(Debug, Error)]
pub enum DesignError {
    /// Settings that cannot be used.
    #[error("{0}")]
    Settings(String),
    /// The problem (mapping, weights) failed.
    #[error(transparent)]
    Solve(#[from] SolveError),
    /// A plan file could not be read.
    #[error("{path}: {message}")]
    Plan { path: String, message: String },
    /// The output is refused or failed.
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
}

/// Settings of [`design`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DesignOptions {
    /// Total cost to spend (images, when an rgb image costs 1).
    pub budget: f64,
    /// The Tikhonov weights the reconstruction will use.
    pub lambda: Lambda,
    /// The sampling the reconstruction will use.
    pub sampling: Interpolation,
    /// Finer turntable step, degrees, over the device's range (0: its own angles only).
    pub turntable_step_deg: f64,
    /// Cost of an rgb image (a mono one costs 1).
    pub rgb_cost: f64,
}

impl Default for DesignOptions {
    fn default() -> Self {
        Self {
            budget: 100.0,
            lambda: Lambda {
                luminance: 100.0,
                color: 10.0,
            },
            sampling: Interpolation::default(),
            turntable_step_deg: 5.0,
            rgb_cost: 1.0,
        }
    }
}

/// One configuration of a plan: which camera, LED and turntable angle, and the resulting
/// directions in the sample's frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlannedImage {
    /// Camera index in the device description.
    pub camera: usize,
    /// LED index in the device description.
    pub led: usize,
    /// Turntable angle, degrees.
    pub turntable_deg: f64,
    /// View direction, sample frame (degrees in the file).
    #[serde(with = "crate::directions::degrees")]
    pub view: Direction,
    /// Light direction, sample frame (degrees in the file).
    #[serde(with = "crate::directions::degrees")]
    pub light: Direction,
    /// Image kind.
    pub kind: Kind,
}

impl PlannedImage {
    /// As a configuration the simulator takes.
    pub fn configuration(&self) -> Configuration {
        Configuration {
            view: self.view,
            light: self.light,
            kind: self.kind,
        }
    }
}

/// Expected error of a set of configurations under the class model: per channel (Y, U, V),
/// the root mean over every view-light row of the predicted variance, in units of the
/// per-sample noise `sigma`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExpectedError {
    /// Per channel.
    pub channels: [f64; 3],
    /// The root of the mean of the three channels' mean variances.
    pub total: f64,
}

/// A comparison of the design with the device's own configurations.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Baselines {
    /// The device's own configuration count.
    pub preset_count: usize,
    /// All of the device's own configurations.
    pub preset_all: ExpectedError,
    /// As many of the device's own configurations as the design has, evenly thinned.
    pub preset_thinned: Option<ExpectedError>,
    /// As many chosen at random: the median total over the seeds (the seed of the median).
    pub preset_random_median: Option<ExpectedError>,
}

/// A capture plan (`DESIGN.json`): the configurations, in the order chosen.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Design {
    /// Always [`PLAN_FORMAT`].
    pub format: String,
    /// Always 1.
    pub version: u32,
    /// The device's name.
    pub device: String,
    /// The basis's materials.
    pub basis_materials: Vec<String>,
    /// The weights it was designed for.
    pub lambda: [f64; 2],
    /// The sampling it was designed for.
    pub sampling: Interpolation,
    /// The budget and the cost of an rgb image.
    pub budget: f64,
    /// Cost of an rgb image.
    pub rgb_cost: f64,
    /// Candidates considered.
    pub candidates: usize,
    /// The images to take.
    pub images: Vec<PlannedImage>,
    /// Their expected error.
    pub expected: ExpectedError,
    /// The device's own configurations at the same count.
    pub baselines: Baselines,
    /// How the images were chosen (plans written before this field: A-optimal).
    #[serde(default)]
    pub criterion: Criterion,
    /// With training materials: the cross-validated errors of the design and the
    /// baselines.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cross_validated: Option<CrossValidated>,
}

/// How a design chose its images.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Criterion {
    /// Greedy A-optimal under the class model's noise ([`design`]).
    #[default]
    AOptimal,
    /// Greedy on the left-out training materials' reconstruction error ([`design_with`]).
    CrossValidated,
}

/// Cross-validated errors: per channel the relative error `||U_f C - X_f|| / ||X_f||` of
/// the training materials, each reconstructed (noise-free, from the configurations'
/// interpolated samples of its own values) under a basis of the others, over every
/// view-light row and up to [`CV_TEXELS`] texels of each.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CrossValidated {
    /// The training materials, each left out in turn.
    pub training: Vec<String>,
    /// The design's.
    pub design: ExpectedError,
    /// All of the device's own configurations.
    pub preset_all: ExpectedError,
    /// The preset evenly thinned to the design's count.
    pub preset_thinned: Option<ExpectedError>,
    /// The median over [`RANDOM_SEEDS`] of as many chosen at random.
    pub preset_random_median: Option<ExpectedError>,
}

impl Design {
    /// Reads a plan file.
    pub fn load(path: &Path) -> Result<Self, DesignError> {
        let p = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| DesignError::Plan {
            path: p.clone(),
            message: crate::output::io_message(&e),
        })?;
        Self::parse(&bytes, &p)
    }

    /// Parses and checks a plan's bytes (format, version, images, directions); `path`
    /// names it in errors.
    pub fn parse(bytes: &[u8], path: &str) -> Result<Self, DesignError> {
        let p = path.to_string();
        let d: Design = serde_json::from_slice(bytes).map_err(|e| DesignError::Plan {
            path: p.clone(),
            message: format!("not a capture plan: {e}"),
        })?;
        if d.format != PLAN_FORMAT || d.version != 1 {
            return Err(DesignError::Plan {
                path: p,
                message: format!("format {:?} is not {PLAN_FORMAT} version 1", d.format),
            });
        }
        if d.images.is_empty() {
            return Err(DesignError::Plan {
                path: p,
                message: "the plan has no images".into(),
            });
        }
        if d.images.len() > crate::limits::MAX_IMAGES {
            return Err(DesignError::Plan {
                path: p,
                message: format!(
                    "{} images, more than the {} a capture may have",
                    d.images.len(),
                    crate::limits::MAX_IMAGES
                ),
            });
        }
        for (i, im) in d.images.iter().enumerate() {
            for (what, dir) in [("view", im.view), ("light", im.light)] {
                // The manifest's rule, so that a plan `capture --plan` takes makes a
                // capture `reconstruct` takes.
                if !crate::capture::in_hemisphere(dir) {
                    return Err(DesignError::Plan {
                        path: p,
                        message: format!(
                            "image {i}: {what} ({:.2}, {:.2}) is not in the sample hemisphere (theta in 0..=90 degrees)",
                            dir.to_degrees().0,
                            dir.to_degrees().1
                        ),
                    });
                }
            }
        }
        Ok(d)
    }

    /// The configurations to simulate or take.
    pub fn configurations(&self) -> Vec<Configuration> {
        self.images.iter().map(|i| i.configuration()).collect()
    }

    /// Writes the plan as JSON, atomically.
    pub fn save(&self, path: &Path) -> Result<(), DesignError> {
        crate::output::write_json(path, self)?;
        Ok(())
    }
}

/// With `step` > 0 (and turntable angles): the lowest angle and the number of steps
/// `n` to the highest, so the stepped angles are `lo + step * i` for `i` in `0..=n`
/// (`n` as f64, so a tiny step is counted before it is made).
fn turntable_steps(device: &Device, step: f64) -> Option<(f64, f64)> {
    let a = &device.turntable;
    if step > 0.0 && !a.is_empty() {
        let lo = a.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = a.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        Some((lo, ((hi - lo) / step).floor()))
    } else {
        None
    }
}

/// Turntable angles: the device's own and, with `step` > 0, every `step` degrees over
/// their range; sorted, duplicates (within 1e-9) removed.
pub fn turntable_angles(device: &Device, step: f64) -> Vec<f64> {
    let mut a = device.turntable.clone();
    if let Some((lo, n)) = turntable_steps(device, step) {
        a.extend((0..=n as usize).map(|i| lo + step * i as f64));
    }
    a.sort_by(f64::total_cmp);
    a.dedup_by(|x, y| (*x - *y).abs() < 1e-9);
    a
}

/// Every camera x LED x turntable candidate of a device.
pub fn candidates(device: &Device, step: f64) -> Vec<PlannedImage> {
    let mut out = Vec::new();
    for r in turntable_angles(device, step) {
        for (ci, cam) in device.cameras.iter().enumerate() {
            for (li, led) in device.lights.iter().enumerate() {
                out.push(PlannedImage {
                    camera: ci,
                    led: li,
                    turntable_deg: r,
                    view: cam.rotated_by_turntable(r.to_radians()),
                    light: Direction::from_degrees(led.theta, led.phi)
                        .rotated_by_turntable(r.to_radians()),
                    kind: led.kind,
                });
            }
        }
    }
    out
}

/// The candidates of a device ([`candidates`]) whose directions the basis covers (within
/// the reconstruction's mapping limit; it refuses the others).
pub fn usable_candidates(basis: &Basis, device: &Device, step: f64) -> Vec<PlannedImage> {
    let within = |d: Direction, set: &crate::directions::DirectionSet| {
        set.nearest(d)
            .is_some_and(|(_, a)| a.to_degrees() <= crate::directions::MAX_MAPPING_DEGREES)
    };
    candidates(device, step)
        .into_iter()
        .filter(|c| within(c.view, &basis.views) && within(c.light, &basis.lights))
        .collect()
}

/// The rows of `S U` per channel of each configuration (U and V empty for a mono one).
struct Rows {
    /// `[channel][config]`: the row (k_c long), or empty.
    rows: [Vec<Vec<f64>>; 3],
}

/// How the reconstruction would sample configurations on the basis's directions.
fn sampling_of(
    basis: &Basis,
    configs: &[Configuration],
    rule: Interpolation,
) -> Result<Sampling, SolveError> {
    let entries: Vec<Entry> = configs
        .iter()
        .enumerate()
        .map(|(i, c)| c.entry(format!("configuration {i}")))
        .collect();
    Sampling::with_rule(&entries, basis, rule)
}

fn rows_of(
    basis: &Basis,
    configs: &[Configuration],
    rule: Interpolation,
) -> Result<Rows, SolveError> {
    let s = sampling_of(basis, configs, rule)?;
    let mut rows: [Vec<Vec<f64>>; 3] = [vec![], vec![], vec![]];
    for (c, out) in rows.iter_mut().enumerate() {
        let u = basis.channels[c].u.as_ref();
        let k = u.ncols();
        *out = configs
            .iter()
            .enumerate()
            .map(|(i, cfg)| {
                if c > 0 && cfg.kind != Kind::Rgb {
                    return Vec::new();
                }
                let mut a = vec![0.0; k];
                for &(row, w) in &s.taps[i] {
                    for (j, x) in a.iter_mut().enumerate() {
                        *x += w * u[(row, j)];
                    }
                }
                a
            })
            .collect();
    }
    Ok(Rows { rows })
}

/// Per channel the state of the greedy design: `Sigma = (A^T A + lambda^2 I)^-1` and
/// `W = U^T U` (so the summed row variance is `trace(W Sigma)`).
struct Channel {
    sigma: Mat<f64>,
    w: Mat<f64>,
    rows: usize,
}

impl Channel {
    fn prior(basis: &Basis, c: usize, lambda: f64) -> Self {
        let u = basis.channels[c].u.as_ref();
        let k = u.ncols();
        let mut w = Mat::<f64>::zeros(k, k);
        faer::linalg::matmul::matmul(
            w.as_mut(),
            faer::Accum::Replace,
            u.transpose(),
            u,
            1.0,
            Par::rayon(0),
        );
        let l2 = (lambda * lambda).max(1e-300);
        Self {
            sigma: Mat::from_fn(k, k, |i, j| if i == j { 1.0 / l2 } else { 0.0 }),
            w,
            rows: u.nrows(),
        }
    }

    /// `Sigma a`.
    fn apply(&self, a: &[f64]) -> Vec<f64> {
        let k = a.len();
        (0..k)
            .map(|i| (0..k).map(|j| self.sigma[(i, j)] * a[j]).sum())
            .collect()
    }

    /// The reduction of `trace(W Sigma)` from adding row `a`.
    fn gain(&self, a: &[f64]) -> f64 {
        if a.is_empty() {
            return 0.0;
        }
        let s = self.apply(a);
        let denom = 1.0 + a.iter().zip(&s).map(|(x, y)| x * y).sum::<f64>();
        let mut num = 0.0;
        for (i, si) in s.iter().enumerate() {
            let t: f64 = s
                .iter()
                .enumerate()
                .map(|(j, sj)| self.w[(i, j)] * sj)
                .sum();
            num += si * t;
        }
        num / denom
    }

    fn add(&mut self, a: &[f64]) {
        if a.is_empty() {
            return;
        }
        let s = self.apply(a);
        let denom = 1.0 + a.iter().zip(&s).map(|(x, y)| x * y).sum::<f64>();
        let k = s.len();
        for i in 0..k {
            for j in 0..k {
                self.sigma[(i, j)] -= s[i] * s[j] / denom;
            }
        }
    }

    fn mean_variance(&self) -> f64 {
        let k = self.sigma.nrows();
        let mut t = 0.0;
        for i in 0..k {
            for j in 0..k {
                t += self.w[(i, j)] * self.sigma[(j, i)];
            }
        }
        t.max(0.0) / self.rows.max(1) as f64
    }
}

fn expected_of(v: [f64; 3]) -> ExpectedError {
    ExpectedError {
        channels: v.map(f64::sqrt),
        total: (v.iter().sum::<f64>() / 3.0).sqrt(),
    }
}

/// The expected error of a set of configurations under the class model (exact, from the
/// normal equations; [`ExpectedError`]).
pub fn expected_error(
    basis: &Basis,
    configs: &[Configuration],
    lambda: Lambda,
    rule: Interpolation,
) -> Result<ExpectedError, DesignError> {
    lambda.check()?;
    let rows = rows_of(basis, configs, rule)?;
    let mut v = [0.0; 3];
    for (c, out) in v.iter_mut().enumerate() {
        let l = lambda.of(c);
        let a: Vec<&Vec<f64>> = rows.rows[c].iter().filter(|r| !r.is_empty()).collect();
        let k = basis.channels[c].rank();
        let am = Mat::<f64>::from_fn(a.len(), k, |i, j| a[i][j]);
        let mut g = crate::solve::gram(am.as_ref(), am.as_ref());
        for j in 0..k {
            g[(j, j)] += l * l;
        }
        let sigma = g
            .llt(faer::Side::Lower)
            .map_err(|_| SolveError::Singular {
                channel: crate::basis::CHANNEL_NAMES[c],
                samples: a.len(),
                rank: k,
            })?
            .inverse();
        let mut ch = Channel::prior(basis, c, l);
        ch.sigma = sigma;
        *out = ch.mean_variance();
    }
    Ok(expected_of(v))
}

/// Evenly thinned: `n` of `configs` at indices `floor(i len / n)`.
pub fn thinned(configs: &[Configuration], n: usize) -> Vec<Configuration> {
    thinned_indices(configs.len(), n)
        .into_iter()
        .map(|i| configs[i])
        .collect()
}

/// The indices of [`thinned`].
pub fn thinned_indices(len: usize, n: usize) -> Vec<usize> {
    (0..n.min(len)).map(|i| i * len / n).collect()
}

/// `n` of `configs` chosen at random (seeded).
pub fn random_subset(configs: &[Configuration], n: usize, seed: u64) -> Vec<Configuration> {
    random_indices(configs.len(), n, seed)
        .into_iter()
        .map(|i| configs[i])
        .collect()
}

/// The indices of [`random_subset`]: a seeded shuffle of `0..len`, its first `n`.
pub fn random_indices(len: usize, n: usize, seed: u64) -> Vec<usize> {
    let mut r = rand::rngs::StdRng::seed_from_u64(seed);
    let mut c: Vec<usize> = (0..len).collect();
    c.shuffle(&mut r);
    c.truncate(n);
    c
}

/// Seeds of the random baselines.
pub const RANDOM_SEEDS: [u64; 5] = [1, 2, 3, 4, 5];

/// The preset baselines of a design of `n` images among `len` preset configurations,
/// scored by `score` (indices into the preset): all of them, evenly thinned to `n`, and
/// the median over [`RANDOM_SEEDS`] of `n` at random (the last two only when `n < len`).
#[allow(clippy::type_complexity)]
fn preset_baselines(
    len: usize,
    n: usize,
    score: impl Fn(&[usize]) -> Result<ExpectedError, DesignError>,
) -> Result<(ExpectedError, Option<ExpectedError>, Option<ExpectedError>), DesignError> {
    let all = score(&(0..len).collect::<Vec<_>>())?;
    if n >= len {
        return Ok((all, None, None));
    }
    let mut randoms = RANDOM_SEEDS
        .iter()
        .map(|&s| score(&random_indices(len, n, s)))
        .collect::<Result<Vec<_>, _>>()?;
    randoms.sort_by(|a, b| a.total.total_cmp(&b.total));
    let thin = score(&thinned_indices(len, n))?;
    Ok((all, Some(thin), Some(randoms[randoms.len() / 2])))
}

/// Designs a capture plan for `basis` on `device`. `progress(done, total)` follows the
/// images chosen.
pub fn design(
    basis: &Basis,
    device: &Device,
    opts: &DesignOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Design, DesignError> {
    design_with(basis, device, opts, &[], progress)
}

/// [`design`], cross-validated on the class's training materials when `training` has any
/// (at least 2): each step adds the candidate that most lowers the reconstruction error
/// of the training materials, each left out in turn against a basis of the others
/// (a greedy step per image), so the part of a material outside the class model, which
/// the noise model does not see, counts. The plan then also carries the cross-validated
/// errors of the design and of the preset baselines ([`CrossValidated`]).
pub fn design_with(
    basis: &Basis,
    device: &Device,
    opts: &DesignOptions,
    training: &[(String, FactorizedBtf)],
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Design, DesignError> {
    opts.lambda.check()?;
    if !(opts.rgb_cost.is_finite() && opts.rgb_cost > 0.0) {
        return Err(DesignError::Settings(format!(
            "the cost of an rgb image must be > 0, got {}",
            opts.rgb_cost
        )));
    }
    if !(opts.turntable_step_deg.is_finite() && opts.turntable_step_deg >= 0.0) {
        return Err(DesignError::Settings(format!(
            "the turntable step must be >= 0 degrees, got {}",
            opts.turntable_step_deg
        )));
    }
    // The candidate count before any candidate is made.
    let step = opts.turntable_step_deg;
    let stepped = turntable_steps(device, step).map_or(0.0, |(_, n)| n + 1.0);
    let angles = stepped + device.turntable.len() as f64;
    let count = angles * device.cameras.len() as f64 * device.lights.len() as f64;
    if count > MAX_CANDIDATES as f64 {
        return Err(DesignError::Settings(format!(
            "a turntable step of {step} degrees gives about {count:.3e} candidates ({angles:.3e} turntable angles x {} cameras x {} LEDs), more than the {MAX_CANDIDATES} a design weighs; use a larger --turntable-step",
            device.cameras.len(),
            device.lights.len()
        )));
    }
    let cands = usable_candidates(basis, device, opts.turntable_step_deg);
    let cost = |k: Kind| if k == Kind::Rgb { opts.rgb_cost } else { 1.0 };
    let total_cost: f64 = cands.iter().map(|c| cost(c.kind)).sum();
    if !(opts.budget.is_finite() && opts.budget >= 1.0) {
        return Err(DesignError::Settings(format!(
            "the budget must be at least 1 image, got {}",
            opts.budget
        )));
    }
    if opts.budget > total_cost + 1e-9 {
        return Err(DesignError::Settings(format!(
            "a budget of {} is more than all {} candidates of device {} cost ({}: {} turntable angles x {} cameras x {} LEDs); lower --budget or the turntable step",
            opts.budget,
            cands.len(),
            device.name,
            total_cost,
            turntable_angles(device, opts.turntable_step_deg).len(),
            device.cameras.len(),
            device.lights.len()
        )));
    }
    let configs: Vec<Configuration> = cands.iter().map(|c| c.configuration()).collect();
    let costs: Vec<f64> = cands.iter().map(|c| cost(c.kind)).collect();
    let preset = device.configurations();
    let (chosen, cross_validated) = if training.is_empty() {
        (
            greedy_a_optimal(basis, &configs, &costs, opts, progress)?,
            None,
        )
    } else {
        let [f, fp]: [Folds; 2] = folds(
            basis,
            training,
            &[&configs, &preset],
            opts.lambda,
            opts.sampling,
        )?
        .try_into()
        .unwrap_or_else(|_| unreachable!("one Folds per set"));
        let chosen = greedy_cross_validated(&mut f.clone(), &costs, opts.budget, progress);
        let (all, thin, random) = preset_baselines(preset.len(), chosen.len(), |idx| {
            Ok(cross_validated_error(&fp, idx))
        })?;
        let cv = CrossValidated {
            training: training.iter().map(|(name, _)| name.clone()).collect(),
            design: cross_validated_error(&f, &chosen),
            preset_all: all,
            preset_thinned: thin,
            preset_random_median: random,
        };
        (chosen, Some(cv))
    };
    let chosen: Vec<PlannedImage> = chosen.iter().map(|&i| cands[i]).collect();
    let chosen_configs: Vec<Configuration> = chosen.iter().map(|c| c.configuration()).collect();
    let expected = expected_error(basis, &chosen_configs, opts.lambda, opts.sampling)?;
    // The device's own configurations.
    let (preset_all, preset_thinned, preset_random_median) =
        preset_baselines(preset.len(), chosen.len(), |idx| {
            let c: Vec<Configuration> = idx.iter().map(|&i| preset[i]).collect();
            expected_error(basis, &c, opts.lambda, opts.sampling)
        })?;
    Ok(Design {
        format: PLAN_FORMAT.into(),
        version: 1,
        device: device.name.clone(),
        basis_materials: basis.materials.clone(),
        lambda: [opts.lambda.luminance, opts.lambda.color],
        sampling: opts.sampling,
        budget: opts.budget,
        rgb_cost: opts.rgb_cost,
        candidates: cands.len(),
        images: chosen,
        expected,
        baselines: Baselines {
            preset_count: preset.len(),
            preset_all,
            preset_thinned,
            preset_random_median,
        },
        criterion: if training.is_empty() {
            Criterion::AOptimal
        } else {
            Criterion::CrossValidated
        },
        cross_validated,
    })
}

/// Greedy A-optimal selection among `configs` (costs per configuration) within the
/// budget: indices in the order chosen.
fn greedy_a_optimal(
    basis: &Basis,
    configs: &[Configuration],
    costs: &[f64],
    opts: &DesignOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Vec<usize>, DesignError> {
    let rows = rows_of(basis, configs, opts.sampling)?;
    let mut channels: Vec<Channel> = (0..3)
        .map(|c| Channel::prior(basis, c, opts.lambda.of(c)))
        .collect();
    let mut used = vec![false; configs.len()];
    let mut chosen = Vec::new();
    let mut spent = 0.0;
    let expected_count = (opts.budget).floor() as usize;
    loop {
        let best = (0..configs.len())
            .into_par_iter()
            .filter(|&i| !used[i] && spent + costs[i] <= opts.budget + 1e-9)
            .map(|i| {
                let g: f64 = (0..3).map(|c| channels[c].gain(&rows.rows[c][i])).sum();
                (i, g / costs[i])
            })
            .reduce_with(|a, b| {
                if b.1 > a.1 || (b.1 == a.1 && b.0 < a.0) {
                    b
                } else {
                    a
                }
            });
        let Some((i, _)) = best else { break };
        used[i] = true;
        spent += costs[i];
        for (c, ch) in channels.iter_mut().enumerate() {
            ch.add(&rows.rows[c][i]);
        }
        chosen.push(i);
        progress(chosen.len(), expected_count.max(chosen.len()));
    }
    Ok(chosen)
}

/// Texels of each training material the cross-validated design scores (evenly strided).
pub const CV_TEXELS: usize = 256;

/// One left-out training material under the basis of the others, one channel: the state of
/// its reconstruction from the configurations chosen so far (`docs/method.md#sampling-design`).
#[derive(Clone)]
struct Fold {
    /// Candidate rows of `S U_f` (cands x k).
    a: Mat<f64>,
    /// The material's values at the candidates (cands x T).
    y: Mat<f64>,
    /// `U_f^T U_f`.
    g: Mat<f64>,
    /// `(A^T A + lambda^2 I)^-1`.
    m: Mat<f64>,
    /// The coefficients (k x T).
    c: Mat<f64>,
    /// `R^T U_f` for the residual `R = U_f C - X` (T x k).
    q: Mat<f64>,
    /// `||R||^2`.
    err: f64,
    /// `||X||^2` (the error with no configuration).
    err0: f64,
}

impl Fold {
    fn new(
        u: faer::MatRef<'_, f64>,
        x: faer::MatRef<'_, f64>,
        taps: &[crate::directions::Weights],
        lambda: f64,
    ) -> Self {
        use faer::linalg::matmul::matmul;
        let (k, t) = (u.ncols(), x.ncols());
        let n = taps.len();
        let mut a = Mat::<f64>::zeros(n, k);
        let mut y = Mat::<f64>::zeros(n, t);
        for (i, tp) in taps.iter().enumerate() {
            for &(row, w) in tp {
                for j in 0..k {
                    a[(i, j)] += w * u[(row, j)];
                }
                for j in 0..t {
                    y[(i, j)] += w * x[(row, j)];
                }
            }
        }
        let mut g = Mat::<f64>::zeros(k, k);
        matmul(
            g.as_mut(),
            faer::Accum::Replace,
            u.transpose(),
            u,
            1.0,
            Par::Seq,
        );
        // Q = R^T U with R = -X before any configuration.
        let mut q = Mat::<f64>::zeros(t, k);
        matmul(
            q.as_mut(),
            faer::Accum::Replace,
            x.transpose(),
            u,
            -1.0,
            Par::Seq,
        );
        let err0 = x.squared_norm_l2();
        let l2 = (lambda * lambda).max(1e-300);
        Self {
            a,
            y,
            g,
            m: Mat::from_fn(k, k, |i, j| if i == j { 1.0 / l2 } else { 0.0 }),
            c: Mat::zeros(k, t),
            q,
            err: err0,
            err0,
        }
    }

    /// `(s = M a, d = 1 + a^T s, r = y - C^T a)` of candidate `i`.
    fn step(&self, i: usize) -> (Vec<f64>, f64, Vec<f64>) {
        let (k, t) = (self.c.nrows(), self.c.ncols());
        let a = self.a.row(i);
        let s: Vec<f64> = (0..k)
            .map(|p| (0..k).map(|j| self.m[(p, j)] * a[j]).sum())
            .collect();
        let d = 1.0 + (0..k).map(|j| a[j] * s[j]).sum::<f64>();
        let r: Vec<f64> = (0..t)
            .map(|tt| self.y[(i, tt)] - (0..k).map(|j| self.c[(j, tt)] * a[j]).sum::<f64>())
            .collect();
        (s, d, r)
    }

    /// The change of `||R||^2` ([`Fold::delta_of`]) of every candidate at once, from four
    /// products: `S = A M` (rows `s_i`), the residuals `Y - A C` (rows `r_i`), `S Q^T`
    /// (rows `Q s_i`) and `S G`.
    fn deltas(&self) -> Vec<f64> {
        use faer::linalg::matmul::matmul;
        use faer::Accum;
        let (n, k, t) = (self.a.nrows(), self.a.ncols(), self.c.ncols());
        let mut s = Mat::<f64>::zeros(n, k);
        matmul(
            s.as_mut(),
            Accum::Replace,
            self.a.as_ref(),
            self.m.as_ref(),
            1.0,
            Par::Seq,
        );
        let mut r = self.y.clone();
        matmul(
            r.as_mut(),
            Accum::Add,
            self.a.as_ref(),
            self.c.as_ref(),
            -1.0,
            Par::Seq,
        );
        let mut qs = Mat::<f64>::zeros(n, t);
        matmul(
            qs.as_mut(),
            Accum::Replace,
            s.as_ref(),
            self.q.transpose(),
            1.0,
            Par::Seq,
        );
        let mut sg = Mat::<f64>::zeros(n, k);
        matmul(
            sg.as_mut(),
            Accum::Replace,
            s.as_ref(),
            self.g.as_ref(),
            1.0,
            Par::Seq,
        );
        (0..n)
            .map(|i| {
                let d = 1.0 + (0..k).map(|j| self.a[(i, j)] * s[(i, j)]).sum::<f64>();
                let gs: f64 = (0..k).map(|j| sg[(i, j)] * s[(i, j)]).sum();
                let rr: f64 = (0..t).map(|j| r[(i, j)] * r[(i, j)]).sum();
                let rqs: f64 = (0..t).map(|j| r[(i, j)] * qs[(i, j)]).sum();
                2.0 * rqs / d + gs * rr / (d * d)
            })
            .collect()
    }

    /// The change of `||R||^2` from adding candidate `i` (one at a time: the unit test's
    /// reference for [`Fold::deltas`]).
    #[cfg(test)]
    fn delta(&self, i: usize) -> f64 {
        let (s, d, r) = self.step(i);
        let gs = self.g_times(&s);
        self.delta_of(&s, d, &r, &gs)
    }

    /// `G s`.
    fn g_times(&self, s: &[f64]) -> Vec<f64> {
        let k = s.len();
        (0..k)
            .map(|p| (0..k).map(|j| self.g[(p, j)] * s[j]).sum())
            .collect()
    }

    /// The change of `||R||^2` from adding a candidate, from its `(s, d, r)` of
    /// [`Fold::step`] and `G s`: with `C' = C + s r^T / d`, `R' = R + (U s) r^T / d`, so
    /// the change is `2 r^T Q s / d + (s^T G s) |r|^2 / d^2`.
    fn delta_of(&self, s: &[f64], d: f64, r: &[f64], gs: &[f64]) -> f64 {
        let sgs: f64 = s.iter().zip(gs).map(|(a, b)| a * b).sum();
        let rr: f64 = r.iter().map(|x| x * x).sum();
        let rqs: f64 = r
            .iter()
            .enumerate()
            .map(|(tt, rt)| {
                rt * s
                    .iter()
                    .enumerate()
                    .map(|(j, sj)| self.q[(tt, j)] * sj)
                    .sum::<f64>()
            })
            .sum();
        2.0 * rqs / d + sgs * rr / (d * d)
    }

    fn add(&mut self, i: usize) {
        let (s, d, r) = self.step(i);
        let gs = self.g_times(&s);
        let delta = self.delta_of(&s, d, &r, &gs);
        // M -= s s^T / d, C += s r^T / d, Q += r (G s)^T / d.
        for (p, sp) in s.iter().enumerate() {
            for (j, sj) in s.iter().enumerate() {
                self.m[(p, j)] -= sp * sj / d;
            }
            for (tt, rt) in r.iter().enumerate() {
                self.c[(p, tt)] += sp * rt / d;
            }
        }
        for (tt, rt) in r.iter().enumerate() {
            for (j, g) in gs.iter().enumerate() {
                self.q[(tt, j)] += rt * g / d;
            }
        }
        self.err = (self.err + delta).max(0.0);
    }
}

/// The training materials of a class, each left out in turn against the basis of the
/// others, for `greedy_cross_validated` and `cross_validated_error`.
#[derive(Clone)]
struct Folds {
    /// `[fold][channel]`.
    folds: Vec<[Fold; 3]>,
    kinds: Vec<Kind>,
}

/// Sets up the folds for each set of configurations in `sets`: for each of `materials`
/// (at least 2, on the basis's directions), a basis of the others at the basis's ranks
/// (capped by what they support), learned once for all sets, and the material's values at
/// up to [`CV_TEXELS`] texels mapped through each set's taps (the basis's sampling; U and
/// V only for rgb configurations). A fold's basis and values are dropped once its states
/// are built, so only the states stay in memory.
fn folds(
    basis: &Basis,
    materials: &[(String, FactorizedBtf)],
    sets: &[&[Configuration]],
    lambda: Lambda,
    rule: Interpolation,
) -> Result<Vec<Folds>, DesignError> {
    use crate::basis::{BasisLearner, Ranks};
    if materials.len() < 2 {
        return Err(DesignError::Settings(format!(
            "a cross-validated design needs at least 2 training materials, got {}",
            materials.len()
        )));
    }
    for (name, btf) in materials {
        if btf.color_model != crate::color::COLOR_MODEL_LOG_YUV || btf.channels.len() != 3 {
            return Err(DesignError::Settings(format!(
                "training material {name}: color model {} with {} channels; the design needs color model 11 (log Y, U/Y, V/Y) with 3",
                btf.color_model,
                btf.channels.len()
            )));
        }
        for (what, ours, theirs) in [
            ("view", &basis.views, &btf.views),
            ("light", &basis.lights, &btf.lights),
        ] {
            crate::basis::directions_match(ours, theirs).map_err(|detail| {
                DesignError::Settings(format!(
                    "training material {name}: its {what} directions are not the basis's: {detail}"
                ))
            })?;
        }
    }
    // Per set and channel, each configuration's taps.
    let taps = sets
        .iter()
        .map(|configs| {
            let s = sampling_of(basis, configs, rule)?;
            Ok([0, 1, 2].map(|c| {
                s.taps
                    .iter()
                    .zip(configs.iter())
                    .map(|(tp, cfg)| {
                        if c > 0 && cfg.kind != Kind::Rgb {
                            Vec::new()
                        } else {
                            tp.clone()
                        }
                    })
                    .collect::<Vec<crate::directions::Weights>>()
            }))
        })
        .collect::<Result<Vec<_>, DesignError>>()?;
    let ranks = Ranks([0, 1, 2].map(|c| basis.channels[c].rank()));
    // [fold][set]
    let per_fold = (0..materials.len())
        .into_par_iter()
        .map(|f| {
            let mut l = BasisLearner::new(Par::Seq);
            for (i, (name, btf)) in materials.iter().enumerate() {
                if i != f {
                    l.add(name, btf).map_err(|e| {
                        DesignError::Settings(format!("training material {name}: {e}"))
                    })?;
                }
            }
            let (b, _) = l.finish(ranks).map_err(|e| {
                DesignError::Settings(format!("the fold basis without {}: {e}", materials[f].0))
            })?;
            let btf = &materials[f].1;
            let texels = btf.texels();
            let t = texels.min(CV_TEXELS);
            let pick: Vec<usize> = (0..t).map(|i| i * texels / t).collect();
            let xs = [0, 1, 2].map(|c| {
                let ch = &btf.channels[c];
                Mat::<f64>::from_fn(btf.rows(), t, |r, j| ch.value(r, pick[j]))
            });
            Ok(taps
                .iter()
                .map(|tp| {
                    [0, 1, 2].map(|c| {
                        Fold::new(
                            b.channels[c].u.as_ref(),
                            xs[c].as_ref(),
                            &tp[c],
                            lambda.of(c),
                        )
                    })
                })
                .collect::<Vec<_>>())
        })
        .collect::<Result<Vec<_>, DesignError>>()?;
    let mut out: Vec<Folds> = sets
        .iter()
        .map(|configs| Folds {
            folds: Vec::with_capacity(materials.len()),
            kinds: configs.iter().map(|c| c.kind).collect(),
        })
        .collect();
    for fold in per_fold {
        for (o, f) in out.iter_mut().zip(fold) {
            o.folds.push(f);
        }
    }
    Ok(out)
}

impl Folds {
    /// The relative error (per channel `||R|| / ||X||` over all folds, and their mean
    /// square root) of the reconstructions so far.
    pub fn error(&self) -> ExpectedError {
        let v: [f64; 3] = [0, 1, 2].map(|c| {
            let (e, e0) = self
                .folds
                .iter()
                .fold((0.0, 0.0), |(e, e0), f| (e + f[c].err, e0 + f[c].err0));
            e / e0.max(1e-300)
        });
        expected_of(v)
    }

    /// Per candidate, the decrease of the summed relative squared error from adding it
    /// (the folds and channels side by side; a mono candidate's U and V rows are zero,
    /// so it gains nothing there).
    fn gains(&self, e0: &[f64; 3]) -> Vec<f64> {
        let parts: Vec<(usize, Vec<f64>)> = self
            .folds
            .par_iter()
            .flat_map(|f| f.par_iter().enumerate().map(|(c, ch)| (c, ch.deltas())))
            .collect();
        let mut g = vec![0.0; self.kinds.len()];
        for (c, d) in parts {
            for (gi, di) in g.iter_mut().zip(d) {
                *gi -= di / e0[c];
            }
        }
        g
    }

    fn add(&mut self, i: usize) {
        let channels = if self.kinds[i] == Kind::Rgb { 3 } else { 1 };
        for f in &mut self.folds {
            for ch in f.iter_mut().take(channels) {
                ch.add(i);
            }
        }
    }

    fn e0(&self) -> [f64; 3] {
        [0, 1, 2].map(|c| {
            self.folds
                .iter()
                .map(|f| f[c].err0)
                .sum::<f64>()
                .max(1e-300)
        })
    }
}

/// The cross-validated error of configurations `chosen` (indices into the configurations
/// the folds were set up with), from a fresh copy of the folds' prior state.
fn cross_validated_error(folds: &Folds, chosen: &[usize]) -> ExpectedError {
    let mut f = folds.clone();
    for &i in chosen {
        f.add(i);
    }
    f.error()
}

/// Greedy cross-validated design: like [`design`], but each step adds the candidate that
/// most lowers the reconstruction error of the class's own training materials, each left
/// out in turn against a basis of the others, so the material's part outside the class
/// model (which the noise model does not see) counts. Returns the indices into `configs`.
fn greedy_cross_validated(
    folds: &mut Folds,
    costs: &[f64],
    budget: f64,
    progress: &mut dyn FnMut(usize, usize),
) -> Vec<usize> {
    let e0 = folds.e0();
    let n = costs.len();
    let mut used = vec![false; n];
    let mut chosen = Vec::new();
    let mut spent = 0.0;
    let expected = budget.floor() as usize;
    loop {
        if !(0..n).any(|i| !used[i] && spent + costs[i] <= budget + 1e-9) {
            break;
        }
        let gains = folds.gains(&e0);
        let best = (0..n)
            .filter(|&i| !used[i] && spent + costs[i] <= budget + 1e-9)
            .map(|i| (i, gains[i] / costs[i]))
            .reduce(|a, b| if b.1 > a.1 { b } else { a });
        let Some((i, _)) = best else { break };
        used[i] = true;
        spent += costs[i];
        folds.add(i);
        chosen.push(i);
        progress(chosen.len(), expected.max(chosen.len()));
    }
    chosen
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The rank-one updates of a fold equal the direct Tikhonov solve from the chosen
    /// rows, and each predicted change of the error is the change that adding makes.
    #[test]
    fn fold_updates_match_the_direct_solve() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let (rows, k, t) = (30, 5, 7);
        let u = Mat::<f64>::from_fn(rows, k, |_, _| rng.random::<f64>() - 0.5);
        let x = Mat::<f64>::from_fn(rows, t, |_, _| rng.random::<f64>() - 0.5);
        // Candidates: single rows, and one interpolated between two.
        let mut taps: Vec<crate::directions::Weights> =
            (0..12).map(|i| vec![(2 * i, 1.0)]).collect();
        taps.push(vec![(3, 0.25), (4, 0.75)]);
        let lambda = 0.7;
        let mut f = Fold::new(u.as_ref(), x.as_ref(), &taps, lambda);
        let mut chosen = Vec::new();
        for &i in &[12usize, 0, 5, 7, 3, 11] {
            let before = f.err;
            let predicted = f.delta(i);
            let all = f.deltas();
            for (j, dj) in all.iter().enumerate() {
                assert!((dj - f.delta(j)).abs() < 1e-10, "candidate {j}");
            }
            f.add(i);
            chosen.push(i);
            assert!((f.err - (before + predicted)).abs() < 1e-9);
            // Direct: A = rows of the chosen taps, C = (A^T A + l^2 I)^-1 A^T Y.
            let a = Mat::<f64>::from_fn(chosen.len(), k, |r, j| {
                taps[chosen[r]]
                    .iter()
                    .map(|&(row, w)| w * u[(row, j)])
                    .sum()
            });
            let y = Mat::<f64>::from_fn(chosen.len(), t, |r, j| {
                taps[chosen[r]]
                    .iter()
                    .map(|&(row, w)| w * x[(row, j)])
                    .sum()
            });
            let mut g = a.transpose() * &a;
            for j in 0..k {
                g[(j, j)] += lambda * lambda;
            }
            let c = g.llt(faer::Side::Lower).unwrap().inverse() * (a.transpose() * &y);
            let err = (&u * &c - &x).squared_norm_l2();
            assert!((f.c.as_ref() - c.as_ref()).norm_max() < 1e-10);
            assert!(
                (f.err - err).abs() < 1e-9 * err.max(1.0),
                "{} vs {err}",
                f.err
            );
        }
    }
}
