//! Reconstruction (paper section 3.3): from a sparse capture and a class basis to the
//! coefficients of every texel, per channel of color model 11.
//!
//! - [`Sampling`]: each capture image's view and light map separately to the nearest basis
//!   view and light; mono images feed channel Y, rgb images Y, U and V. Images that map to
//!   the same basis pair are all kept as rows.
//! - [`shared_inverse`]: `M = ((SU)^T SU + lambda^2 I)^-1 (SU)^T` (k x n_s), f64, Cholesky.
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

mod lambda;

pub mod confidence;

pub use confidence::{confidence, ChannelConfidence, Confidence};
pub use lambda::{choose_lambda, AutoLambda, Curve, CurvePoint, LambdaChoice, LambdaSetting};

use std::collections::HashMap;

use faer::{Mat, MatRef, Par};
use thiserror::Error;

use crate::basis::Basis;
use crate::capture::{CaptureImage, Entry, Kind};

pub use crate::directions::MAX_MAPPING_DEGREES;
use crate::directions::{Interpolation, Interpolator, Weights};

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
    /// The appearance model of a per-texel prior could not be evaluated.
    #[error("the prior's appearance model: {0}")]
    Model(String),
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
pub const PAPER_LAMBDA: Lambda = Lambda {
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

/// Which basis rows and which capture image each sample of each channel uses.
#[derive(Clone, Debug, PartialEq)]
pub struct Sampling {
    /// Per channel (Y, U, V): the basis row nearest to each sample's directions.
    pub rows: [Vec<usize>; 3],
    /// Per channel: the capture image of each sample.
    pub images: [Vec<usize>; 3],
    /// Per image: (nearest basis view, nearest basis light).
    pub pairs: Vec<(usize, usize)>,
    /// Per image: the basis rows it samples and their weights (one row of weight 1 under
    /// nearest sampling; the product of the view and light weights otherwise), so its row
    /// of `SU` is `sum_j w_j U[row_j]`.
    pub taps: Vec<Weights>,
    /// How capture directions were mapped onto the basis directions.
    pub rule: Interpolation,
    /// Largest distance from a capture direction to its nearest basis direction over all
    /// images, degrees.
    pub max_distance_deg: f64,
    /// Per image: its weight in the least-squares fit (1 for every image unless
    /// [`Sampling::weigh`] set them).
    pub image_weights: Vec<f64>,
    /// The rule that set [`Sampling::image_weights`].
    pub weighting: Weighting,
    /// What the fit shrinks the coefficients toward ([`Sampling::set_prior`]).
    pub prior: Prior,
    /// Per channel, the prior mean `m` (k) under [`Prior::Mean`]; `None` under
    /// [`Prior::Zero`].
    pub prior_mean: Option<[Vec<f64>; 3]>,
    /// The weight `kappa` of the tap anchors (0: none; [`Sampling::spread_gram`],
    /// `docs/method.md#tap-anchors`).
    pub anchor: f64,
}

/// What the per-texel fit shrinks the coefficients toward
/// (`docs/method.md#class-mean-prior`).
///
/// The paper's fit is `min |W^1/2 (A c - b)|^2 + lambda^2 |c|^2`: with little data a
/// coefficient goes to zero, which in the color model is `log Y = 0` (`Y = 1`, far brighter
/// than most materials at most directions) and zero chroma. The class-mean prior
/// minimises `|W^1/2 (A c - b)|^2 + lambda^2 |c - m|^2` with `m` the training texels'
/// mean coefficients (the MAP estimate under a Gaussian prior centred there). Its
/// solution is `c = M b + (m - M A m)` with the same shared `M`: one constant vector per
/// channel, added after the multiply, and `m` itself where a texel has no valid sample.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Prior {
    /// Toward zero (the paper's fit).
    #[default]
    Zero,
    /// Toward the class mean stored in the basis.
    Mean,
}

impl Prior {
    /// Every prior.
    pub const ALL: [Prior; 2] = [Prior::Zero, Prior::Mean];

    /// The name on the command line and in the sidecar.
    pub fn name(self) -> &'static str {
        match self {
            Prior::Zero => "zero",
            Prior::Mean => "mean",
        }
    }

    /// The prior of a name ([`Prior::name`]).
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == name)
    }
}

/// How the capture's samples are weighted in the per-texel least-squares fit.
///
/// The fit runs in the color model's domain (log Y, U/Y, V/Y), where a sample's error
/// means the same relative error at every brightness. Two facts argue against treating
/// every sample alike there: shot noise makes the variance of log Y about `1 / (photons
/// Y)`, so dark images (grazing light, back-lit) are far noisier than bright ones; and a
/// relative error costs in linear units (how an image is judged) in proportion to `Y`.
/// A weight per image (the same for every texel, so the inverse stays shared) from the
/// image's mean linear luminance `Ybar` over the sample rows, relative to the median
/// image's:
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Weighting {
    /// Every sample alike (the paper's fit).
    #[default]
    Uniform,
    /// `Ybar / median`: inverse shot-noise variance.
    Luminance,
    /// `(Ybar / median)^2`: the first-order linear-domain error.
    LuminanceSquared,
}

impl Weighting {
    /// Every rule.
    pub const ALL: [Weighting; 3] = [
        Weighting::Uniform,
        Weighting::Luminance,
        Weighting::LuminanceSquared,
    ];

    /// The name on the command line and in the sidecar.
    pub fn name(self) -> &'static str {
        match self {
            Weighting::Uniform => "uniform",
            Weighting::Luminance => "luminance",
            Weighting::LuminanceSquared => "luminance2",
        }
    }

    /// The rule of a name ([`Weighting::name`]).
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|w| w.name() == name)
    }

    fn power(self) -> i32 {
        match self {
            Weighting::Uniform => 0,
            Weighting::Luminance => 1,
            Weighting::LuminanceSquared => 2,
        }
    }
}

/// The bounds of an image weight relative to the median image's.
pub const WEIGHT_RANGE: (f64, f64) = (1e-3, 1e3);

impl Sampling {
    /// Maps every capture image to the nearest basis view and light (the paper's
    /// sampling).
    pub fn new(entries: &[Entry], basis: &Basis) -> Result<Self, SolveError> {
        Self::with_rule(entries, basis, Interpolation::Nearest)
    }

    /// Maps every capture image onto the basis directions with `rule`: the view and the
    /// light each get interpolation weights over the basis's views and lights
    /// ([`crate::directions::interpolate`]), and the image samples the product rows. An
    /// image farther than [`MAX_MAPPING_DEGREES`] from every basis view or light is an
    /// error under every rule.
    pub fn with_rule(
        entries: &[Entry],
        basis: &Basis,
        rule: Interpolation,
    ) -> Result<Self, SolveError> {
        let (views, lights) = (&basis.views, &basis.lights);
        let nl = lights.len();
        let (view_ip, light_ip) = (
            Interpolator::new(views, rule),
            Interpolator::new(lights, rule),
        );
        let mut s = Sampling {
            rows: [Vec::new(), Vec::new(), Vec::new()],
            images: [Vec::new(), Vec::new(), Vec::new()],
            pairs: Vec::with_capacity(entries.len()),
            taps: Vec::with_capacity(entries.len()),
            rule,
            max_distance_deg: 0.0,
            image_weights: vec![1.0; entries.len()],
            weighting: Weighting::Uniform,
            prior: Prior::Zero,
            prior_mean: None,
            anchor: 0.0,
        };
        for (i, e) in entries.iter().enumerate() {
            let mut idx = [0usize; 2];
            for (slot, (what, angles, dirs)) in
                [("view", e.view, &views), ("light", e.light, &lights)]
                    .into_iter()
                    .enumerate()
            {
                let (j, dist) = dirs.nearest(angles).expect("non-empty basis");
                let deg = dist.to_degrees();
                if deg > MAX_MAPPING_DEGREES {
                    return Err(SolveError::Unmatched {
                        index: i,
                        file: e.file.clone(),
                        what,
                        theta: angles.to_degrees().0,
                        phi: angles.to_degrees().1,
                        distance: deg,
                    });
                }
                s.max_distance_deg = s.max_distance_deg.max(deg);
                idx[slot] = j;
            }
            let row = idx[0] * nl + idx[1];
            let mut taps = Vec::new();
            for (v, wv) in view_ip.weights(e.view) {
                for &(l, wl) in &light_ip.weights(e.light) {
                    taps.push((v * nl + l, wv * wl));
                }
            }
            s.taps.push(taps);
            s.pairs.push((idx[0], idx[1]));
            s.rows[0].push(row);
            s.images[0].push(i);
            if e.kind == Kind::Rgb {
                for c in 1..3 {
                    s.rows[c].push(row);
                    s.images[c].push(i);
                }
            }
        }
        Ok(s)
    }

    /// Number of samples of channel `c`.
    pub fn len(&self, c: usize) -> usize {
        self.rows[c].len()
    }

    /// The weight of sample `s` of channel `c` (its image's).
    pub fn weight(&self, c: usize, s: usize) -> f64 {
        self.image_weights[self.images[c][s]]
    }

    /// Sets the image weights of `rule` from `stack` (the capture's sample rows, the same
    /// for every tile of a capture): each image's mean linear luminance over the texels
    /// where it is valid, relative to the median image's, to the rule's power, bounded by
    /// [`WEIGHT_RANGE`]; an image with no valid texel, or every image under
    /// [`Weighting::Uniform`], weighs 1.
    pub fn weigh(&mut self, stack: &Stack, rule: Weighting) {
        self.weighting = rule;
        let n = self.image_weights.len();
        if rule == Weighting::Uniform || stack.images.len() != n {
            self.image_weights = vec![1.0; n];
            return;
        }
        let mean_y: Vec<Option<f64>> = (0..n)
            .map(|i| {
                let (mut sum, mut count) = (0.0, 0usize);
                for t in 0..stack.texels {
                    if let Some(e) = encoded(stack, i, 0, t) {
                        sum += (e.exp() - crate::color::EPS).max(0.0);
                        count += 1;
                    }
                }
                (count > 0).then(|| sum / count as f64)
            })
            .collect();
        let mut known: Vec<f64> = mean_y.iter().flatten().copied().collect();
        known.sort_by(f64::total_cmp);
        let median = known.get(known.len() / 2).copied().unwrap_or(0.0);
        self.image_weights = mean_y
            .iter()
            .map(|y| match y {
                Some(y) if median > 0.0 => (y / median)
                    .powi(rule.power())
                    .clamp(WEIGHT_RANGE.0, WEIGHT_RANGE.1),
                _ => 1.0,
            })
            .collect();
    }

    /// The shared inverse of channel `c` over its samples `samples` (all when `None`):
    /// `M = ((SU)^T W SU + lambda^2 I)^-1 (SU)^T W` with `W` the samples' weights, so
    /// the coefficients are `M b` (f64, Cholesky; [`shared_inverse`] of the weighted
    /// design, its columns scaled back).
    pub fn inverse(
        &self,
        basis_u: MatRef<'_, f64>,
        c: usize,
        samples: Option<&[usize]>,
        lambda: f64,
    ) -> Result<Mat<f64>, SolveError> {
        self.inverse_and_shift(basis_u, c, samples, lambda)
            .map(|(m, _)| m)
    }

    /// [`Sampling::inverse`] and, under the class-mean prior, the constant `m - M A m`
    /// (k) the prior adds to the coefficients `M b` over the same samples (`None` under
    /// the zero prior); the design `A` is built once for both.
    pub fn inverse_and_shift(
        &self,
        basis_u: MatRef<'_, f64>,
        c: usize,
        samples: Option<&[usize]>,
        lambda: f64,
    ) -> Result<(Mat<f64>, Option<Vec<f64>>), SolveError> {
        let all: Vec<usize>;
        let samples = match samples {
            Some(s) => s,
            None => {
                all = (0..self.len(c)).collect();
                &all
            }
        };
        let root: Vec<f64> = samples.iter().map(|&s| self.weight(c, s).sqrt()).collect();
        let weighted = root.iter().any(|&r| r != 1.0);
        let mut su = self.design(basis_u, c, samples);
        // The prior's value at each sample, `A m`, from the unweighted design.
        let mean = self.prior_mean.as_ref().map(|m| &m[c]);
        let am = mean.map(|m| mat_vec(su.as_ref(), m));
        if weighted {
            for (i, r) in root.iter().enumerate() {
                for j in 0..su.ncols() {
                    su[(i, j)] *= r;
                }
            }
        }
        let spread = (self.anchor > 0.0).then(|| self.spread_gram(basis_u, c, samples));
        let mut m = shared_inverse_with(
            su.as_ref(),
            spread.as_ref().map(|p| p.as_ref()),
            lambda,
            crate::basis::CHANNEL_NAMES[c],
        )?;
        if weighted {
            for (i, r) in root.iter().enumerate() {
                for j in 0..m.nrows() {
                    m[(j, i)] *= r;
                }
            }
        }
        let shift = mean.zip(am).map(|(mean, am)| {
            let mam = mat_vec(m.as_ref(), &am);
            mean.iter().zip(mam).map(|(x, y)| x - y).collect()
        });
        Ok((m, shift))
    }

    /// Sets the prior: under [`Prior::Mean`] the basis's class mean, an error when the
    /// basis has none.
    pub fn set_prior(&mut self, basis: &Basis, prior: Prior) -> Result<(), SolveError> {
        self.prior_mean = match prior {
            Prior::Zero => None,
            Prior::Mean => {
                let means: Option<Vec<Vec<f64>>> =
                    basis.channels.iter().map(|c| c.mean.clone()).collect();
                let means = means.ok_or(SolveError::NoClassMean)?;
                Some(means.try_into().expect("three channels"))
            }
        };
        self.prior = prior;
        Ok(())
    }

    /// The tap anchors' term of the normal equations for channel `c` over its samples
    /// `samples`: under interpolated sampling a sample constrains only the blend
    /// `a_s = sum_j w_j u_j` of its rows, so the fit may split it between them as it
    /// likes (an outer ring high, the inner one low). Anchoring each tap row to the
    /// sample's value as well, with weight `epsilon w_s w_j`, adds to the normal
    /// equations `epsilon sum_s w_s sum_j w_j (u_j - a_s)^T (u_j - a_s)` (the taps'
    /// spread around their blend; the anchors' right-hand side is `epsilon A^T W b`, a
    /// multiple of the data's own) and, after dividing by `1 + epsilon`,
    /// `P = kappa sum_s ...` with `kappa = epsilon / (1 + epsilon)` in `[0, 1)`
    /// ([`Sampling::anchor`]). Zero under nearest sampling (one tap per sample).
    pub fn spread_gram(&self, basis_u: MatRef<'_, f64>, c: usize, samples: &[usize]) -> Mat<f64> {
        let k = basis_u.ncols();
        let kappa = self.anchor;
        let taps: usize = samples
            .iter()
            .map(|&s| self.taps[self.images[c][s]].len())
            .sum();
        // Row i of the design is sample i's blend a_s.
        let blend = self.design(basis_u, c, samples);
        let mut g = Mat::<f64>::zeros(taps, k);
        let mut r = 0;
        for (i, &s) in samples.iter().enumerate() {
            let ws = self.weight(c, s);
            for &(row, w) in &self.taps[self.images[c][s]] {
                let scale = (kappa * ws * w).sqrt();
                for j in 0..k {
                    g[(r, j)] = scale * (basis_u[(row, j)] - blend[(i, j)]);
                }
                r += 1;
            }
        }
        gram(g.as_ref(), g.as_ref())
    }

    /// `SU` of channel `c` restricted to its samples `samples` (indices into the
    /// channel's samples): row `i` is `sum_j w_j U[row_j]` over the taps of sample
    /// `samples[i]`'s image.
    pub fn design(&self, basis_u: MatRef<'_, f64>, c: usize, samples: &[usize]) -> Mat<f64> {
        let k = basis_u.ncols();
        let mut su = Mat::<f64>::zeros(samples.len(), k);
        for (i, &s) in samples.iter().enumerate() {
            for &(row, w) in &self.taps[self.images[c][s]] {
                for j in 0..k {
                    su[(i, j)] += w * basis_u[(row, j)];
                }
            }
        }
        su
    }

    /// `SU` of channel `c` over all its samples.
    pub fn design_all(&self, basis_u: MatRef<'_, f64>, c: usize) -> Mat<f64> {
        let all: Vec<usize> = (0..self.len(c)).collect();
        self.design(basis_u, c, &all)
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

/// `M = ((SU)^T SU + lambda^2 I)^-1 (SU)^T` (k x n) for the design matrix `su` (n x k,
/// [`Sampling::design`]), f64.
pub fn shared_inverse(
    su: MatRef<'_, f64>,
    lambda: f64,
    channel: &'static str,
) -> Result<Mat<f64>, SolveError> {
    shared_inverse_with(su, None, lambda, channel)
}

/// [`shared_inverse`] with `extra` (k x k, symmetric positive semi-definite) added to the
/// normal equations: `M = ((SU)^T SU + P + lambda^2 I)^-1 (SU)^T`.
pub fn shared_inverse_with(
    su: MatRef<'_, f64>,
    extra: Option<MatRef<'_, f64>>,
    lambda: f64,
    channel: &'static str,
) -> Result<Mat<f64>, SolveError> {
    let (n, k) = (su.nrows(), su.ncols());
    let mut g = gram(su, su);
    if let Some(p) = extra {
        g += p;
    }
    for j in 0..k {
        g[(j, j)] += lambda * lambda;
    }
    let llt = g.llt(faer::Side::Lower).map_err(|_| SolveError::Singular {
        channel,
        samples: n,
        rank: k,
    })?;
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
        let mut out = Vec::with_capacity(images.len());
        for (index, ci) in images.into_iter().enumerate() {
            let n = ci.image.width * ci.image.height;
            if n != texels {
                return Err(SolveError::Size {
                    index,
                    found: n,
                    expected: texels,
                });
            }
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
            out.push((ci.entry.kind, planes));
        }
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
    sampling: &Sampling,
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
pub fn gather_transposed(
    stack: &Stack,
    sampling: &Sampling,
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
pub fn gather_transposed_into(
    stack: &Stack,
    sampling: &Sampling,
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
    sampling: &Sampling,
    c: usize,
    t0: usize,
    t1: usize,
) -> (Mat<f64>, Vec<bool>) {
    let (rows, flagged) = encode_rows(stack, sampling, c, t0, t1);
    let sb = Mat::<f64>::from_fn(rows.len(), t1 - t0, |s, t| rows[s][t]);
    (sb, flagged)
}

/// Coefficients of one channel: k x texels, f32 (what the GPU computes).
pub type Coefficients = Mat<f32>;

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
    sampling: &Sampling,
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
pub type ChunkSink<'a, E> = dyn FnMut(usize, [Coefficients; 3]) -> Result<(), E> + 'a;

impl std::ops::AddAssign for FlaggedCounts {
    fn add_assign(&mut self, o: Self) {
        self.partial += o.partial;
        self.empty += o.empty;
    }
}

/// The faer reference, chunk by chunk: `chunk` texels are gathered, multiplied and their
/// flagged texels solved, then handed to `sink`.
pub fn reconstruct_cpu_chunks<E: From<SolveError>>(
    basis: &Basis,
    stack: &Stack,
    sampling: &Sampling,
    lambda: Lambda,
    chunk: usize,
    sink: &mut ChunkSink<'_, E>,
) -> Result<[FlaggedCounts; 3], E> {
    CpuProblem::new(basis, sampling, lambda)?.solve_chunks(stack, chunk, sink)
}

/// The part of the CPU solve shared by every texel: the three shared inverses
/// `((SU)^T SU + lambda^2 I)^-1 (SU)^T` (f64, stored f32). Made once per capture, then
/// applied to any number of stacks (row blocks of one capture, say).
pub struct CpuProblem<'a> {
    basis: &'a Basis,
    sampling: &'a Sampling,
    lambda: Lambda,
    inverses: Vec<Mat<f32>>,
    /// Per channel, the prior's constant ([`Sampling::inverse_and_shift`]), if any.
    shifts: Vec<Option<Vec<f32>>>,
    /// Seconds: making the inverses, then gather, multiply and flagged texels summed over
    /// every chunk solved so far.
    seconds: std::cell::Cell<[f64; 4]>,
}

impl<'a> CpuProblem<'a> {
    /// Checks the weights and computes the shared inverses.
    pub fn new(
        basis: &'a Basis,
        sampling: &'a Sampling,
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
    pub fn solve_chunks<E: From<SolveError>>(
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
pub fn add_shift(coef: &mut Coefficients, d: &[f32]) {
    for t in 0..coef.ncols() {
        for (j, &x) in d.iter().enumerate() {
            coef[(j, t)] += x;
        }
    }
}

/// Collects chunks into whole coefficient matrices (k x texels per channel).
pub fn assemble<E>(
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
    sampling: &Sampling,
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

/// The reconstructed BTF: the basis as the left factor and the coefficients as `SxV`,
/// color model 11, the basis's directions.
pub fn to_btf(
    basis: &Basis,
    width: usize,
    height: usize,
    coef: &[Coefficients; 3],
    scalar: crate::formats::Scalar,
) -> crate::formats::dfmf::FactorizedBtf {
    btf_of(basis, width, height, Some(coef), scalar)
}

/// The reconstructed BTF's layout without its factors (empty `U` and `SxV`), for
/// [`crate::formats::dfmf::StreamWriter::create_with_u`] with the basis's `U`.
pub fn btf_skeleton(
    basis: &Basis,
    width: usize,
    height: usize,
    scalar: crate::formats::Scalar,
) -> crate::formats::dfmf::FactorizedBtf {
    btf_of(basis, width, height, None, scalar)
}

fn btf_of(
    basis: &Basis,
    width: usize,
    height: usize,
    coef: Option<&[Coefficients; 3]>,
    scalar: crate::formats::Scalar,
) -> crate::formats::dfmf::FactorizedBtf {
    use rayon::prelude::*;
    let channels = (0..3)
        .into_par_iter()
        .map(|c| {
            let bc = &basis.channels[c];
            let k = bc.u.ncols();
            let Some(co) = coef.map(|co| &co[c]) else {
                return crate::formats::dfmf::Channel {
                    scalar,
                    components: k,
                    sigma: bc.sigma.clone(),
                    u: Vec::new(),
                    sxv: Vec::new(),
                };
            };
            let texels = co.ncols();
            let u = crate::layout::row_major_of(bc.u.as_ref(), |x| x);
            let mut sxv = vec![0.0; texels * k];
            sxv.par_chunks_mut(k.max(1))
                .enumerate()
                .for_each(|(t, dst)| {
                    let col = co.col(t);
                    for (d, &x) in dst.iter_mut().zip(col.iter()) {
                        *d = x as f64;
                    }
                });
            crate::formats::dfmf::Channel {
                scalar,
                components: k,
                sigma: bc.sigma.clone(),
                u,
                sxv,
            }
        })
        .collect();
    crate::formats::dfmf::FactorizedBtf::model11(
        &basis.views,
        &basis.lights,
        width,
        height,
        channels,
    )
}
