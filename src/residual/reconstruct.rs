//! The carrier reconstruction (`btfgpu reconstruct --prior carrier`,
//! `docs/method.md#ward-residual`): the capture's carrier is fitted per texel (the carrier
//! the basis names, `residual::fit_carrier`: the closed-form fit of [`crate::fit::linear`]
//! with photometric-stereo normals averaged over the basis's window, refined by a few
//! nonlinear steps unless it is `linear-normals`), the capture's residual against it is
//! solved on the residual basis
//! by the same shared-inverse solver as any capture (CPU or GPU, automatic lambda), and
//! the carrier's low-rank factors (`residual::factors`) are appended to the result, so the
//! output is one ordinary DFMF `.btf`. The lobe-refined carrier mixes in its free-normal
//! twin toward the normal (`residual::NormalBlend`, `docs/method.md#free-normals-toward-the-normal`).

use std::time::Instant;

use rayon::prelude::*;

use super::factors::{blended_carrier_factors, carrier_factors, join, DEFAULT_CARRIER_RANK};
use super::{residual_in_memory, ResidualError, CARRIERS, REFINE_ITERATIONS, WARD_LOBE};
use crate::basis::Basis;
use crate::capture::Capture;
use crate::fit::WardFit;
use crate::formats::dfmf::FactorizedBtf;
use crate::reconstruct::{solve_capture, Options, ReconstructError, StreamedReconstruction};

/// The result of [`reconstruct_carrier`].
pub struct CarrierReconstruction {
    /// The BTF: the residual basis and the carrier's factors side by side per channel.
    pub btf: FactorizedBtf,
    /// The carrier fitted to the capture (the lobe-refined carrier's normals held).
    pub fit: WardFit,
    /// The free-normal carrier mixed in toward the normal ([`super::NormalBlend`]), when
    /// any was.
    pub free: Option<WardFit>,
    /// The residual solve's report (its lambda, sampling, backend, flagged texels).
    pub report: StreamedReconstruction,
    /// Seconds per stage: carrier fit (with the lobe-refined carrier's free twin, also
    /// its parts: `carrier fit: load`, `: closed form`, `: refinements`), residual
    /// images, the residual solve, carrier factors.
    pub seconds: Vec<(String, f64)>,
}

/// Components of the carrier per channel (`residual::factors`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CarrierRank(pub usize);

impl Default for CarrierRank {
    fn default() -> Self {
        CarrierRank(DEFAULT_CARRIER_RANK)
    }
}

/// Reconstructs a capture with a residual basis (`basis --residual`): carrier fit,
/// residual solve with `options` (its prior is the residual's: zero, that is the
/// carrier; an automatic lambda without a tolerance of its own takes
/// [`super::RESIDUAL_STANDARD_ERRORS`]), carrier factors. With the lobe-refined carrier
/// and a share in `options.normal_blend`, the fit is also refined with the normals free
/// (from where [`super::NormalBlend::start`] says) and mixed in by view zenith
/// ([`super::NormalBlend`]: the residual's rows scaled by the rest of the share, the mixed
/// carrier's factors). `progress(stage)` names
/// each stage as it starts.
pub fn reconstruct_carrier(
    basis: &Basis,
    capture: &Capture,
    options: &Options,
    rank: CarrierRank,
    progress: &mut dyn FnMut(&str),
) -> Result<CarrierReconstruction, ReconstructError> {
    let min_rows = super::factors::MIN_SAMPLE_ROWS;
    reconstruct_carrier_rows(basis, capture, options, rank, min_rows, progress)
}

/// [`reconstruct_carrier`] with every texel's carrier fitted in the carrier subspace at
/// no fewer than `min_rows` rows ([`super::factors::sample_rows`]).
pub(crate) fn reconstruct_carrier_rows(
    basis: &Basis,
    capture: &Capture,
    options: &Options,
    rank: CarrierRank,
    min_rows: usize,
    progress: &mut dyn FnMut(&str),
) -> Result<CarrierReconstruction, ReconstructError> {
    let Some(spec) = &basis.residual else {
        return Err(crate::solve::SolveError::BasisKind(
            "the carrier reconstruction needs a residual basis: learn one with `btfgpu basis --residual --device DEVICE`".into(),
        )
        .into());
    };
    if !CARRIERS.contains(&spec.carrier.as_str()) {
        return Err(ReconstructError::Residual(ResidualError::Shape(format!(
            "the basis's carrier {:?} is not known",
            spec.carrier
        ))));
    }
    if options.tile.is_some() {
        return Err(ReconstructError::Residual(ResidualError::Shape(
            "--tile is not supported with the carrier prior (the carrier's normals need the texels around each tile's edge)".into(),
        )));
    }
    let mut seconds = Vec::new();
    let mut t = Instant::now();
    let mut lap = |name: &str, seconds: &mut Vec<(String, f64)>| {
        seconds.push((name.to_string(), t.elapsed().as_secs_f64()));
        t = Instant::now();
    };
    options
        .normal_blend
        .check()
        .map_err(|e| ReconstructError::Residual(ResidualError::Shape(e)))?;
    progress("carrier fit");
    let all: Vec<usize> = (0..capture.manifest.width * capture.manifest.height).collect();
    let fit_error = |e| ReconstructError::Residual(ResidualError::Fit(Box::new(e)));
    let blend = options.normal_blend;
    let mut parts = Vec::new();
    let (fit, free) = if spec.carrier == WARD_LOBE && blend.weight > 0.0 {
        let from_held = match blend.start {
            super::FreeStart::ClosedForm => None,
            super::FreeStart::Held(k) => Some(k),
        };
        let (held, free) = crate::fit::linear::fit_refined_pair(
            capture,
            &all,
            spec.radius,
            REFINE_ITERATIONS,
            from_held,
            &mut parts,
        )
        .map_err(fit_error)?;
        (held, Some(free))
    } else {
        (
            super::fit_carrier(capture, &all, spec).map_err(fit_error)?,
            None,
        )
    };
    lap("carrier fit", &mut seconds);
    seconds.extend(
        parts
            .into_iter()
            .map(|(n, s)| (format!("carrier fit: {n}"), s)),
    );
    progress("residual images");
    let rcap = residual_in_memory(capture, &fit)?;
    lap("residual images", &mut seconds);
    progress("residual solve");
    let lambda = match options.lambda {
        crate::solve::LambdaSetting::Auto(a) => {
            crate::solve::LambdaSetting::Auto(crate::solve::AutoLambda {
                standard_errors: a.standard_errors.or(Some(super::RESIDUAL_STANDARD_ERRORS)),
                ..a
            })
        }
        given => given,
    };
    let options = Options {
        prior: crate::solve::Prior::Zero,
        lambda,
        ..*options
    };
    let mut r = solve_capture(basis, &rcap, &options, &mut |_| {})?;
    drop(rcap);
    lap("residual solve", &mut seconds);
    progress("carrier factors");
    let factors = match &free {
        Some(free) => {
            let weights: Vec<f64> = (0..basis.views.len())
                .map(|v| blend.at(basis.views.get(v).theta))
                .collect();
            scale_rows(&mut r.btf, &weights);
            let (views, lights) = (&basis.views, &basis.lights);
            blended_carrier_factors(&fit, free, &weights, views, lights, rank.0, min_rows)?
        }
        None => carrier_factors(&fit, &basis.views, &basis.lights, rank.0, min_rows)?,
    };
    let mut btf = join(r.btf, factors)?;
    for ch in &mut btf.channels {
        let s = ch.scalar;
        ch.u.par_iter_mut()
            .chain(ch.sxv.par_iter_mut())
            .for_each(|x| *x = s.round(*x));
    }
    lap("carrier factors", &mut seconds);
    Ok(CarrierReconstruction {
        btf,
        fit,
        free,
        report: r.report,
        seconds,
    })
}

/// The residual's rows of view `v` times `1 - weights[v]` (the held-normal side's share of
/// a [`super::NormalBlend`]).
fn scale_rows(btf: &mut FactorizedBtf, weights: &[f64]) {
    let nl = btf.lights.len();
    for ch in &mut btf.channels {
        let k = ch.components;
        for (r, row) in ch.u.chunks_exact_mut(k.max(1)).enumerate() {
            let s = 1.0 - weights[r / nl];
            if s != 1.0 {
                row.iter_mut().for_each(|x| *x *= s);
            }
        }
    }
}
