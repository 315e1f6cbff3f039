//! `btfgpu bench fidelity`: how close each method's material comes to the real one, on
//! materials the method has never seen.
//!
//! For each synthetic class (leather, fabric) a class of `materials` is synthesized (and
//! cached in the work folder, keyed by its parameters, so a second run only
//! reconstructs). The last `held_out` materials are left out in turn: the basis is learned
//! from all the others, each scanner preset (`tac7-30`, `tac7-45`) captures the held-out
//! material with shot noise, and every method is scored against the material's exact
//! model in image space ([`crate::eval::compare_images`]: relative RMSE in linear RGB,
//! PSNR, SSIM and FLIP of the tone-mapped images) at the same seeded view-light pairs:
//!
//! - `btf`: the reconstruction with every default (automatic lambda, interpolated
//!   sampling);
//! - `btf-nearest`: the paper's direction mapping (nearest basis view and light),
//!   automatic lambda;
//! - `btf-w-lum`, `btf-w-lum2`: the default with the samples weighted by their image's
//!   luminance, or its square ([`Weighting`]);
//! - `btf-mean`, `btf-mean-w-lum`: the class-mean prior ([`Prior::Mean`]), without and
//!   with luminance weights;
//! - `btf-cv-lights`, `btf-cv-rows`, `btf-cv-min` (each also `-w-lum`): other lambda
//!   rules: light-zenith folds too, scoring at the stored rows, the curve's minimum
//!   instead of the one-standard-error rule ([`crate::solve::AutoLambda`]);
//! - `btf-anchor`, `btf-anchor-min`: tap anchors ([`crate::solve::SampleMap::spread_gram`],
//!   weight 0.25), with the one-standard-error rule or the curve's minimum;
//! - `btf-ward`: the capture's Ward fit projected onto the basis as each texel's prior
//!   mean (`crate::texel_prior`);
//! - `btf-residual`: the capture's Ward fit plus a reconstruction on a basis of the
//!   training materials' residuals against their own Ward fits ([`crate::residual`]);
//! - `btf-blend`: `btf` where the capture covers the view and light zeniths, `btf-residual`
//!   outside;
//! - `btf-residual-linear`, `btf-blend-linear`: the same with the closed-form carrier of
//!   [`crate::fit::linear`] (normal `z`, roughness from a grid) for the training materials
//!   and the capture;
//! - `btf-residual-normals`, `btf-residual-smooth`, `btf-residual-smooth2`: the same with
//!   the closed-form carrier with a photometric-stereo normal per texel
//!   ([`crate::fit::linear`]), each texel's own or averaged over 3 x 3 or 5 x 5 texels;
//! - `btf-carrier` (also `-32`, `-128`): the product's carrier reconstruction
//!   (`reconstruct --prior carrier`, [`crate::residual::reconstruct_carrier`]) with a
//!   residual basis learned as `basis --residual` learns it from the training BTFs,
//!   written as one DFMF BTF with 64 (32, 128) carrier components per channel;
//!   `btf-carrier-7x7`, `btf-carrier-9x9`: its normals averaged over 7 x 7 or 9 x 9 texels
//!   instead of 5 x 5; `btf-carrier-lm`: the refined carrier (`basis --residual --carrier
//!   ward-refined`, [`crate::residual::WARD_REFINED`]: the closed-form fit, then a few
//!   nonlinear steps per texel); `btf-carrier-lobe` (the product): the same with the
//!   normals held at the closed form's ([`crate::residual::WARD_LOBE`]), and half the
//!   free-normal carrier mixed in below 56 degrees of view zenith
//!   ([`crate::residual::DEFAULT_NORMAL_BLEND`]); `btf-carrier-lobe-held`: without the
//!   free normals (the product of stop 32); `btf-carrier-lobe-cf3`: the free normals
//!   refined three steps from the closed form instead of one from the held fit
//!   ([`crate::residual::FreeStart`]; the product of stop 33); `btf-carrier-lobe-h1r`:
//!   the product with each texel's carrier fitted in the carrier subspace at 4 rows per
//!   component (256) instead of at least 1024
//!   (`residual::factors::MIN_SAMPLE_ROWS`); `btf-carrier-lobe-c16`,
//!   `btf-carrier-lobe-c1`: that with a residual basis of rank 16 or 1 in the two color
//!   channels (`basis --residual --rank K,16`): the residual's chroma, which the capture's
//!   few rgb images determine poorly, mostly left to the carrier's; `btf-carrier-lobe-3x3`:
//!   the lobe-refined carrier with its normals averaged over 3 x 3 texels; `btf-carrier-lobe-s3`,
//!   `btf-carrier-lobe-s3c`: the residual's coefficients (all channels, or the color
//!   channels only) averaged over 3 x 3 texels after the solve; `btf-carrier-lobe-min`,
//!   `-se05`, `-se025`, `-1se`: the residual solve's automatic lambda by the curve's
//!   minimum, or the largest within 0.5, 0.25 or 1 standard errors of it (the product
//!   takes 0.5, [`crate::residual::RESIDUAL_STANDARD_ERRORS`]; 1 until stop 32);
//!   `btf-carrier-lobe-cvl`: light-zenith folds beside the view-zenith ones. The carrier
//!   variants share the product's other settings, the residual lambda's tolerance
//!   included (variants measured before it changed were measured with 1), but not the
//!   free normals (they are `btf-carrier-lobe-held`'s variants);
//! - `btf-vb-*`: view blends, a model mixed into `btf-carrier-lobe-held` by view zenith in
//!   the color model (`residual::ViewBlend`): `lm` the refined carrier with its
//!   own residual (`btf-carrier-lm`), `free` that carrier's fit alone, `ward` the Ward
//!   baseline; `56` all of it below 56 degrees, `30-60` (`45-75`) all of it up to 30 (45)
//!   degrees and none from 60 (75), linear between; `h` half of it (`h90`: half at every
//!   view). The product is `btf-vb-free-h56` written into one file;
//! - `btf-split`: `btf-cv-min` where the capture covers the view and light zeniths, `btf`
//!   outside (the curve's minimum where the data are, the larger lambda elsewhere);
//! - `btf-calibrated`: the rule of [`CALIBRATION_RULES`] that reconstructs the class's own
//!   training materials best, per preset (`calibrate`: each material that is never held
//!   out is captured in simulation and reconstructed with a basis learned from the
//!   others; the held-out materials take no part);
//! - `ward`: the SVBRDF baseline, [`FitModel::Auto`] (per texel Lambert, Ward without
//!   normal or Ward, chosen on held-out images);
//! - `ward-normals`: the plain Ward fit with per-texel normals;
//! - `lambert`: the Lambertian fit;
//! - `oracle`: the held-out BTF projected onto the basis (the best the basis can do).
//!
//! Nothing here is tuned on the materials it scores: the basis never contains the
//! held-out material, and every method runs with its defaults.

use std::path::Path;

use serde::Serialize;

use crate::basis::{BasisLearner, Ranks};
use crate::capture::device::Device;
use crate::capture::Capture;
use crate::compress::CompressParams;
use crate::directions::{DirectionSet, SamplingRule};
use crate::eval::{compare_images, projection, Appearance, Pairs, Rendered};
use crate::fit::{fit_capture, FitModel, WardFit};
use crate::formats::dfmf::FactorizedBtf;
use crate::formats::Scalar;
use crate::reconstruct::{reconstruct_capture, Backend, Options};
use crate::residual::{
    CoverageBlend, WardResidual, DEFAULT_CARRIER_RANK, DEFAULT_RADIUS, LINEAR_NORMALS, WARD_LOBE,
    WARD_REFINED,
};
use crate::solve::{Prior, Weighting};
use crate::synth::simulate::{simulate, Noise, Subject};
use crate::synth::{synthesize, Class, Material, MaterialSpec};

mod cache;
mod curve;
mod methods;
mod report;

use cache::*;
pub(crate) use curve::CurvePoint;
pub use curve::{curve_markdown, cut, prior_curve};
pub(crate) use methods::Calibration;
pub use methods::Variant;
pub use methods::VARIANTS;
use methods::*;
pub use methods::{CALIBRATION_RULES, DEFAULT_METHODS, METHODS};
pub use report::markdown;
use report::*;

/// The scanner presets captured.
pub const PRESETS: [&str; 2] = ["tac7-30", "tac7-45"];

/// Sizes of a fidelity run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FidelityConfig {
    /// Classes benchmarked.
    pub classes: Vec<Class>,
    /// Materials per class (training + held out).
    pub materials: usize,
    /// Held-out materials per class (the last ones).
    pub held_out: usize,
    /// Texels per side.
    pub size: usize,
    /// Components per channel of each synthesized material.
    pub components: usize,
    /// Basis rank per channel.
    pub rank: usize,
    /// Shot-noise photons per unit of reflectance.
    pub photons: f64,
    /// Seeded view-light pairs scored.
    pub pairs: usize,
    /// Seed of the classes, captures and pairs.
    pub seed: u64,
    /// Where the reconstruction's per-texel work runs.
    #[serde(skip)]
    pub backend: Backend,
    /// The methods scored, in [`METHODS`] order ([`FidelityConfig::with_methods`]).
    pub methods: Vec<&'static str>,
    /// The capture presets, in [`PRESETS`] order ([`FidelityConfig::with_presets`]; by
    /// default both). A preset's captures and scores do not depend on the others run
    /// beside it, except `btf-calibrated`'s calibration noise, which is drawn per preset
    /// in order.
    pub presets: Vec<&'static str>,
}

/// An error naming the first of `names` that is not one of `known` (and the known ones).
fn known(what: &str, names: &[String], known: &[&str]) -> Result<(), String> {
    match names.iter().find(|n| !known.contains(&n.as_str())) {
        Some(bad) => Err(format!(
            "unknown {what} '{bad}' (one of: {})",
            known.join(", ")
        )),
        None => Ok(()),
    }
}

impl FidelityConfig {
    /// The full benchmark: 12 materials of 64 x 64 texels with 32 components per class,
    /// basis rank 256, 3 held out, 2000 pairs.
    pub fn full(classes: Vec<Class>) -> Self {
        Self {
            classes,
            materials: 12,
            held_out: 3,
            size: 64,
            components: 32,
            rank: 256,
            photons: 2000.0,
            pairs: 2000,
            seed: 1,
            backend: Backend::Auto,
            methods: METHODS.to_vec(),
            presets: PRESETS.to_vec(),
        }
    }

    /// Captures only with the presets `names` (of [`PRESETS`]); an unknown name is an
    /// error naming the known ones.
    pub fn with_presets(mut self, names: &[String]) -> Result<Self, String> {
        known("preset", names, &PRESETS)?;
        self.presets = PRESETS
            .iter()
            .copied()
            .filter(|p| names.iter().any(|n| n == p))
            .collect();
        Ok(self)
    }

    /// Scores only `names` of [`METHODS`] (`all`: every one), plus the Ward baseline and
    /// the oracle, which every table is measured against; an unknown name is an error
    /// naming the known ones.
    pub fn with_methods(mut self, names: &[String]) -> Result<Self, String> {
        if names.iter().any(|n| n == "all") {
            self.methods = METHODS.to_vec();
            return Ok(self);
        }
        known("method", names, &METHODS)?;
        self.methods = METHODS
            .iter()
            .copied()
            .filter(|m| {
                // A blend is made of the default and its residual model.
                let asked = |x: &str| names.iter().any(|n| n == x);
                *m == "ward"
                    || *m == "oracle"
                    || asked(m)
                    || ((asked("btf-blend") || asked("btf-blend-linear")) && *m == "btf")
                    || (asked("btf-blend") && *m == "btf-residual")
                    || (asked("btf-blend-linear") && *m == "btf-residual-linear")
                    || (asked("btf-split") && (*m == "btf" || *m == "btf-cv-min"))
            })
            .collect();
        Ok(self)
    }

    /// The small version the tests run: 6 materials of 12 x 12 texels, rank 24.
    pub fn quick(classes: Vec<Class>) -> Self {
        Self {
            materials: 6,
            size: 12,
            components: 8,
            rank: 24,
            pairs: 300,
            ..Self::full(classes)
        }
    }

    fn check(&self) -> Result<(), String> {
        if self.classes.is_empty() {
            return Err("no class to benchmark".into());
        }
        if self.presets.is_empty() || self.presets.iter().any(|p| !PRESETS.contains(p)) {
            return Err(format!(
                "presets {:?}: one or more of {}",
                self.presets,
                PRESETS.join(", ")
            ));
        }
        if self.held_out == 0 || self.materials < self.held_out + 2 {
            return Err(format!(
                "{} materials with {} held out: at least 2 must train the basis",
                self.materials, self.held_out
            ));
        }
        if self.size == 0 || self.components == 0 || self.rank == 0 || self.pairs == 0 {
            return Err("size, components, rank and pairs must be at least 1".into());
        }
        if !(self.photons.is_finite() && self.photons > 0.0) {
            return Err(format!("photons {} must be finite and > 0", self.photons));
        }
        Ok(())
    }

    /// The cache key of a class's materials: every parameter they depend on.
    fn class_key(&self, class: Class) -> String {
        format!(
            "{}-m{}-s{}-c{}-seed{}-ubo2014-v1",
            class.name(),
            self.materials,
            self.size,
            self.components,
            self.seed
        )
    }
}

/// The scores of one method on one capture.
#[derive(Clone, Debug, Serialize)]
pub struct Score {
    /// The method ([`METHODS`]).
    pub method: String,
    /// Relative RMSE, linear RGB.
    pub rel_rmse: f64,
    /// PSNR of the tone-mapped images, dB (`None`: identical).
    pub psnr_db: Option<f64>,
    /// Mean SSIM.
    pub ssim: f64,
    /// Mean FLIP (0 identical).
    pub flip: f64,
    /// The same by view zenith x light zenith ring (`eval`'s zenith table: relative RMSE
    /// and FLIP per cell), for finding where a method loses.
    pub by_zenith: Vec<crate::eval::image::ZenithCell>,
}

/// One held-out material under one preset.
#[derive(Clone, Debug, Serialize)]
pub struct Case {
    /// The class.
    pub class: Class,
    /// The held-out material's name.
    pub material: String,
    /// The scanner preset.
    pub preset: String,
    /// Each method's scores, in [`METHODS`] order.
    pub scores: Vec<Score>,
}

impl Case {
    /// The scores of a method.
    pub fn score(&self, method: &str) -> Option<&Score> {
        self.scores.iter().find(|s| s.method == method)
    }
}

/// The means of one method over the held-out materials of one class and preset.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// The class.
    pub class: Class,
    /// The preset.
    pub preset: String,
    /// The method.
    pub method: String,
    /// Mean relative RMSE.
    pub rel_rmse: f64,
    /// Mean PSNR (finite values).
    pub psnr_db: f64,
    /// Mean SSIM.
    pub ssim: f64,
    /// Mean FLIP.
    pub flip: f64,
    /// Mean relative RMSE over the oracle's.
    pub to_oracle: f64,
    /// Held-out materials where the method's relative RMSE is below the `ward` baseline's.
    pub beats_ward_rmse: usize,
    /// Held-out materials.
    pub materials: usize,
}

/// A fidelity run's results.
#[derive(Clone, Debug, Serialize)]
pub struct FidelityReport {
    /// The sizes.
    pub config: FidelityConfig,
    /// Every held-out material under every preset.
    pub cases: Vec<Case>,
    /// Per class, preset and method.
    pub summary: Vec<Summary>,
    /// What `btf-calibrated` chose, per class and preset (empty when not asked for).
    pub calibration: Vec<Calibration>,
    /// Seconds, in all.
    pub seconds: f64,
}

/// Errors of a fidelity run: the stage and what went wrong.
#[derive(Debug, thiserror::Error)]
pub enum FidelityError {
    /// Bad sizes.
    #[error("bench fidelity: {0}")]
    Config(String),
    /// A stage failed.
    #[error("bench fidelity, {stage}")]
    Stage {
        /// The stage.
        stage: &'static str,
        /// Its error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

fn stage<E: std::error::Error + Send + Sync + 'static>(
    stage: &'static str,
) -> impl FnOnce(E) -> FidelityError {
    move |e| FidelityError::Stage {
        stage,
        source: Box::new(e),
    }
}

/// Runs the benchmark; synthesized classes are cached in `work`, captures and fits go
/// to a scratch folder inside it that is removed afterwards. `progress(stage, done,
/// total)`.
pub fn run(
    config: &FidelityConfig,
    work: &Path,
    progress: &mut dyn FnMut(&str, usize, usize),
) -> Result<FidelityReport, FidelityError> {
    config.check().map_err(FidelityError::Config)?;
    let start = std::time::Instant::now();
    let (set, pairs, scratch) = setup(config, work, "fidelity-scratch")?;
    let mut cases = Vec::new();
    let mut calibration = Vec::new();
    for &class in &config.classes {
        let c = class_of(config, class, work, progress)?;
        let n = config.materials;
        let pool: Vec<usize> = (0..n - config.held_out).collect();
        let chosen: Vec<&'static Variant> = if config.methods.contains(&"btf-calibrated") {
            let cal = calibrate(config, class, &c, &pool, scratch.path(), progress)?;
            let rules = cal.iter().map(|k| variant_named(&k.chosen)).collect();
            calibration.extend(cal);
            rules
        } else {
            Vec::new()
        };
        // The training materials' residuals against their own Ward fits, per (material,
        // preset and carrier), computed when first needed.
        let mut training = std::collections::HashMap::new();
        let mut product_training = std::collections::HashMap::new();
        for h in n - config.held_out..n {
            let mut learner = BasisLearner::new(faer::Par::rayon(0));
            for i in (0..n).filter(|&i| i != h) {
                learner
                    .add(&c.names[i], &c.btfs[i])
                    .map_err(stage("basis"))?;
            }
            let (basis, _) = learner
                .finish(Ranks([config.rank; 3]))
                .map_err(stage("basis"))?;
            let oracle = projection(&basis, &c.btfs[h]).map_err(stage("oracle"))?;
            let truth = &c.materials[h];
            let rendered = Rendered::new(truth, &set, &set, pairs).map_err(stage("eval"))?;
            // `p` indexes PRESETS (the seeds), `q` the presets run (the calibration).
            let run_presets = PRESETS
                .iter()
                .enumerate()
                .filter(|(_, x)| config.presets.contains(x));
            for (q, (p, preset)) in run_presets.enumerate() {
                let label = format!("{} {preset}", c.names[h]);
                let cap_dir = scratch.path().join(format!("{}-{preset}", c.names[h]));
                let seed = config.seed + 100 * h as u64 + p as u64;
                let capture = capture_of(config, truth, preset, seed, &cap_dir, "capture")?;
                let methods = &config.methods;
                let wanted = |name: &str| methods.contains(&name);
                progress(&label, 0, methods.len());
                let fit =
                    |model| fit_capture(&capture, model, &mut |_, _| {}).map_err(stage("fit-ward"));
                let ward = fit(FitModel::Auto)?;
                let ward_normals = wanted("ward-normals")
                    .then(|| fit(FitModel::Ward))
                    .transpose()?;
                let lambert = wanted("lambert")
                    .then(|| fit(FitModel::Lambert))
                    .transpose()?;
                let mut ward_coefficients = None;
                let btfs = VARIANTS
                    .iter()
                    .filter(|v| wanted(v.name))
                    .map(|v| {
                        let options = options_of(v, config.backend);
                        let r = reconstruct_capture(&basis, &capture, &options, &mut |_| {})
                            .map_err(stage("reconstruct"))?;
                        let mut btf = r.btf;
                        if v.ward_prior {
                            if ward_coefficients.is_none() {
                                ward_coefficients = Some(
                                    crate::texel_prior::appearance_prior(
                                        &basis,
                                        &ward,
                                        r.report.lambda,
                                    )
                                    .map_err(stage("ward prior"))?,
                                );
                            }
                            let p = ward_coefficients.as_ref().expect("just set");
                            crate::texel_prior::add_texel_prior(
                                &basis,
                                &r.report.sampling,
                                r.report.lambda,
                                p,
                                &mut btf,
                            )
                            .map_err(stage("ward prior"))?;
                        }
                        Ok(btf)
                    })
                    .collect::<Result<Vec<_>, FidelityError>>()?;
                let all: Vec<usize> = (0..config.size * config.size).collect();
                let fits = RESIDUALS
                    .iter()
                    .map(|&(name, _, carrier)| match carrier {
                        Carrier::Ward => Ok(None),
                        _ if !wanted(name) => Ok(None),
                        _ => carrier_fit(&capture, carrier, &all)
                            .map(Some)
                            .map_err(stage("carrier fit")),
                    })
                    .collect::<Result<Vec<Option<WardFit>>, FidelityError>>()?;
                let fit_of = |k: usize| match RESIDUALS[k].2 {
                    Carrier::Ward => Some(&ward),
                    _ => fits[k].as_ref(),
                };
                let mut residual = |carrier: Carrier, fit: &WardFit| {
                    let basis =
                        residual_basis(config, &c, h, p, carrier, &mut training, scratch.path())?;
                    let dir = scratch
                        .path()
                        .join(format!("{}-{preset}-residual", c.names[h]));
                    let rcap = crate::residual::residual_capture(&capture, fit, &dir)
                        .map_err(stage("residual"))?;
                    let options = Options {
                        backend: config.backend,
                        ..Options::default()
                    };
                    let r = reconstruct_capture(&basis, &rcap, &options, &mut |_| {})
                        .map_err(stage("residual"))?;
                    std::fs::remove_dir_all(&dir).map_err(stage("scratch"))?;
                    Ok::<_, FidelityError>(r.btf)
                };
                let mut residuals = Vec::with_capacity(RESIDUALS.len());
                for (k, &(name, _, carrier)) in RESIDUALS.iter().enumerate() {
                    residuals.push(match fit_of(k) {
                        Some(fit) if wanted(name) => Some(residual(carrier, fit)?),
                        _ => None,
                    });
                }
                let hybrids: Vec<Option<WardResidual>> = (0..RESIDUALS.len())
                    .map(|k| {
                        let fit = fit_of(k)?;
                        let residual = residuals[k].as_ref()?;
                        Some(WardResidual { fit, residual })
                    })
                    .collect();
                let reach = crate::residual::coverage(&capture);
                let variant_btf = |name: &str| {
                    VARIANTS
                        .iter()
                        .filter(|v| wanted(v.name))
                        .position(|v| v.name == name)
                        .map(|i| &btfs[i] as &dyn Appearance)
                };
                let blends: Vec<_> = RESIDUALS
                    .iter()
                    .zip(&hybrids)
                    .map(|(&(_, blend, _), hybrid)| {
                        let outside = hybrid.as_ref().map(|x| x as &dyn Appearance);
                        let asked = !blend.is_empty() && wanted(blend);
                        coverage_blend(asked, variant_btf("btf"), outside, reach)
                    })
                    .collect();
                let mut candidates: Vec<&dyn Appearance> =
                    btfs.iter().map(|b| b as &dyn Appearance).collect();
                for (hybrid, blend) in hybrids.iter().zip(&blends) {
                    candidates.extend(hybrid.as_ref().map(|x| x as &dyn Appearance));
                    candidates.extend(blend.as_ref().map(|x| x as &dyn Appearance));
                }
                let needed = |name: &str| {
                    wanted(name) || VIEW_BLENDS.iter().any(|b| wanted(b.name) && b.uses(name))
                };
                let carriers = CARRIER_METHODS
                    .iter()
                    .map(|m| {
                        if !needed(m.name) {
                            return Ok(None);
                        }
                        let basis = product_basis(config, &c, h, p, m, &mut product_training)?;
                        let options = Options {
                            backend: config.backend,
                            lambda: crate::solve::LambdaSetting::Auto(crate::solve::AutoLambda {
                                minimum: m.lambda.0,
                                light_folds: m.lambda.1,
                                standard_errors: m.standard_errors,
                                ..Default::default()
                            }),
                            normal_blend: m.normal_blend,
                            ..Options::default()
                        };
                        let mut r = crate::residual::reconstruct::reconstruct_carrier_rows(
                            &basis,
                            &capture,
                            &options,
                            crate::residual::reconstruct::CarrierRank(m.rank),
                            m.min_rows,
                            &mut |_| {},
                        )
                        .map_err(stage("carrier reconstruction"))?;
                        smooth_residual(&mut r.btf, &basis, m.smooth);
                        Ok(Some((r.btf, r.fit)))
                    })
                    .collect::<Result<Vec<_>, FidelityError>>()?;
                let carrier_of = |name: &str| {
                    CARRIER_METHODS
                        .iter()
                        .position(|m| m.name == name)
                        .and_then(|i| carriers[i].as_ref())
                };
                for (m, c) in CARRIER_METHODS.iter().zip(&carriers) {
                    if let (true, Some((btf, _))) = (wanted(m.name), c) {
                        candidates.push(btf as &dyn Appearance);
                    }
                }
                let view_blends = VIEW_BLENDS
                    .iter()
                    .filter(|b| wanted(b.name))
                    .map(|b| {
                        let (high, held) = carrier_of(b.high).expect("computed above");
                        let blend = crate::residual::NormalBlend {
                            weight: b.scale,
                            ramp: b.ramp,
                            start: crate::residual::FreeStart::ClosedForm,
                        };
                        let low: &dyn Appearance = match b.low {
                            Partner::Carrier(name) => &carrier_of(name).expect("computed above").0,
                            Partner::Fit(name) => &carrier_of(name).expect("computed above").1,
                            Partner::Ward => &ward,
                            Partner::Swap(name) => {
                                return Box::new(crate::residual::CarrierSwap {
                                    btf: high,
                                    held,
                                    free: &carrier_of(name).expect("computed above").1,
                                    blend,
                                }) as Box<dyn Appearance>
                            }
                        };
                        Box::new(crate::residual::ViewBlend { low, high, blend })
                            as Box<dyn Appearance>
                    })
                    .collect::<Vec<_>>();
                candidates.extend(view_blends.iter().map(|b| b.as_ref()));
                let split = coverage_blend(
                    wanted("btf-split"),
                    variant_btf("btf-cv-min"),
                    variant_btf("btf"),
                    reach,
                );
                candidates.extend(split.as_ref().map(|x| x as &dyn Appearance));
                let calibrated = chosen
                    .get(q)
                    .map(|v| {
                        reconstruct_capture(
                            &basis,
                            &capture,
                            &options_of(v, config.backend),
                            &mut |_| {},
                        )
                        .map(|r| r.btf)
                        .map_err(stage("reconstruct"))
                    })
                    .transpose()?;
                candidates.extend(calibrated.as_ref().map(|x| x as &dyn Appearance));
                candidates.push(&ward);
                candidates.extend(ward_normals.as_ref().map(|f| f as &dyn Appearance));
                candidates.extend(lambert.as_ref().map(|f| f as &dyn Appearance));
                candidates.push(&oracle);
                debug_assert_eq!(candidates.len(), methods.len());
                let mut scores = Vec::new();
                for (k, (method, cand)) in methods.iter().zip(candidates).enumerate() {
                    let m = compare_images(&rendered, cand, &set, &set, pairs, &mut |_, _| {})
                        .map_err(stage("eval"))?;
                    scores.push(Score {
                        method: method.to_string(),
                        rel_rmse: m.rel_rmse,
                        psnr_db: m.psnr_db,
                        ssim: m.ssim,
                        flip: m.flip.unwrap_or(f64::NAN),
                        by_zenith: m.by_zenith,
                    });
                    progress(&label, k + 1, methods.len());
                }
                std::fs::remove_dir_all(&cap_dir).map_err(stage("scratch"))?;
                cases.push(Case {
                    class,
                    material: c.names[h].clone(),
                    preset: preset.to_string(),
                    scores,
                });
            }
        }
    }
    drop(scratch);
    let summary = summarize(config, &cases);
    Ok(FidelityReport {
        config: config.clone(),
        cases,
        summary,
        calibration,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// `inside` where the capture reaches (`reach`: its largest view and light zenith,
/// [`crate::residual::coverage`]) and `outside` elsewhere, when the method is asked for
/// and both parts were made.
fn coverage_blend<'a>(
    asked: bool,
    inside: Option<&'a dyn Appearance>,
    outside: Option<&'a dyn Appearance>,
    (max_view, max_light): (f64, f64),
) -> Option<CoverageBlend<'a>> {
    match (asked, inside, outside) {
        (true, Some(inside), Some(outside)) => Some(CoverageBlend {
            inside,
            outside,
            max_view,
            max_light,
        }),
        _ => None,
    }
}

/// A capture of `material` by a built-in preset with the benchmark's shot noise (seeded
/// `seed`), simulated into `dir` and opened; errors name the stage `what`.
fn capture_of(
    config: &FidelityConfig,
    material: &Material,
    preset: &str,
    seed: u64,
    dir: &Path,
    what: &'static str,
) -> Result<Capture, FidelityError> {
    let configs = Device::preset(preset)
        .expect("a built-in preset")
        .configurations();
    let noise = Noise::shot(config.photons, seed).map_err(FidelityError::Config)?;
    simulate(
        &Subject::Material(material),
        &configs,
        noise,
        dir,
        &mut |_| {},
    )
    .map_err(stage(what))?;
    Capture::open(dir).map_err(stage(what))
}

/// The per-texel model a residual is taken against: the baseline's Ward fit, or the
/// closed-form fit of [`crate::fit::linear`] (normal `z`, or a photometric-stereo normal
/// averaged over a window of this radius in texels).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
enum Carrier {
    Ward,
    Linear,
    LinearNormals(usize),
}

/// The residual models, in [`METHODS`] order: (method, its coverage blend with the
/// default or "" for none, carrier). The blends of the later carriers were not added: the
/// two blends measured never beat their parts.
const RESIDUALS: [(&str, &str, Carrier); 5] = [
    ("btf-residual", "btf-blend", Carrier::Ward),
    ("btf-residual-linear", "btf-blend-linear", Carrier::Linear),
    ("btf-residual-normals", "", Carrier::LinearNormals(0)),
    ("btf-residual-smooth", "", Carrier::LinearNormals(1)),
    ("btf-residual-smooth2", "", Carrier::LinearNormals(2)),
];

/// One of the product's carrier reconstructions.
struct CarrierMethod {
    /// The method's name in [`METHODS`].
    name: &'static str,
    /// Carrier components per channel in the written BTF.
    rank: usize,
    /// The normals' window radius.
    radius: usize,
    /// The carrier ([`crate::residual::CARRIERS`]).
    carrier: &'static str,
    /// The residual basis's rank of the two color channels (`None`: the benchmark's rank,
    /// as luminance).
    color_rank: Option<usize>,
    /// The channels whose residual coefficients are averaged over 3 x 3 texels after the
    /// solve ([`smooth_residual`]).
    smooth: &'static [usize],
    /// The residual solve's automatic lambda: the curve's minimum instead of the
    /// one-standard-error rule's larger weights ([`crate::solve::AutoLambda::minimum`]),
    /// and light-zenith folds beside the view-zenith ones
    /// ([`crate::solve::AutoLambda::light_folds`]).
    lambda: (bool, bool),
    /// The rule's tolerance in standard errors ([`crate::solve::AutoLambda::standard_errors`];
    /// `None`: the product's, [`crate::residual::RESIDUAL_STANDARD_ERRORS`]).
    standard_errors: Option<f64>,
    /// The free-normal carrier mixed in toward the normal ([`crate::residual::NormalBlend`]).
    normal_blend: crate::residual::NormalBlend,
    /// The fewest rows at which each texel's carrier is fitted in the carrier subspace
    /// ([`crate::residual::factors::MIN_SAMPLE_ROWS`] by default).
    min_rows: usize,
}

impl CarrierMethod {
    /// `carrier` with the product's other settings as they were before the free normals
    /// (stop 32): 64 carrier components, normals over 5 x 5 texels, the full color rank,
    /// no smoothing, no free-normal carrier mixed in (so the variants measured before it
    /// keep their numbers).
    const fn product(name: &'static str, carrier: &'static str) -> Self {
        Self {
            name,
            rank: DEFAULT_CARRIER_RANK,
            radius: DEFAULT_RADIUS,
            carrier,
            color_rank: None,
            smooth: &[],
            lambda: (false, false),
            standard_errors: None,
            normal_blend: crate::residual::NormalBlend::OFF,
            min_rows: crate::residual::factors::MIN_SAMPLE_ROWS,
        }
    }
}

/// The residual's coefficients (each channel's first `rank` components, the residual
/// basis's) of `channels` averaged over the 3 x 3 texels around each texel (clipped at
/// the edges): less of the per-texel solve's texel-to-texel noise, less of its detail.
fn smooth_residual(btf: &mut FactorizedBtf, basis: &crate::basis::Basis, channels: &[usize]) {
    let (w, h) = (btf.width, btf.height);
    for &ch in channels {
        let k = basis.channels[ch].rank();
        let c = &mut btf.channels[ch];
        let n = c.components;
        let old = c.sxv.clone();
        for y in 0..h {
            for x in 0..w {
                let t = y * w + x;
                let mut count = 0.0;
                let mut sum = vec![0.0; k];
                for yy in y.saturating_sub(1)..(y + 2).min(h) {
                    for xx in x.saturating_sub(1)..(x + 2).min(w) {
                        let u = yy * w + xx;
                        for (s, v) in sum.iter_mut().zip(&old[u * n..u * n + k]) {
                            *s += v;
                        }
                        count += 1.0;
                    }
                }
                for (dst, s) in c.sxv[t * n..t * n + k].iter_mut().zip(&sum) {
                    *dst = c.scalar.round(s / count);
                }
            }
        }
    }
}

/// The product's carrier reconstructions, in [`METHODS`] order.
const CARRIER_METHODS: [CarrierMethod; 20] = [
    CarrierMethod::product("btf-carrier", LINEAR_NORMALS),
    CarrierMethod {
        rank: 32,
        ..CarrierMethod::product("btf-carrier-32", LINEAR_NORMALS)
    },
    CarrierMethod {
        rank: 128,
        ..CarrierMethod::product("btf-carrier-128", LINEAR_NORMALS)
    },
    CarrierMethod {
        radius: 3,
        ..CarrierMethod::product("btf-carrier-7x7", LINEAR_NORMALS)
    },
    CarrierMethod {
        radius: 4,
        ..CarrierMethod::product("btf-carrier-9x9", LINEAR_NORMALS)
    },
    CarrierMethod::product("btf-carrier-lm", WARD_REFINED),
    CarrierMethod {
        normal_blend: crate::residual::DEFAULT_NORMAL_BLEND,
        ..CarrierMethod::product("btf-carrier-lobe", WARD_LOBE)
    },
    CarrierMethod::product("btf-carrier-lobe-held", WARD_LOBE),
    CarrierMethod {
        normal_blend: crate::residual::NormalBlend {
            start: crate::residual::FreeStart::ClosedForm,
            ..crate::residual::DEFAULT_NORMAL_BLEND
        },
        ..CarrierMethod::product("btf-carrier-lobe-cf3", WARD_LOBE)
    },
    CarrierMethod {
        normal_blend: crate::residual::DEFAULT_NORMAL_BLEND,
        min_rows: 0,
        ..CarrierMethod::product("btf-carrier-lobe-h1r", WARD_LOBE)
    },
    CarrierMethod {
        color_rank: Some(16),
        ..CarrierMethod::product("btf-carrier-lobe-c16", WARD_LOBE)
    },
    CarrierMethod {
        color_rank: Some(1),
        ..CarrierMethod::product("btf-carrier-lobe-c1", WARD_LOBE)
    },
    CarrierMethod {
        radius: 1,
        ..CarrierMethod::product("btf-carrier-lobe-3x3", WARD_LOBE)
    },
    CarrierMethod {
        smooth: &[0, 1, 2],
        ..CarrierMethod::product("btf-carrier-lobe-s3", WARD_LOBE)
    },
    CarrierMethod {
        smooth: &[1, 2],
        ..CarrierMethod::product("btf-carrier-lobe-s3c", WARD_LOBE)
    },
    CarrierMethod {
        lambda: (true, false),
        ..CarrierMethod::product("btf-carrier-lobe-min", WARD_LOBE)
    },
    CarrierMethod {
        lambda: (false, true),
        ..CarrierMethod::product("btf-carrier-lobe-cvl", WARD_LOBE)
    },
    CarrierMethod {
        standard_errors: Some(0.5),
        ..CarrierMethod::product("btf-carrier-lobe-se05", WARD_LOBE)
    },
    CarrierMethod {
        standard_errors: Some(0.25),
        ..CarrierMethod::product("btf-carrier-lobe-se025", WARD_LOBE)
    },
    CarrierMethod {
        standard_errors: Some(1.0),
        ..CarrierMethod::product("btf-carrier-lobe-1se", WARD_LOBE)
    },
];

/// What a view blend takes toward the normal: a carrier reconstruction (carrier and
/// residual), the carrier fit of one alone, or the Ward baseline.
#[derive(Clone, Copy, Debug)]
enum Partner {
    Carrier(&'static str),
    Fit(&'static str),
    Ward,
    /// The fit of a carrier method swapped in for the high method's carrier, under its
    /// residual ([`crate::residual::CarrierSwap`]).
    Swap(&'static str),
}

/// A mix by view zenith ([`crate::residual::ViewBlend`]): `low` toward the normal, the
/// carrier reconstruction `high` toward grazing views.
struct ViewBlendMethod {
    /// The method's name in [`METHODS`].
    name: &'static str,
    /// The model toward the normal.
    low: Partner,
    /// The carrier method toward grazing views.
    high: &'static str,
    /// `low`'s weight is `scale` up to `ramp[0]` degrees of view zenith, 0 from `ramp[1]`.
    ramp: [f64; 2],
    /// `low`'s largest weight.
    scale: f64,
}

impl ViewBlendMethod {
    /// Whether the blend needs carrier method `name`.
    fn uses(&self, name: &str) -> bool {
        self.high == name
            || matches!(self.low, Partner::Carrier(n) | Partner::Fit(n) | Partner::Swap(n) if n == name)
    }
}

/// The view blends, in [`METHODS`] order (UBO2014's view rings at 52.5 and 60 degrees lie
/// on either side of 56).
const VIEW_BLENDS: [ViewBlendMethod; 14] = [
    ViewBlendMethod {
        name: "btf-vb-lm-56",
        low: Partner::Carrier("btf-carrier-lm"),
        high: "btf-carrier-lobe-held",
        ramp: [56.0, 56.0],
        scale: 1.0,
    },
    ViewBlendMethod {
        name: "btf-vb-lm-30-60",
        low: Partner::Carrier("btf-carrier-lm"),
        high: "btf-carrier-lobe-held",
        ramp: [30.0, 60.0],
        scale: 1.0,
    },
    ViewBlendMethod {
        name: "btf-vb-lm-45-75",
        low: Partner::Carrier("btf-carrier-lm"),
        high: "btf-carrier-lobe-held",
        ramp: [45.0, 75.0],
        scale: 1.0,
    },
    ViewBlendMethod {
        name: "btf-vb-lm-h56",
        low: Partner::Carrier("btf-carrier-lm"),
        high: "btf-carrier-lobe-held",
        ramp: [56.0, 56.0],
        scale: 0.5,
    },
    ViewBlendMethod {
        name: "btf-vb-free-56",
        low: Partner::Fit("btf-carrier-lm"),
        high: "btf-carrier-lobe-held",
        ramp: [56.0, 56.0],
        scale: 1.0,
    },
    ViewBlendMethod {
        name: "btf-vb-free-30-60",
        low: Partner::Fit("btf-carrier-lm"),
        high: "btf-carrier-lobe-held",
        ramp: [30.0, 60.0],
        scale: 1.0,
    },
    ViewBlendMethod {
        name: "btf-vb-lm-h90",
        low: Partner::Carrier("btf-carrier-lm"),
        high: "btf-carrier-lobe-held",
        ramp: [90.0, 90.0],
        scale: 0.5,
    },
    ViewBlendMethod {
        name: "btf-vb-free-h56",
        low: Partner::Fit("btf-carrier-lm"),
        high: "btf-carrier-lobe-held",
        ramp: [56.0, 56.0],
        scale: 0.5,
    },
    ViewBlendMethod {
        name: "btf-vb-free-h90",
        low: Partner::Fit("btf-carrier-lm"),
        high: "btf-carrier-lobe-held",
        ramp: [90.0, 90.0],
        scale: 0.5,
    },
    ViewBlendMethod {
        name: "btf-vb-free-h30-60",
        low: Partner::Fit("btf-carrier-lm"),
        high: "btf-carrier-lobe-held",
        ramp: [30.0, 60.0],
        scale: 0.5,
    },
    ViewBlendMethod {
        name: "btf-vb-swap-56",
        low: Partner::Swap("btf-carrier-lm"),
        high: "btf-carrier-lobe-held",
        ramp: [56.0, 56.0],
        scale: 1.0,
    },
    ViewBlendMethod {
        name: "btf-vb-swap-h56",
        low: Partner::Swap("btf-carrier-lm"),
        high: "btf-carrier-lobe-held",
        ramp: [56.0, 56.0],
        scale: 0.5,
    },
    ViewBlendMethod {
        name: "btf-vb-swap-h30-60",
        low: Partner::Swap("btf-carrier-lm"),
        high: "btf-carrier-lobe-held",
        ramp: [30.0, 60.0],
        scale: 0.5,
    },
    ViewBlendMethod {
        name: "btf-vb-ward-56",
        low: Partner::Ward,
        high: "btf-carrier-lobe-held",
        ramp: [56.0, 56.0],
        scale: 1.0,
    },
];

/// The residual basis of the product (`basis --residual` with preset `p`'s device, the
/// benchmark's noise and the method's carrier, normals' window and color rank) for
/// held-out material `h`, from every other material's BTF; each training residual is made
/// once per preset, radius and carrier (`cache`).
fn product_basis(
    config: &FidelityConfig,
    c: &CachedClass,
    h: usize,
    p: usize,
    method: &CarrierMethod,
    cache: &mut std::collections::HashMap<(usize, usize, usize, &'static str), FactorizedBtf>,
) -> Result<crate::basis::Basis, FidelityError> {
    let preset = PRESETS[p];
    let (radius, carrier) = (method.radius, method.carrier);
    let spec = crate::residual::ResidualSpec {
        carrier: carrier.into(),
        radius,
        device: preset.into(),
        photons: config.photons,
        seed: config.seed + 70_000 + p as u64,
        components: 2 * config.components,
    };
    let configs = Device::preset(preset)
        .expect("a built-in preset")
        .configurations();
    let mut learner = crate::residual::learn::ResidualLearner::new(spec, configs, None)
        .map_err(stage("residual basis"))?;
    for i in (0..config.materials).filter(|&i| i != h) {
        if let std::collections::hash_map::Entry::Vacant(slot) =
            cache.entry((i, p, radius, carrier))
        {
            let r = learner
                .residual_of(&c.names[i], &c.btfs[i], 100 * i as u64)
                .map_err(stage("residual training"))?;
            slot.insert(r);
        }
        learner
            .add_residual(&c.names[i], &cache[&(i, p, radius, carrier)])
            .map_err(stage("residual basis"))?;
    }
    let kc = method.color_rank.unwrap_or(config.rank);
    let (basis, _) = learner
        .finish(Ranks([config.rank, kc, kc]))
        .map_err(stage("residual basis"))?;
    Ok(basis)
}

/// The fit of a capture's texels `texels` under a carrier.
fn carrier_fit(
    capture: &Capture,
    carrier: Carrier,
    texels: &[usize],
) -> Result<WardFit, crate::fit::FitError> {
    match carrier {
        Carrier::Ward => crate::fit::fit_capture_texels(
            capture,
            FitModel::Auto,
            &crate::fit::FitOptions::default(),
            texels,
            &mut |_, _| {},
        ),
        Carrier::Linear => crate::fit::linear::fit_linear(capture, texels),
        Carrier::LinearNormals(radius) => {
            crate::fit::linear::fit_linear_normals(capture, texels, radius)
        }
    }
}

/// The residual basis for held-out material `h` under preset `p`: learned from every
/// other material's residual against the Ward fit of its own simulated capture (the same
/// preset and noise model; a seed no held-out capture uses), with the class basis's rank.
fn residual_basis(
    config: &FidelityConfig,
    c: &CachedClass,
    h: usize,
    p: usize,
    carrier: Carrier,
    training: &mut std::collections::HashMap<(usize, usize, Carrier), FactorizedBtf>,
    scratch: &Path,
) -> Result<crate::basis::Basis, FidelityError> {
    let preset = PRESETS[p];
    let mut learner = BasisLearner::new(faer::Par::rayon(0));
    for i in (0..config.materials).filter(|&i| i != h) {
        let key = (i, p, carrier);
        if let std::collections::hash_map::Entry::Vacant(slot) = training.entry(key) {
            let dir = scratch.join(format!("train-{}-{preset}", c.names[i]));
            let seed = config.seed + 50_000 + 100 * i as u64 + p as u64;
            let what = "residual training capture";
            let capture = capture_of(config, &c.materials[i], preset, seed, &dir, what)?;
            let texels = crate::residual::learn::training_texels(config.size * config.size);
            let fit =
                carrier_fit(&capture, carrier, &texels).map_err(stage("residual training fit"))?;
            std::fs::remove_dir_all(&dir).map_err(stage("scratch"))?;
            let r = crate::residual::training_residual(
                &c.btfs[i],
                &fit,
                &texels,
                2 * config.components,
            )
            .map_err(stage("residual training"))?;
            slot.insert(r);
        }
        learner
            .add(&c.names[i], &training[&key])
            .map_err(stage("residual basis"))?;
    }
    let (basis, _) = learner
        .finish(Ranks([config.rank; 3]))
        .map_err(stage("residual basis"))?;
    Ok(basis)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn methods_name_the_variants_then_the_baselines() {
        let names: Vec<&str> = VARIANTS.iter().map(|v| v.name).collect();
        assert_eq!(&METHODS[..VARIANTS.len()], &names[..]);
        assert!(DEFAULT_METHODS.iter().all(|m| METHODS.contains(m)));
        let config = FidelityConfig::quick(vec![Class::Fabric]);
        let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let default = config
            .clone()
            .with_methods(&names(&DEFAULT_METHODS))
            .unwrap();
        assert_eq!(default.methods, DEFAULT_METHODS);
        let all = config.clone().with_methods(&names(&["all"])).unwrap();
        assert_eq!(all.methods, METHODS);
        // A blend brings its parts; the baseline and the oracle always come.
        let split = config.with_methods(&names(&["btf-split"])).unwrap();
        assert_eq!(
            split.methods,
            ["btf", "btf-cv-min", "btf-split", "ward", "oracle"]
        );
        // Then the residual models with their blends, the carrier reconstructions and the
        // view blends in their tables' order (the candidates are pushed in that order).
        let mut rest: Vec<&str> = RESIDUALS
            .iter()
            .flat_map(|&(m, blend, _)| [m, blend])
            .filter(|m| !m.is_empty())
            .collect();
        rest.extend(CARRIER_METHODS.iter().map(|m| m.name));
        rest.extend(VIEW_BLENDS.iter().map(|m| m.name));
        rest.extend([
            "btf-split",
            "btf-calibrated",
            "ward",
            "ward-normals",
            "lambert",
            "oracle",
        ]);
        assert_eq!(&METHODS[VARIANTS.len()..], &rest[..]);
        // A view blend's parts are carrier methods (or the Ward baseline), computed for it
        // whether asked for or not.
        for b in &VIEW_BLENDS {
            assert!(
                CARRIER_METHODS.iter().any(|m| m.name == b.high),
                "{}",
                b.name
            );
            assert!(
                CARRIER_METHODS.iter().filter(|m| b.uses(m.name)).count()
                    == if matches!(b.low, Partner::Ward) { 1 } else { 2 },
                "{}",
                b.name
            );
        }
    }
}
