//! The methods `bench fidelity` scores: the reconstruction variants (each a set of
//! `reconstruct` options), the baselines, and the rule chosen per class from the training
//! materials (`btf-calibrated`, through [`crate::calibrate`]).

use super::*;

/// The methods scored, in table order: the reconstruction variants ([`VARIANTS`]), then
/// the baselines.
pub const METHODS: [&str; 62] = [
    "btf",
    "btf-nearest",
    "btf-w-lum",
    "btf-w-lum2",
    "btf-mean",
    "btf-mean-w-lum",
    "btf-cv-lights",
    "btf-cv-lights-w-lum",
    "btf-cv-rows",
    "btf-cv-rows-w-lum",
    "btf-cv-min",
    "btf-cv-min-w-lum",
    "btf-anchor",
    "btf-anchor-min",
    "btf-ward",
    "btf-residual",
    "btf-blend",
    "btf-residual-linear",
    "btf-blend-linear",
    "btf-residual-normals",
    "btf-residual-smooth",
    "btf-residual-smooth2",
    "btf-carrier",
    "btf-carrier-32",
    "btf-carrier-128",
    "btf-carrier-7x7",
    "btf-carrier-9x9",
    "btf-carrier-lm",
    "btf-carrier-lobe",
    "btf-carrier-lobe-held",
    "btf-carrier-lobe-cf3",
    "btf-carrier-lobe-h1r",
    "btf-carrier-lobe-c16",
    "btf-carrier-lobe-c1",
    "btf-carrier-lobe-3x3",
    "btf-carrier-lobe-s3",
    "btf-carrier-lobe-s3c",
    "btf-carrier-lobe-min",
    "btf-carrier-lobe-cvl",
    "btf-carrier-lobe-se05",
    "btf-carrier-lobe-se025",
    "btf-carrier-lobe-1se",
    "btf-vb-lm-56",
    "btf-vb-lm-30-60",
    "btf-vb-lm-45-75",
    "btf-vb-lm-h56",
    "btf-vb-free-56",
    "btf-vb-free-30-60",
    "btf-vb-lm-h90",
    "btf-vb-free-h56",
    "btf-vb-free-h90",
    "btf-vb-free-h30-60",
    "btf-vb-swap-56",
    "btf-vb-swap-h56",
    "btf-vb-swap-h30-60",
    "btf-vb-ward-56",
    "btf-split",
    "btf-calibrated",
    "ward",
    "ward-normals",
    "lambert",
    "oracle",
];

/// What `btfgpu bench fidelity` scores without `--methods`: the default, the variants that
/// are command-line options (nearest sampling, the weightings, the curve's minimum, tap
/// anchors) and the baselines. The rest (other lambda rules, the priors, the residual
/// models, the blends) take `--methods NAME,...` or `--methods all`: the residual models
/// alone need per-texel fits of every training material.
pub const DEFAULT_METHODS: [&str; 10] = [
    "btf",
    "btf-nearest",
    "btf-w-lum",
    "btf-w-lum2",
    "btf-cv-min",
    "btf-anchor",
    "ward",
    "ward-normals",
    "lambert",
    "oracle",
];

/// A reconstruction variant: how it differs from the defaults (automatic lambda always).
#[derive(Clone, Copy, Debug)]
pub struct Variant {
    /// Cross-validate lambda over light rings too ([`crate::solve::AutoLambda::light_folds`]).
    pub light_folds: bool,
    /// Score the cross-validation at the stored rows ([`crate::solve::AutoLambda::score_rows`]).
    pub score_rows: bool,
    /// Take the cross-validation curve's minimum ([`crate::solve::AutoLambda::minimum`]).
    pub cv_minimum: bool,
    /// The tap anchors' weight ([`crate::reconstruct::Options::anchor`]).
    pub anchor: f64,
    /// Its name in [`METHODS`].
    pub name: &'static str,
    /// Direction mapping.
    pub sampling: SamplingRule,
    /// Sample weights.
    pub weighting: Weighting,
    /// Prior.
    pub prior: Prior,
    /// Shrink toward the capture's own Ward fit (`ward`) projected onto the basis instead
    /// (`crate::texel_prior`).
    pub ward_prior: bool,
}

pub(super) const fn variant(
    name: &'static str,
    sampling: SamplingRule,
    weighting: Weighting,
    prior: Prior,
    (light_folds, score_rows): (bool, bool),
) -> Variant {
    Variant {
        name,
        sampling,
        weighting,
        prior,
        light_folds,
        score_rows,
        cv_minimum: false,
        anchor: 0.0,
        ward_prior: false,
    }
}

pub(super) const CV: (bool, bool) = (false, false);

/// The tap anchors' weight of the `btf-anchor` variants.
pub(super) const ANCHOR: f64 = 0.25;

pub(super) const BARY: SamplingRule = SamplingRule::Interpolated;
pub(super) const UNIFORM: Weighting = Weighting::Uniform;
pub(super) const LUM: Weighting = Weighting::Luminance;
pub(super) const LUM2: Weighting = Weighting::LuminanceSquared;
pub(super) const NEAREST: SamplingRule = SamplingRule::Nearest;

/// The reconstruction variants, the first [`METHODS`].
pub const VARIANTS: [Variant; 15] = [
    variant("btf", BARY, UNIFORM, Prior::Zero, CV),
    variant("btf-nearest", NEAREST, UNIFORM, Prior::Zero, CV),
    variant("btf-w-lum", BARY, LUM, Prior::Zero, CV),
    variant("btf-w-lum2", BARY, LUM2, Prior::Zero, CV),
    variant("btf-mean", BARY, UNIFORM, Prior::Mean, CV),
    variant("btf-mean-w-lum", BARY, LUM, Prior::Mean, CV),
    variant("btf-cv-lights", BARY, UNIFORM, Prior::Zero, (true, false)),
    variant("btf-cv-lights-w-lum", BARY, LUM, Prior::Zero, (true, false)),
    variant("btf-cv-rows", BARY, UNIFORM, Prior::Zero, (false, true)),
    variant("btf-cv-rows-w-lum", BARY, LUM, Prior::Zero, (false, true)),
    Variant {
        cv_minimum: true,
        ..variant("btf-cv-min", BARY, UNIFORM, Prior::Zero, CV)
    },
    Variant {
        cv_minimum: true,
        ..variant("btf-cv-min-w-lum", BARY, LUM, Prior::Zero, CV)
    },
    Variant {
        anchor: ANCHOR,
        ..variant("btf-anchor", BARY, UNIFORM, Prior::Zero, CV)
    },
    Variant {
        anchor: ANCHOR,
        cv_minimum: true,
        ..variant("btf-anchor-min", BARY, UNIFORM, Prior::Zero, CV)
    },
    Variant {
        ward_prior: true,
        ..variant("btf-ward", BARY, UNIFORM, Prior::Zero, CV)
    },
];

/// The lambda rules and weightings `btf-calibrated` chooses among ([`VARIANTS`] names,
/// [`crate::calibrate::RULES`]).
pub const CALIBRATION_RULES: [&str; 4] = [
    crate::calibrate::RULES[0].name,
    crate::calibrate::RULES[1].name,
    crate::calibrate::RULES[2].name,
    crate::calibrate::RULES[3].name,
];

/// Seeded view-light pairs each calibration reconstruction is scored at (relative RMSE
/// only: the choice has to be cheap next to the benchmark).
pub(crate) const CALIBRATION_PAIRS: usize = crate::calibrate::DEFAULT_PAIRS;

/// The reconstruction options of a variant.
pub(super) fn options_of(v: &Variant, backend: Backend) -> Options {
    Options {
        lambda: crate::solve::LambdaSetting::Auto(crate::solve::AutoLambda {
            light_folds: v.light_folds,
            score_rows: v.score_rows,
            minimum: v.cv_minimum,
            ..Default::default()
        }),
        sampling: v.sampling,
        weighting: v.weighting,
        prior: v.prior,
        anchor: v.anchor,
        backend,
        ..Options::default()
    }
}

pub(super) fn variant_named(name: &str) -> &'static Variant {
    VARIANTS
        .iter()
        .find(|v| v.name == name)
        .expect("a calibration rule is a variant")
}

/// What [`calibrate`] measured for one class and preset.
#[derive(Clone, Debug, Serialize)]
pub struct Calibration {
    /// The class.
    pub class: Class,
    /// The preset.
    pub preset: String,
    /// The training materials reconstructed (each with a basis of the others in the pool).
    pub materials: Vec<String>,
    /// Per rule of [`CALIBRATION_RULES`]: the geometric mean of its relative RMSE over
    /// `materials`.
    pub rel_rmse: Vec<(String, f64)>,
    /// The rule with the lowest one.
    pub chosen: String,
}

/// Chooses a reconstruction rule per preset from the class's own training materials
/// ([`crate::calibrate::calibrate`]): every material of `pool` (none of them ever held
/// out) is captured in simulation with the preset and the benchmark's noise model (seeds
/// no other capture uses), reconstructed by each rule with a basis learned from the rest
/// of `pool`, and scored against its exact model at [`CALIBRATION_PAIRS`] pairs.
pub(super) fn calibrate(
    config: &FidelityConfig,
    class: Class,
    c: &CachedClass,
    pool: &[usize],
    scratch: &Path,
    progress: &mut dyn FnMut(&str, usize, usize),
) -> Result<Vec<Calibration>, FidelityError> {
    let members: Vec<crate::calibrate::Member> = pool
        .iter()
        .map(|&i| crate::calibrate::Member {
            name: &c.names[i],
            btf: &c.btfs[i],
            material: Some(&c.materials[i]),
        })
        .collect();
    let scanners: Vec<crate::calibrate::Scanner> = config
        .presets
        .iter()
        .map(|p| crate::calibrate::Scanner {
            name: p.to_string(),
            configs: Device::preset(p)
                .expect("a built-in preset")
                .configurations(),
        })
        .collect();
    let settings = crate::calibrate::Settings {
        photons: config.photons,
        seed: config.seed,
        pairs: CALIBRATION_PAIRS,
        ranks: Ranks([config.rank; 3]),
        backend: config.backend,
    };
    let label = format!("{} calibration", class.name());
    let cal = crate::calibrate::calibrate(&members, &scanners, &settings, scratch, &mut |d, t| {
        progress(&label, d, t)
    })
    .map_err(stage("calibration"))?;
    Ok(cal
        .into_iter()
        .map(|k| Calibration {
            class,
            preset: k.scanner.clone(),
            materials: k.materials.clone(),
            rel_rmse: k
                .scores
                .iter()
                .map(|r| (r.rule.name.to_string(), r.rel_rmse))
                .collect(),
            chosen: k.rule().name.to_string(),
        })
        .collect())
}
