//! Choosing the reconstruction rule for a class from its own training materials
//! (`btfgpu calibrate`, and `btf-calibrated` in `btfgpu bench fidelity`).
//!
//! No one lambda rule and sample weighting wins every class (`docs/method.md`, variants
//! tried): the cross-validation curve's minimum wins woven classes, the one-standard-error
//! rule the leathers, luminance weights help some classes and not others. The class's own
//! training materials can tell, without looking at the material to be reconstructed: each
//! one is captured in simulation (the scanner's configurations and a shot-noise model,
//! seeded), reconstructed by every rule of [`RULES`] with a basis learned from the *other*
//! training materials, and scored against itself at seeded view-light pairs (relative RMSE
//! in linear RGB). The rule with the lowest geometric mean over the materials wins (a
//! geometric mean, so that no one material's scale rules the choice). Every rule is a set
//! of `reconstruct` flags ([`Rule::flags`]); [`mod@file`] writes the choice to a file that
//! `reconstruct --calibration` reads back.

use std::path::Path;

use serde::Serialize;

use crate::basis::{BasisLearner, Ranks};
use crate::capture::device::Configuration;
use crate::capture::Capture;
use crate::directions::DirectionSet;
use crate::eval::{Appearance, MetricOptions, Pairs, Rendered};
use crate::formats::dfmf::FactorizedBtf;
use crate::reconstruct::{reconstruct_capture, Backend, Options};
use crate::solve::{AutoLambda, LambdaSetting, Weighting};
use crate::synth::simulate::{simulate, Noise, Subject};

pub mod file;
use crate::synth::Material;

/// A reconstruction rule: the automatic lambda's rule and the sample weights.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct Rule {
    /// Its name in `bench fidelity` (a variant there).
    pub name: &'static str,
    /// Sample weights.
    #[serde(skip)]
    pub weighting: Weighting,
    /// The cross-validation curve's minimum instead of the one-standard-error rule.
    pub minimum: bool,
}

/// The rules a calibration chooses among.
pub const RULES: [Rule; 4] = [
    Rule {
        name: "btf",
        weighting: Weighting::Uniform,
        minimum: false,
    },
    Rule {
        name: "btf-w-lum",
        weighting: Weighting::Luminance,
        minimum: false,
    },
    Rule {
        name: "btf-cv-min",
        weighting: Weighting::Uniform,
        minimum: true,
    },
    Rule {
        name: "btf-cv-min-w-lum",
        weighting: Weighting::Luminance,
        minimum: true,
    },
];

impl Rule {
    /// The reconstruction options of the rule (every other option its default).
    pub fn options(&self, backend: Backend) -> Options {
        Options {
            lambda: self.lambda(),
            weighting: self.weighting,
            backend,
            ..Options::default()
        }
    }

    /// The rule's lambda setting (`--lambda auto` or `auto-min`).
    pub fn lambda(&self) -> LambdaSetting {
        LambdaSetting::Auto(AutoLambda {
            minimum: self.minimum,
            ..Default::default()
        })
    }

    /// The `reconstruct` flags that select it.
    pub fn flags(&self) -> String {
        format!(
            "--lambda {} --weights {}",
            if self.minimum { "auto-min" } else { "auto" },
            self.weighting.name()
        )
    }
}

/// Seeded view-light pairs each reconstruction is scored at by default.
pub const DEFAULT_PAIRS: usize = 500;

/// One training material: its `.btf` (what the bases of the others are learned from) and
/// what it is scored against (its exact model where there is one, else the `.btf`).
pub struct Member<'a> {
    /// Its name.
    pub name: &'a str,
    /// Its BTF.
    pub btf: &'a FactorizedBtf,
    /// Its exact model, when known (synthetic classes): captured and scored exactly.
    pub material: Option<&'a Material>,
}

/// A scanner to calibrate for: a name and its configurations.
pub struct Scanner {
    /// Its name (a preset or a device file).
    pub name: String,
    /// The images it takes.
    pub configs: Vec<Configuration>,
}

/// How the training materials are captured and scored.
#[derive(Clone, Debug)]
pub struct Settings {
    /// Shot-noise photons per unit of reflectance of the simulated captures.
    pub photons: f64,
    /// Seed of the captures' noise and the scored pairs.
    pub seed: u64,
    /// Seeded view-light pairs scored per reconstruction.
    pub pairs: usize,
    /// The bases' rank per channel.
    pub ranks: Ranks,
    /// Where the reconstructions' per-texel work runs.
    pub backend: Backend,
}

/// One rule's scores under one scanner.
#[derive(Clone, Debug, Serialize)]
pub struct RuleScore {
    /// The rule.
    pub rule: Rule,
    /// Its `reconstruct` flags.
    pub flags: String,
    /// Geometric mean of the relative RMSE over the materials.
    pub rel_rmse: f64,
    /// Relative RMSE per material, in order.
    pub per_material: Vec<f64>,
}

/// What a calibration measured for one scanner.
#[derive(Clone, Debug, Serialize)]
pub struct Calibration {
    /// The scanner.
    pub scanner: String,
    /// The training materials, each reconstructed with a basis of the others.
    pub materials: Vec<String>,
    /// Per rule of [`RULES`].
    pub scores: Vec<RuleScore>,
    /// The rule with the lowest geometric mean ([`RULES`] index).
    pub chosen: usize,
}

impl Calibration {
    /// The chosen rule.
    pub fn rule(&self) -> &Rule {
        &self.scores[self.chosen].rule
    }
}

/// Errors of a calibration.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    /// Bad settings.
    #[error("calibrate: {0}")]
    Settings(String),
    /// A step failed (which, and why).
    #[error("calibrate, {step} ({material})")]
    Step {
        /// The step.
        step: &'static str,
        /// The material it was on.
        material: String,
        /// What went wrong.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

/// Calibrates for every scanner of `scanners` on `members` (at least 2): per material, one
/// basis of the others (shared by the scanners), one simulated capture per scanner in a
/// scratch folder inside `scratch` (removed after use), one reconstruction per rule.
/// `progress(done, total)` counts reconstructions.
pub fn calibrate(
    members: &[Member],
    scanners: &[Scanner],
    settings: &Settings,
    scratch: &Path,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Vec<Calibration>, CalibrateError> {
    if members.len() < 2 {
        return Err(CalibrateError::Settings(format!(
            "each training material is reconstructed with a basis of the others, so at least 2 are needed ({} given)",
            members.len()
        )));
    }
    if scanners.is_empty() {
        return Err(CalibrateError::Settings(
            "no scanner to calibrate for".into(),
        ));
    }
    if settings.pairs == 0 {
        return Err(CalibrateError::Settings(
            "no view-light pairs to score (pairs must be at least 1)".into(),
        ));
    }
    Noise::shot(settings.photons, 0).map_err(CalibrateError::Settings)?;
    let set_of = |b: &FactorizedBtf| (b.views.clone(), b.lights.clone());
    let (views, lights): (DirectionSet, DirectionSet) = set_of(members[0].btf);
    let pairs = Pairs::Random {
        count: settings.pairs,
        seed: settings.seed.wrapping_add(70_000),
    };
    let no_flip = MetricOptions { flip: false };
    let total = members.len() * scanners.len() * RULES.len();
    let mut done = 0;
    progress(0, total);
    // log relative RMSE per scanner, rule and material.
    let mut logs = vec![vec![vec![0.0f64; members.len()]; RULES.len()]; scanners.len()];
    for (i, m) in members.iter().enumerate() {
        let step = |step: &'static str| {
            let material = m.name.to_string();
            move |e: Box<dyn std::error::Error + Send + Sync>| CalibrateError::Step {
                step,
                material: material.clone(),
                source: e,
            }
        };
        let mut learner = BasisLearner::new(faer::Par::rayon(0));
        for (_, other) in members.iter().enumerate().filter(|&(j, _)| j != i) {
            learner
                .add(other.name, other.btf)
                .map_err(|e| step("basis")(e.into()))?;
        }
        let (basis, _) = learner
            .finish(settings.ranks)
            .map_err(|e| step("basis")(e.into()))?;
        let truth: &dyn Appearance = match m.material {
            Some(mat) => mat,
            None => m.btf,
        };
        let rendered =
            Rendered::new(truth, &views, &lights, pairs).map_err(|e| step("scoring")(e.into()))?;
        for (s, scanner) in scanners.iter().enumerate() {
            let dir = scratch.join(format!("calibrate-{i}-{s}"));
            let seed = settings
                .seed
                .wrapping_add(80_000 + 100 * i as u64 + s as u64);
            let noise = Noise::shot(settings.photons, seed).map_err(CalibrateError::Settings)?;
            let subject = match m.material {
                Some(mat) => Subject::Material(mat),
                None => Subject::Btf(m.btf),
            };
            simulate(&subject, &scanner.configs, noise, &dir, &mut |_| {})
                .map_err(|e| step("capture")(e.into()))?;
            let capture = Capture::open(&dir).map_err(|e| step("capture")(e.into()))?;
            for (r, rule) in RULES.iter().enumerate() {
                let rec = reconstruct_capture(
                    &basis,
                    &capture,
                    &rule.options(settings.backend),
                    &mut |_| {},
                )
                .map_err(|e| step("reconstruct")(e.into()))?;
                let metrics = crate::eval::compare_images_with(
                    &rendered,
                    &rec.btf,
                    &views,
                    &lights,
                    pairs,
                    no_flip,
                    &mut |_, _| {},
                )
                .map_err(|e| step("scoring")(e.into()))?;
                logs[s][r][i] = metrics.rel_rmse.max(1e-12).ln();
                done += 1;
                progress(done, total);
            }
            std::fs::remove_dir_all(&dir).map_err(|e| step("scratch")(e.into()))?;
        }
    }
    Ok(scanners
        .iter()
        .zip(&logs)
        .map(|(scanner, per_rule)| {
            let scores: Vec<RuleScore> = RULES
                .iter()
                .zip(per_rule)
                .map(|(rule, l)| RuleScore {
                    rule: *rule,
                    flags: rule.flags(),
                    rel_rmse: (l.iter().sum::<f64>() / l.len() as f64).exp(),
                    per_material: l.iter().map(|x| x.exp()).collect(),
                })
                .collect();
            let chosen = (0..scores.len())
                .min_by(|&a, &b| scores[a].rel_rmse.total_cmp(&scores[b].rel_rmse))
                .expect("rules");
            Calibration {
                scanner: scanner.name.clone(),
                materials: members.iter().map(|m| m.name.to_string()).collect(),
                scores,
                chosen,
            }
        })
        .collect())
}

/// A calibration as a Markdown table: per scanner, each rule's geometric mean and flags,
/// the chosen one marked.
pub fn markdown(calibrations: &[Calibration]) -> String {
    let mut s = String::from(
        "| scanner | rule | `reconstruct` flags | relative RMSE (geometric mean) | chosen |\n|---|---|---|---|---|\n",
    );
    for c in calibrations {
        for (i, r) in c.scores.iter().enumerate() {
            s.push_str(&format!(
                "| {} | {} | `{}` | {:.4} | {} |\n",
                c.scanner,
                r.rule.name,
                r.flags,
                r.rel_rmse,
                if i == c.chosen { "yes" } else { "" }
            ));
        }
    }
    s
}
