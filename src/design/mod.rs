//! Sampling design: which measurement configurations a scanner should take for a material
//! class (`btfgpu design`, `docs/method.md#sampling-design`).
//!
//! The candidates are every camera x LED x turntable angle a device description allows,
//! with the turntable at its own angles and at finer steps over the same range. Under the
//! class model each configuration adds one row `a = S U` (interpolated sampling, as the
//! reconstruction uses) to the Y channel, and an rgb one also to U and V. A set of
//! configurations leaves each channel the posterior covariance
//! `sigma^2 (A^T A + lambda^2 I)^-1` ([`crate::solve::confidence`](mod@crate::solve::confidence)), and the expected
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
use crate::directions::{Direction, SamplingRule};
use crate::formats::dfmf::FactorizedBtf;
use crate::solve::{Lambda, SampleMap, SolveError};

mod a_optimal;
mod cross_validated;

pub(crate) use a_optimal::expected_error;
use a_optimal::{greedy_a_optimal, sampling_of};
pub use cross_validated::CV_TEXELS;
use cross_validated::{cross_validated_error, folds, greedy_cross_validated, Folds};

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
    /// A fold's basis (cross-validated design) could not be learned.
    #[error("{what}")]
    Basis {
        /// Which material or fold.
        what: String,
        /// Why.
        #[source]
        source: crate::basis::BasisError,
    },
}

/// Settings of [`design`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DesignOptions {
    /// Total cost to spend (images, when an rgb image costs 1).
    pub budget: f64,
    /// The Tikhonov weights the reconstruction will use.
    pub lambda: Lambda,
    /// The sampling the reconstruction will use.
    pub sampling: SamplingRule,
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
            sampling: SamplingRule::default(),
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
    pub sampling: SamplingRule,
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
pub(crate) fn turntable_angles(device: &Device, step: f64) -> Vec<f64> {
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
pub(crate) fn usable_candidates(basis: &Basis, device: &Device, step: f64) -> Vec<PlannedImage> {
    let within = |d: Direction, set: &crate::directions::DirectionSet| {
        set.nearest(d)
            .is_some_and(|(_, a)| a.to_degrees() <= crate::directions::MAX_MAPPING_DEGREES)
    };
    candidates(device, step)
        .into_iter()
        .filter(|c| within(c.view, &basis.views) && within(c.light, &basis.lights))
        .collect()
}

/// Evenly thinned: `n` of `configs` at indices `floor(i len / n)`.
pub fn thinned(configs: &[Configuration], n: usize) -> Vec<Configuration> {
    thinned_indices(configs.len(), n)
        .into_iter()
        .map(|i| configs[i])
        .collect()
}

/// The indices of [`thinned`].
pub(crate) fn thinned_indices(len: usize, n: usize) -> Vec<usize> {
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
pub(crate) fn random_indices(len: usize, n: usize, seed: u64) -> Vec<usize> {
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
