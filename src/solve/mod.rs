//! Reconstruction (paper section 3.3): from a sparse capture and a class basis to the
//! coefficients of every texel, per channel of color model 11.
//!
//! - [`SampleMap`]: each capture image's view and light map separately to the nearest basis
//!   view and light; mono images feed channel Y, rgb images Y, U and V. Images that map to
//!   the same basis pair are all kept as rows.
//! - `shared_inverse`: `M = ((SU)^T SU + lambda^2 I)^-1 (SU)^T` (k x n_s), f64, Cholesky.
//! - [`Stack`] and [`gather`]: the capture's images and the per-texel measurement matrix
//!   `SB` (n_s x texels), color-transformed (log Y; U/Y, V/Y), with the texels whose
//!   samples are not all valid (masked or non-finite) flagged; dark pixels follow the
//!   color model's policy ([`crate::color`]).
//! - [`solve_flagged`]: those texels solved exactly with their own normal equations over
//!   their valid rows; texels sharing a validity pattern share one factorization.
//! - [`reconstruct_cpu`]: the faer reference, `V = M SB` for all texels.
//! - [`choose_lambda`]: the weights from the capture itself, by cross-validation over its
//!   view-light pairs (no ground truth).
//!
//! This module is the problem layer: it knows nothing of wgpu or of files. The GPU path
//! ([`crate::gpu`]) runs the gather and the multiply as WGSL kernels and is measured
//! against this module; [`crate::reconstruct`] picks a backend and streams the result.

mod btf;
mod lambda;
mod lambda_json;
mod sampling;

pub mod confidence;

pub(crate) use btf::btf_skeleton;
pub use btf::to_btf;
pub use confidence::{confidence, ChannelConfidence, Confidence};
pub use lambda::{choose_lambda, AutoLambda, Curve, CurvePoint, LambdaChoice, LambdaSetting};
pub use sampling::{Prior, SampleMap, Weighting, WEIGHT_RANGE};

use std::collections::HashMap;

use faer::{Mat, MatRef, Par};
use thiserror::Error;

use crate::basis::Basis;
use crate::capture::{CaptureImage, Entry, Kind};

pub(crate) use crate::directions::MAX_MAPPING_DEGREES;
use crate::directions::{Interpolator, SamplingRule, Weights};

/// Errors of the reconstruction.
#[derive(Debug, Error)]
pub enum SolveError {
    /// A capture direction has no basis direction near it.
    #[error("image {index} ('{file}'): its {what} direction ({theta:.2}, {phi:.2}) is {distance:.1} degrees from the nearest basis direction (at most {MAX_MAPPING_DEGREES} allowed): the basis's direction set does not cover this capture")]
    Unmatched {
        index: usize,
        file: String,
        what: &'static str,
        theta: f64,
        phi: f64,
        distance: f64,
    },
    /// The basis has no view or no light direction (a `Basis` built by hand).
    #[error(
        "the basis has {views} view and {lights} light directions: it needs at least one of each"
    )]
    EmptyBasis {
        /// Its view directions.
        views: usize,
        /// Its light directions.
        lights: usize,
    },
    /// A regularisation weight is negative or not finite.
    #[error("lambda must be finite and >= 0, got {0}")]
    Lambda(f64),
    /// The normal equations are singular (lambda 0 with too few samples).
    #[error("channel {channel}: the normal equations are singular ({samples} samples for rank {rank}); use lambda > 0")]
    Singular {
        channel: &'static str,
        samples: usize,
        rank: usize,
    },
    /// An SVD did not converge (choosing lambda).
    #[error("an SVD did not converge while choosing lambda")]
    Svd,
    /// No texel has all its samples valid (choosing lambda needs some).
    #[error("no texel has all its samples valid: lambda cannot be chosen automatically; give --lambda LY,LC")]
    NoValidTexels,
    /// `--lambda auto` on a capture whose views all lie on one zenith ring.
    #[error("every view of the capture lies on one view-zenith ring (7.5-degree rings): lambda cannot be cross-validated over rings; give --lambda LY,LC")]
    OneRing,
    /// `--lambda auto` where one weight's samples cannot be split into folds.
    #[error("the capture's {samples} {weight} samples lie on {rings} view-zenith ring(s) (7.5-degree rings), too few to hold any out: the {weight} lambda cannot be cross-validated; give --lambda LY,LC")]
    WeightNotCrossValidated {
        /// `luminance` or `color`.
        weight: &'static str,
        /// Its samples.
        samples: usize,
        /// Distinct view-zenith rings among them.
        rings: usize,
    },
    /// `--prior mean` with a basis that stores no class mean.
    #[error("the basis stores no class mean (it was written before btfgpu stored one): relearn it with `btfgpu basis`, or use --prior zero")]
    NoClassMean,
    /// The carrier prior asked of the solver itself (it is the residual model's,
    /// [`crate::reconstruct::reconstruct_capture`] dispatches it).
    #[error("the carrier prior is solved by the residual model, not by the shared-inverse solver")]
    CarrierPrior,
    /// A residual basis asked to reconstruct a capture directly, or a class basis under
    /// the carrier prior.
    #[error("{0}")]
    BasisKind(String),
    /// The appearance model of a per-texel prior could not be evaluated.
    #[error("the prior's appearance model")]
    Model(#[source] Box<dyn std::error::Error + Send + Sync>),
    /// Image sizes do not agree.
    #[error("image {index} is {found} texels, expected {expected}")]
    Size {
        index: usize,
        found: usize,
        expected: usize,
    },
}

/// Tikhonov weights `lambda` (R = lambda I): one for luminance, one for both color
/// channels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lambda {
    /// Channel Y.
    pub luminance: f64,
    /// Channels U and V.
    pub color: f64,
}

/// The paper's lambda for UBO2014-scale data (luminance 5000, color 100; paper section
/// 4, `docs/method.md`). The useful range depends on the data's scale.
pub(crate) const PAPER_LAMBDA: Lambda = Lambda {
    luminance: 5000.0,
    color: 100.0,
};

impl std::fmt::Display for Lambda {
    /// `LY,LC`, the form `--lambda` takes.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{},{}", self.luminance, self.color)
    }
}

impl Lambda {
    /// The weight of channel `c` (0 = Y).
    pub fn of(&self, c: usize) -> f64 {
        if c == 0 {
            self.luminance
        } else {
            self.color
        }
    }

    /// Checks that both weights are finite and non-negative.
    pub fn check(&self) -> Result<(), SolveError> {
        for l in [self.luminance, self.color] {
            if !l.is_finite() || l < 0.0 {
                return Err(SolveError::Lambda(l));
            }
        }
        Ok(())
    }
}

/// `a^T b` (f64, rayon-parallel): Gram matrices and normal equations.
pub(crate) fn gram(a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> Mat<f64> {
    let mut g = Mat::zeros(a.ncols(), b.ncols());
    faer::linalg::matmul::matmul(
        g.as_mut(),
        faer::Accum::Replace,
        a.transpose(),
        b,
        1.0,
        Par::rayon(0),
    );
    g
}

/// `a v` for a matrix `a` and a vector `v` of its column count.
pub(crate) fn mat_vec(a: MatRef<'_, f64>, v: &[f64]) -> Vec<f64> {
    (0..a.nrows())
        .map(|i| (0..a.ncols()).map(|j| a[(i, j)] * v[j]).sum())
        .collect()
}

/// The Cholesky factor of the regularized normal equations `A^T A + P + lambda^2 I` of a
/// design `a` (n x k; `P` = `extra`, k x k, symmetric positive semi-definite): the one
/// place the Tikhonov system is formed, used by the shared inverse, the confidence map,
/// the sampling design and the per-texel prior. `channel` names it in the error when the
/// system is singular.
pub(crate) fn regularized_llt(
    a: MatRef<'_, f64>,
    extra: Option<MatRef<'_, f64>>,
    lambda: f64,
    channel: &'static str,
) -> Result<faer::linalg::solvers::Llt<f64>, SolveError> {
    let (n, k) = (a.nrows(), a.ncols());
    let mut g = gram(a, a);
    if let Some(p) = extra {
        g += p;
    }
    for j in 0..k {
        g[(j, j)] += lambda * lambda;
    }
    g.llt(faer::Side::Lower).map_err(|_| SolveError::Singular {
        channel,
        samples: n,
        rank: k,
    })
}

/// `shared_inverse` with `extra` (k x k, symmetric positive semi-definite) added to the
/// normal equations: `M = ((SU)^T SU + P + lambda^2 I)^-1 (SU)^T`.
pub(crate) fn shared_inverse_with(
    su: MatRef<'_, f64>,
    extra: Option<MatRef<'_, f64>>,
    lambda: f64,
    channel: &'static str,
) -> Result<Mat<f64>, SolveError> {
    let llt = regularized_llt(su, extra, lambda, channel)?;
    use faer::linalg::solvers::Solve;
    Ok(llt.solve(su.transpose()))
}

/// A capture's images, masks applied (masked pixels are NaN), one plane per color
/// channel, texels in image order.
#[derive(Clone, Debug, Default)]
pub struct Stack {
    /// Texels per image.
    pub texels: usize,
    /// Per image: its kind and planes (1 for mono, 3 for rgb: R, G, B).
    pub images: Vec<(Kind, Vec<Vec<f32>>)>,
}

impl Stack {
    /// Builds the stack from loaded capture images.
    pub fn new(images: Vec<CaptureImage>) -> Result<Self, SolveError> {
        let texels = images.first().map_or(0, |i| i.image.width * i.image.height);
        if let Some((index, ci)) = images
            .iter()
            .enumerate()
            .find(|(_, ci)| ci.image.width * ci.image.height != texels)
        {
            return Err(SolveError::Size {
                index,
                found: ci.image.width * ci.image.height,
                expected: texels,
            });
        }
        // The planes of each image, images in parallel.
        use rayon::prelude::*;
        let out = images
            .into_par_iter()
            .map(|ci| {
                let n = texels;
                let c = ci.image.channels;
                let planes = (0..c)
                    .map(|p| {
                        (0..n)
                            .map(|t| {
                                let ok = ci.mask.as_ref().is_none_or(|m| m[t]);
                                if ok {
                                    ci.image.data[t * c + p]
                                } else {
                                    f32::NAN
                                }
                            })
                            .collect()
                    })
                    .collect();
                (ci.entry.kind, planes)
            })
            .collect();
        Ok(Self {
            texels,
            images: out,
        })
    }
}

/// The encoded measurement of image `img` at texel `t` for channel `c` (color model 11,
/// with its dark-pixel policy: see [`crate::color`]), `None` when invalid (masked or
/// non-finite).
pub fn encoded(stack: &Stack, img: usize, c: usize, t: usize) -> Option<f64> {
    let (kind, planes) = &stack.images[img];
    match kind {
        Kind::Mono => {
            let y = crate::color::encode_luminance(planes[0][t] as f64)?;
            (c == 0).then_some(y)
        }
        Kind::Rgb => {
            let e = crate::color::encode([
                planes[0][t] as f64,
                planes[1][t] as f64,
                planes[2][t] as f64,
            ])?;
            Some(e[c])
        }
    }
}

/// One sample's encoded measurements for texels `t0..t1` (invalid entries 0) and which
/// of them are invalid.
fn encode_row(stack: &Stack, img: usize, c: usize, t0: usize, t1: usize) -> (Vec<f64>, Vec<bool>) {
    let mut vals = Vec::with_capacity(t1 - t0);
    let mut bad = Vec::with_capacity(t1 - t0);
    for t in t0..t1 {
        let e = encoded(stack, img, c, t);
        vals.push(e.unwrap_or(0.0));
        bad.push(e.is_none());
    }
    (vals, bad)
}

/// Encodes every sample of channel `c` for texels `t0..t1` in parallel, and ORs the
/// invalid flags per texel.
fn encode_rows(
    stack: &Stack,
    sampling: &SampleMap,
    c: usize,
    t0: usize,
    t1: usize,
) -> (Vec<Vec<f64>>, Vec<bool>) {
    use rayon::prelude::*;
    let rows: Vec<(Vec<f64>, Vec<bool>)> = sampling.images[c]
        .par_iter()
        .map(|&img| encode_row(stack, img, c, t0, t1))
        .collect();
    let mut flagged = vec![false; t1 - t0];
    let vals = rows
        .into_iter()
        .map(|(v, bad)| {
            for (f, b) in flagged.iter_mut().zip(bad) {
                *f |= b;
            }
            v
        })
        .collect();
    (vals, flagged)
}

/// The measurements of channel `c` for texels `t0..t1` in f32, transposed: a column-major
/// `(t1 - t0) x n_s` buffer (each sample's texels contiguous; invalid entries 0), and which
/// texels have an invalid sample. The encoding of [`encoded`] in f32 arithmetic, as the GPU
/// gather computes it (`shaders/gather.wgsl`); samples are encoded in parallel, each in
/// one branch-free pass over its plane.
pub(crate) fn gather_transposed(
    stack: &Stack,
    sampling: &SampleMap,
    c: usize,
    t0: usize,
    t1: usize,
) -> (Vec<f32>, Vec<bool>) {
    let mut out = Vec::new();
    let flagged = gather_transposed_into(stack, sampling, c, t0, t1, &mut out);
    (out, flagged)
}

/// [`gather_transposed`] into a buffer kept by the caller (resized to fit; every entry is
/// written), so a chunk loop allocates it once.
pub(crate) fn gather_transposed_into(
    stack: &Stack,
    sampling: &SampleMap,
    c: usize,
    t0: usize,
    t1: usize,
    out: &mut Vec<f32>,
) -> Vec<bool> {
    use rayon::prelude::*;
    let n = t1 - t0;
    let imgs = &sampling.images[c];
    out.resize(n * imgs.len(), 0.0);
    let bad: Vec<bool> = out
        .par_chunks_mut(n.max(1))
        .zip(imgs.par_iter())
        .map(|(col, &img)| encode_column(stack, img, c, t0, col))
        .collect();
    let mut flagged = vec![false; n];
    for (&img, _) in imgs.iter().zip(&bad).filter(|(_, &b)| b) {
        for (t, f) in flagged.iter_mut().enumerate() {
            *f |= encoded(stack, img, c, t0 + t).is_none();
        }
    }
    flagged
}

/// Encodes channel `c` of image `img` for texels `t0..t0 + col.len()` into `col` in f32
/// (invalid entries 0); true if some entry is invalid.
fn encode_column(stack: &Stack, img: usize, c: usize, t0: usize, col: &mut [f32]) -> bool {
    use crate::color::{ln_f32, luminance_f32, EPS, KB_U, KR_V, Y_MIN};
    let (eps, y_min) = (EPS as f32, Y_MIN as f32);
    let (kind, planes) = &stack.images[img];
    let range = t0..t0 + col.len();
    let mut bad = false;
    match kind {
        Kind::Mono => {
            if c != 0 {
                col.fill(0.0);
                return true;
            }
            for (o, &y) in col.iter_mut().zip(&planes[0][range]) {
                let ok = y.is_finite();
                bad |= !ok;
                let v = ln_f32(y.max(y_min) + eps);
                *o = if ok { v } else { 0.0 };
            }
        }
        Kind::Rgb => {
            let (r, g, b) = (
                &planes[0][range.clone()],
                &planes[1][range.clone()],
                &planes[2][range],
            );
            for (t, o) in col.iter_mut().enumerate() {
                let (r, g, b) = (r[t], g[t], b[t]);
                let ok = r.is_finite() && g.is_finite() && b.is_finite();
                bad |= !ok;
                let y = luminance_f32(r, g, b);
                let v = match c {
                    0 => ln_f32(y.max(y_min) + eps),
                    1 => ((b - y) / KB_U as f32 - eps) / y,
                    _ => ((r - y) / KR_V as f32 - eps) / y,
                };
                let dark = c != 0 && y <= y_min;
                *o = if ok && !dark { v } else { 0.0 };
            }
        }
    }
    bad
}

/// The measurement matrix of channel `c` for texels `t0..t1` (n_s x (t1 - t0); invalid
/// entries 0) and which texels have an invalid sample.
pub fn gather(
    stack: &Stack,
    sampling: &SampleMap,
    c: usize,
    t0: usize,
    t1: usize,
) -> (Mat<f64>, Vec<bool>) {
    let (rows, flagged) = encode_rows(stack, sampling, c, t0, t1);
    let sb = Mat::<f64>::from_fn(rows.len(), t1 - t0, |s, t| rows[s][t]);
    (sb, flagged)
}

/// Coefficients of one channel: k x texels, f32 (what the GPU computes).
pub(crate) type Coefficients = Mat<f32>;

/// Counts of texels that needed their own solve.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FlaggedCounts {
    /// Texels with some invalid sample, solved with their own normal equations.
    pub partial: usize,
    /// Texels with no valid sample at all: zero coefficients.
    pub empty: usize,
}

/// Solves the flagged texels of channel `c` exactly over their valid rows and writes their
/// columns of `coef` (k x texels, column 0 = texel `t0`). Texels sharing a validity
/// pattern share a factorization.
#[allow(clippy::too_many_arguments)] // the problem (basis, stack, sampling, channel, lambda) and the output window
pub fn solve_flagged(
    basis_u: MatRef<'_, f64>,
    stack: &Stack,
    sampling: &SampleMap,
    c: usize,
    lambda: f64,
    flagged: &[usize],
    coef: &mut Coefficients,
    t0: usize,
) -> Result<FlaggedCounts, SolveError> {
    let imgs = &sampling.images[c];
    let mut groups: HashMap<Vec<bool>, Vec<usize>> = HashMap::new();
    for &t in flagged {
        let pattern: Vec<bool> = imgs
            .iter()
            .map(|&i| encoded(stack, i, c, t).is_some())
            .collect();
        groups.entry(pattern).or_default().push(t);
    }
    let mut counts = FlaggedCounts::default();
    let k = basis_u.ncols();
    for (pattern, texels) in groups {
        let valid: Vec<usize> = (0..pattern.len()).filter(|&s| pattern[s]).collect();
        let prior = sampling.prior_mean.as_ref().map(|m| &m[c]);
        if valid.is_empty() {
            // Nothing measured: the prior itself (zero, or the class mean).
            counts.empty += texels.len();
            for &t in &texels {
                for j in 0..k {
                    coef[(j, t - t0)] = prior.map_or(0.0, |m| m[j] as f32);
                }
            }
            continue;
        }
        counts.partial += texels.len();
        let (m, shift) = sampling.inverse_and_shift(basis_u, c, Some(&valid), lambda)?;
        let b = Mat::<f64>::from_fn(valid.len(), texels.len(), |s, i| {
            encoded(stack, imgs[valid[s]], c, texels[i]).expect("valid sample")
        });
        let x = &m * &b;
        for (i, &t) in texels.iter().enumerate() {
            for j in 0..k {
                let d = shift.as_ref().map_or(0.0, |d| d[j]);
                coef[(j, t - t0)] = (x[(j, i)] + d) as f32;
            }
        }
    }
    Ok(counts)
}

/// Receives the coefficients of texels `t0..t0 + n` (k x n per channel) as they are
/// computed; its error type is the caller's (a file writer's, say).
pub(crate) type ChunkSink<'a, E> = dyn FnMut(usize, [Coefficients; 3]) -> Result<(), E> + 'a;

impl std::ops::AddAssign for FlaggedCounts {
    fn add_assign(&mut self, o: Self) {
        self.partial += o.partial;
        self.empty += o.empty;
    }
}

/// The faer reference, chunk by chunk: `chunk` texels are gathered, multiplied and their
/// flagged texels solved, then handed to `sink`.
pub(crate) fn reconstruct_cpu_chunks<E: From<SolveError>>(
    basis: &Basis,
    stack: &Stack,
    sampling: &SampleMap,
    lambda: Lambda,
    chunk: usize,
    sink: &mut ChunkSink<'_, E>,
) -> Result<[FlaggedCounts; 3], E> {
    CpuProblem::new(basis, sampling, lambda)?.solve_chunks(stack, chunk, sink)
}

/// The part of the CPU solve shared by every texel: the three shared inverses
/// `((SU)^T SU + lambda^2 I)^-1 (SU)^T` (f64, stored f32). Made once per capture, then
/// applied to any number of stacks (row blocks of one capture, say).
pub(crate) struct CpuProblem<'a> {
    basis: &'a Basis,
    sampling: &'a SampleMap,
    lambda: Lambda,
    inverses: Vec<Mat<f32>>,
    /// Per channel, the prior's constant ([`SampleMap::inverse_and_shift`]), if any.
    shifts: Vec<Option<Vec<f32>>>,
    /// Seconds: making the inverses, then gather, multiply and flagged texels summed over
    /// every chunk solved so far.
    seconds: std::cell::Cell<[f64; 4]>,
}

impl<'a> CpuProblem<'a> {
    /// Checks the weights and computes the shared inverses.
    pub fn new(
        basis: &'a Basis,
        sampling: &'a SampleMap,
        lambda: Lambda,
    ) -> Result<Self, SolveError> {
        let start = std::time::Instant::now();
        lambda.check()?;
        let mut inverses = Vec::with_capacity(3);
        let mut shifts = Vec::with_capacity(3);
        for c in 0..3 {
            let u = basis.channels[c].u.as_ref();
            let (m, shift) = sampling.inverse_and_shift(u, c, None, lambda.of(c))?;
            shifts.push(shift.map(|d| d.iter().map(|&x| x as f32).collect()));
            inverses.push(Mat::<f32>::from_fn(m.nrows(), m.ncols(), |i, j| {
                m[(i, j)] as f32
            }));
        }
        Ok(Self {
            basis,
            sampling,
            lambda,
            inverses,
            shifts,
            seconds: std::cell::Cell::new([start.elapsed().as_secs_f64(), 0.0, 0.0, 0.0]),
        })
    }

    /// Where the time went so far: the shared inverses, then the gather, the multiply and
    /// the flagged texels' own solves over every chunk.
    pub fn seconds(&self) -> Vec<(String, f64)> {
        let s = self.seconds.get();
        ["inverse", "gather", "multiply", "flagged"]
            .iter()
            .zip(s)
            .map(|(k, v)| (k.to_string(), v))
            .collect()
    }

    fn lap(&self, stage: usize, since: &mut std::time::Instant) {
        let mut s = self.seconds.get();
        s[stage] += since.elapsed().as_secs_f64();
        self.seconds.set(s);
        *since = std::time::Instant::now();
    }

    /// Solves every texel of `stack`, `chunk` texels at a time, into `sink` (texel indices
    /// are the stack's own).
    pub(crate) fn solve_chunks<E: From<SolveError>>(
        &self,
        stack: &Stack,
        chunk: usize,
        sink: &mut ChunkSink<'_, E>,
    ) -> Result<[FlaggedCounts; 3], E> {
        let (basis, sampling, lambda) = (self.basis, self.sampling, self.lambda);
        let texels = stack.texels;
        let mut counts = [FlaggedCounts::default(); 3];
        let mut sbt = Vec::new();
        let mut t0 = 0;
        while t0 < texels {
            let t1 = (t0 + chunk.max(1)).min(texels);
            let mut out = Vec::with_capacity(3);
            for (c, count) in counts.iter_mut().enumerate() {
                let bu = basis.channels[c].u.as_ref();
                let mut t = std::time::Instant::now();
                let mut coef = Mat::<f32>::zeros(bu.ncols(), t1 - t0);
                // SB transposed, column-major: each sample's texels are contiguous.
                let flags = gather_transposed_into(stack, sampling, c, t0, t1, &mut sbt);
                let sbt = MatRef::from_column_major_slice(&sbt, t1 - t0, sampling.len(c));
                self.lap(1, &mut t);
                faer::linalg::matmul::matmul(
                    coef.as_mut(),
                    faer::Accum::Replace,
                    self.inverses[c].as_ref(),
                    sbt.transpose(),
                    1.0,
                    Par::rayon(0),
                );
                if let Some(d) = &self.shifts[c] {
                    add_shift(&mut coef, d);
                }
                self.lap(2, &mut t);
                let flagged: Vec<usize> = flags
                    .iter()
                    .enumerate()
                    .filter(|(_, &f)| f)
                    .map(|(i, _)| t0 + i)
                    .collect();
                *count += solve_flagged(
                    bu,
                    stack,
                    sampling,
                    c,
                    lambda.of(c),
                    &flagged,
                    &mut coef,
                    t0,
                )?;
                self.lap(3, &mut t);
                out.push(coef);
            }
            sink(t0, out.try_into().expect("three channels"))?;
            t0 = t1;
        }
        Ok(counts)
    }
}

/// Adds the prior's constant `d` (k) to every column of `coef` (k x texels).
pub(crate) fn add_shift(coef: &mut Coefficients, d: &[f32]) {
    for t in 0..coef.ncols() {
        for (j, &x) in d.iter().enumerate() {
            coef[(j, t)] += x;
        }
    }
}

/// Collects chunks into whole coefficient matrices (k x texels per channel).
pub(crate) fn assemble<E>(
    ranks: [usize; 3],
    texels: usize,
    run: impl FnOnce(&mut ChunkSink<'_, E>) -> Result<[FlaggedCounts; 3], E>,
) -> Result<([Coefficients; 3], [FlaggedCounts; 3]), E> {
    let mut full: [Coefficients; 3] = ranks.map(|k| Mat::<f32>::zeros(k, texels));
    let counts = run(&mut |t0, chunk: [Coefficients; 3]| {
        for (dst, src) in full.iter_mut().zip(&chunk) {
            dst.as_mut().subcols_mut(t0, src.ncols()).copy_from(src);
        }
        Ok(())
    })?;
    Ok((full, counts))
}

/// The faer reference: coefficients of every channel for all texels (k x texels each),
/// with flagged texels solved exactly. `chunk` texels are gathered at a time.
pub fn reconstruct_cpu(
    basis: &Basis,
    stack: &Stack,
    sampling: &SampleMap,
    lambda: Lambda,
    chunk: usize,
) -> Result<([Coefficients; 3], [FlaggedCounts; 3]), SolveError> {
    let ranks = [0, 1, 2].map(|c| basis.channels[c].rank());
    assemble(
        ranks,
        stack.texels,
        |sink: &mut ChunkSink<'_, SolveError>| {
            reconstruct_cpu_chunks(basis, stack, sampling, lambda, chunk, sink)
        },
    )
}
