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
}

impl Design {
    /// Reads a plan file.
    pub fn load(path: &Path) -> Result<Self, DesignError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| DesignError::Plan {
            path: p.clone(),
            message: crate::output::io_message(&e),
        })?;
        let d: Design = serde_json::from_str(&text).map_err(|e| DesignError::Plan {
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
        for (i, im) in d.images.iter().enumerate() {
            for (what, dir) in [("view", im.view), ("light", im.light)] {
                if !dir.is_in_hemisphere() {
                    return Err(DesignError::Plan {
                        path: p,
                        message: format!(
                            "image {i}: {what} ({:.2}, {:.2}) is not in the upper hemisphere",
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
        let text = serde_json::to_string_pretty(self).expect("a plan serialises");
        crate::output::write_atomically(path, |w| {
            use std::io::Write;
            w.write_all(text.as_bytes())
                .map_err(|e| crate::output::OutputError::Io {
                    path: path.display().to_string(),
                    message: crate::output::io_message(&e),
                })
        })?;
        Ok(())
    }
}

/// Turntable angles: the device's own and, with `step` > 0, every `step` degrees over
/// their range; sorted, duplicates (within 1e-9) removed.
pub fn turntable_angles(device: &Device, step: f64) -> Vec<f64> {
    let mut a = device.turntable.clone();
    if step > 0.0 && !a.is_empty() {
        let lo = a.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = a.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let n = ((hi - lo) / step).floor() as usize;
        a.extend((0..=n).map(|i| lo + step * i as f64));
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

/// The rows of `S U` per channel of each configuration (U and V empty for a mono one).
struct Rows {
    /// `[channel][config]`: the row (k_c long), or empty.
    rows: [Vec<Vec<f64>>; 3],
}

fn rows_of(
    basis: &Basis,
    configs: &[Configuration],
    rule: Interpolation,
) -> Result<Rows, SolveError> {
    let entries: Vec<Entry> = configs
        .iter()
        .enumerate()
        .map(|(i, c)| Entry {
            file: format!("configuration {i}"),
            kind: c.kind,
            view: c.view,
            light: c.light,
            mask: None,
        })
        .collect();
    let s = Sampling::with_rule(&entries, basis, rule)?;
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
        let mut g = Mat::<f64>::zeros(k, k);
        faer::linalg::matmul::matmul(
            g.as_mut(),
            faer::Accum::Replace,
            am.transpose(),
            am.as_ref(),
            1.0,
            Par::rayon(0),
        );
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
    let len = configs.len();
    (0..n.min(len)).map(|i| configs[i * len / n]).collect()
}

/// `n` of `configs` chosen at random (seeded).
pub fn random_subset(configs: &[Configuration], n: usize, seed: u64) -> Vec<Configuration> {
    let mut r = rand::rngs::StdRng::seed_from_u64(seed);
    let mut c = configs.to_vec();
    c.shuffle(&mut r);
    c.truncate(n);
    c
}

/// Seeds of the random baselines.
pub const RANDOM_SEEDS: [u64; 5] = [1, 2, 3, 4, 5];

/// Designs a capture plan for `basis` on `device`. `progress(done, total)` follows the
/// images chosen.
pub fn design(
    basis: &Basis,
    device: &Device,
    opts: &DesignOptions,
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
    // Candidates the basis's directions cover (the reconstruction refuses the others).
    let within = |d: Direction, set: &crate::directions::DirectionSet| {
        set.nearest(d)
            .is_some_and(|(_, a)| a.to_degrees() <= crate::directions::MAX_MAPPING_DEGREES)
    };
    let cands: Vec<PlannedImage> = candidates(device, opts.turntable_step_deg)
        .into_iter()
        .filter(|c| within(c.view, &basis.views) && within(c.light, &basis.lights))
        .collect();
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
    let rows = rows_of(basis, &configs, opts.sampling)?;
    let mut channels: Vec<Channel> = (0..3)
        .map(|c| Channel::prior(basis, c, opts.lambda.of(c)))
        .collect();
    let mut used = vec![false; cands.len()];
    let mut chosen = Vec::new();
    let mut spent = 0.0;
    let expected_count = (opts.budget).floor() as usize;
    loop {
        let best = (0..cands.len())
            .into_par_iter()
            .filter(|&i| !used[i] && spent + cost(cands[i].kind) <= opts.budget + 1e-9)
            .map(|i| {
                let g: f64 = (0..3).map(|c| channels[c].gain(&rows.rows[c][i])).sum();
                (i, g / cost(cands[i].kind))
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
        spent += cost(cands[i].kind);
        for (c, ch) in channels.iter_mut().enumerate() {
            ch.add(&rows.rows[c][i]);
        }
        chosen.push(cands[i]);
        progress(chosen.len(), expected_count.max(chosen.len()));
    }
    let chosen_configs: Vec<Configuration> = chosen.iter().map(|c| c.configuration()).collect();
    let expected = expected_error(basis, &chosen_configs, opts.lambda, opts.sampling)?;
    // The device's own configurations.
    let preset = device.configurations();
    let n = chosen.len();
    let at = |c: &[Configuration]| expected_error(basis, c, opts.lambda, opts.sampling);
    let preset_all = at(&preset)?;
    let (preset_thinned, preset_random_median) = if n < preset.len() {
        let mut randoms = RANDOM_SEEDS
            .iter()
            .map(|&s| at(&random_subset(&preset, n, s)))
            .collect::<Result<Vec<_>, _>>()?;
        randoms.sort_by(|a, b| a.total.total_cmp(&b.total));
        (
            Some(at(&thinned(&preset, n))?),
            Some(randoms[randoms.len() / 2]),
        )
    } else {
        (None, None)
    };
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
    })
}
