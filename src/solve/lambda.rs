//! Choosing the Tikhonov weights without ground truth: K-fold cross-validation over the
//! capture's view-light pairs.
//!
//! The reconstruction's task is to predict directions nobody measured, so the weights are
//! scored on exactly that: the capture's samples are split by view zenith (rings of 7.5
//! degrees: a TAC7-style device's cameras), and each ring's measurements are predicted
//! from coefficients solved on the other rings. The score of a lambda is the mean
//! squared prediction error in linear units, as an image is judged: luminance as
//! `exp(pred) - exp(b)` (the solve is in log Y), chroma as `Y (pred - b)` (the solve is in
//! U/Y, V/Y), summed over a seeded sample of the capture's texels (texels with an invalid
//! sample are left out). Luminance (Y) picks `LY`, the two color channels (U and V
//! together) pick `LC`. Of the curve, the one-standard-error rule (Hastie, Tibshirani and
//! Friedman, *The Elements of Statistical Learning*, 7.10) takes the largest lambda whose
//! score is within one standard error over the folds of the minimum: the held-out rings
//! are still measured directions, and those nobody measured (grazing, between the
//! turntable steps) need at least as much prior. Measured on held-out synthetic leather
//! and fabric (`tests/lambda_auto.rs`): the minimum itself chose weights 2x to 4x too small
//! and 14-27% more image error than the best of a ground-truth grid; with the rule, within
//! 2%. Scoring in the encoded domain instead of linear units was worse still.
//!
//! One symmetric eigendecomposition per fold and channel makes every lambda cheap: with
//! `A_train^T A_train = Q E Q^T`, the coefficients are `Q diag(1 / (e + lambda^2)) Q^T
//! A_train^T b` (the thin SVD's `Q diag(s / (s^2 + lambda^2)) P^T b`), so the held-out
//! prediction is `(A_test Q) diag(w) (Q^T A_train^T b)`, one small product per lambda on a
//! log grid, refined by golden-section search around the grid's best. The decomposition
//! is f64; the products that only score a lambda are f32. The texel sample is 512 (at the
//! paper's scale, 784 samples and k = 512, the choice took 3.0 to 3.9 s over 2048 texels
//! with a thin SVD and f64 products, 1.8 to 2.2 s with the decompositions and f32, and
//! 0.6 s over 512 texels; the same weights there, and the same weights and scores on all
//! 12 cases of the fidelity benchmark's development set, `docs/method.md#lambda-cost`:
//! 400,000 held-out residuals per lambda are plenty for choosing two numbers).
//!
//! The texel sample is drawn with a fixed seed from the stack it is given;
//! `reconstruct` gives it rows spread evenly over the whole capture
//! (`crate::reconstruct::sample_rows`), so every texel tile of one capture picks the same
//! values.

use faer::{Mat, MatRef, Par};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use serde::Serialize;

use super::{encoded, Lambda, SampleMap, SolveError, Stack};
use crate::basis::Basis;

/// Settings of the automatic choice.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AutoLambda {
    /// Texels sampled from the capture (all texels if fewer; 512 by default).
    pub texels: usize,
    /// Seed of the fold split and the texel sample.
    pub seed: u64,
    /// Grid points per channel (log-spaced), before refinement.
    pub grid: usize,
    /// Also hold out light-zenith rings, each a fold of its own beside the view rings: a
    /// lambda is then also scored on predicting lights nobody measured, not only views.
    pub light_folds: bool,
    /// Score each held-out sample at its nearest stored row (what the written BTF holds
    /// there) instead of through the sampling's blend of rows: under interpolated
    /// sampling a row that is only ever blended is then scored too.
    pub score_rows: bool,
    /// Take the curve's minimum instead of the one-standard-error rule's larger lambda.
    pub minimum: bool,
    /// The rule's tolerance in standard errors: the largest lambda whose score is within
    /// this many standard errors of the minimum (0 is the minimum). `None`: the
    /// reconstruction's own, 1 (the one-standard-error rule) for a class basis,
    /// [`crate::residual::RESIDUAL_STANDARD_ERRORS`] for a carrier reconstruction's
    /// residual.
    pub standard_errors: Option<f64>,
}

impl AutoLambda {
    /// The names the command line and the Python module give the automatic choices.
    pub const NAMES: [&'static str; 3] = ["auto", "auto-min", "auto-1se"];

    /// The automatic choice a name in [`AutoLambda::NAMES`] stands for (case and
    /// surrounding blanks ignored): `auto` the default (for a carrier reconstruction's
    /// residual, half a standard error), `auto-min` the curve's minimum, `auto-1se` one
    /// standard error for every basis.
    pub fn from_name(name: &str) -> Option<AutoLambda> {
        let n = name.trim();
        let named = |s: &str| n.eq_ignore_ascii_case(s);
        if named("auto") {
            Some(AutoLambda::default())
        } else if named("auto-min") {
            Some(AutoLambda {
                minimum: true,
                ..AutoLambda::default()
            })
        } else if named("auto-1se") {
            Some(AutoLambda {
                standard_errors: Some(1.0),
                ..AutoLambda::default()
            })
        } else {
            None
        }
    }

    /// The tolerance [`choose_lambda`] applies, in standard errors: 0 with
    /// [`AutoLambda::minimum`], else [`AutoLambda::standard_errors`] (1 when `None`, or
    /// when it is not a finite number >= 0).
    pub fn tolerance(&self) -> f64 {
        if self.minimum {
            0.0
        } else {
            self.standard_errors
                .filter(|k| k.is_finite() && *k >= 0.0)
                .unwrap_or(1.0)
        }
    }
}

impl Default for AutoLambda {
    fn default() -> Self {
        Self {
            texels: 512,
            seed: 0x5eed,
            grid: 25,
            light_folds: false,
            score_rows: false,
            minimum: false,
            standard_errors: None,
        }
    }
}

/// How the weights are set.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LambdaSetting {
    /// Given by the user.
    Given(Lambda),
    /// Chosen by cross-validation.
    Auto(AutoLambda),
}

impl From<Lambda> for LambdaSetting {
    fn from(l: Lambda) -> Self {
        LambdaSetting::Given(l)
    }
}

/// One point of a cross-validation curve.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct CurvePoint {
    /// The weight.
    pub lambda: f64,
    /// Mean squared held-out prediction error (encoded domain), per sample.
    pub error: f64,
}

/// The curve of one weight and its minimum.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Curve {
    /// `luminance` or `color`.
    pub weight: String,
    /// Grid and refinement points, sorted by lambda.
    pub points: Vec<CurvePoint>,
    /// The chosen lambda.
    pub chosen: f64,
    /// Its error.
    pub error: f64,
    /// The rule's bound: the minimum's error plus [`LambdaChoice::standard_errors`]
    /// standard errors over the folds (the chosen lambda is the largest within it); NaN
    /// without a curve.
    pub bound: f64,
}

/// The outcome of [`choose_lambda`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LambdaChoice {
    /// The chosen weights.
    #[serde(serialize_with = "ser_lambda")]
    pub lambda: Lambda,
    /// Luminance, then color.
    pub curves: Vec<Curve>,
    /// Folds used (view zenith rings with samples).
    pub folds: usize,
    /// Texels scored.
    pub texels: usize,
    /// Seed.
    pub seed: u64,
    /// The rule that picked the weights from the curves: `one-standard-error`,
    /// `minimum` ([`AutoLambda::minimum`]) or `standard-errors` (another tolerance,
    /// [`LambdaChoice::standard_errors`]).
    pub rule: &'static str,
    /// The rule's tolerance in standard errors ([`AutoLambda::tolerance`]).
    pub standard_errors: f64,
}

/// The name of the rule of tolerance `k` ([`LambdaChoice::rule`]).
pub(crate) fn rule_name(k: f64) -> &'static str {
    if k == 0.0 {
        "minimum"
    } else if k == 1.0 {
        "one-standard-error"
    } else {
        "standard-errors"
    }
}

fn ser_lambda<S: serde::Serializer>(l: &Lambda, s: S) -> Result<S::Ok, S::Error> {
    [l.luminance, l.color].serialize(s)
}

/// The encoded measurements of channel `c` at the sampled texels (samples x texels).
/// A seeded sample of up to `count` texels (at least one) whose every sample of every
/// channel is valid, drawn from the whole stack.
pub(crate) fn sample_texels(
    stack: &Stack,
    sampling: &SampleMap,
    count: usize,
    seed: u64,
) -> Vec<usize> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut candidates: Vec<usize> = (0..stack.texels).collect();
    candidates.shuffle(&mut rng);
    let mut texels = Vec::with_capacity(count.min(stack.texels));
    for t in candidates {
        if texels.len() >= count.max(1) {
            break;
        }
        let ok = (0..3).all(|c| {
            sampling.images[c]
                .iter()
                .all(|&i| encoded(stack, i, c, t).is_some())
        });
        if ok {
            texels.push(t);
        }
    }
    texels
}

/// The encoded samples of channel `c` at `texels` (samples x texels; NaN where invalid).
pub(crate) fn measurements(
    stack: &Stack,
    sampling: &SampleMap,
    c: usize,
    texels: &[usize],
) -> Mat<f64> {
    let imgs = &sampling.images[c];
    Mat::from_fn(imgs.len(), texels.len(), |s, t| {
        encoded(stack, imgs[s], c, texels[t]).unwrap_or(f64::NAN)
    })
}

/// One fold of one channel, prepared for any lambda: the held-out prediction is
/// `G diag(1 / (e + lambda^2)) C` (see [`prepare_fold`]).
struct Fold {
    /// Eigenvalues `e` of the training Gram matrix (the squared singular values of
    /// `A_train`), clamped at 0.
    e: Vec<f64>,
    /// `G` (n_test x r), f32: the prediction is scored, not solved, in f32.
    g: Mat<f32>,
    /// `C` (r x texels), f32.
    c: Mat<f32>,
    /// `b_test` (n_test x texels); for luminance `exp(b_test)`, what its error is
    /// scored against.
    b_test: Mat<f32>,
    /// The prior's value at each test sample (`A_test m`; zeros under the zero prior):
    /// the fold is solved for `b - A m` and predicts `A_test m` plus its solution.
    o_test: Vec<f32>,
    /// Linear luminance of each test sample (n_test x texels): the color channels' errors
    /// are scored as linear chroma, `Y (pred - b)`; `None` for luminance itself, scored as
    /// `exp(pred) - exp(b)`.
    y_test: Option<Mat<f32>>,
}

impl Fold {
    /// The largest singular value of `A_train`.
    fn top(&self) -> f64 {
        self.e.iter().copied().fold(0.0, f64::max).sqrt()
    }
}

/// `root_w`: per sample, the square root of its weight in the fit
/// ([`SampleMap::weights`]); the training rows are weighted, the held-out ones scored as
/// they are. `offsets`: the prior's value at each sample (`A m`,
/// [`SampleMap::prior_values`]), `None` under the zero prior.
///
/// The Tikhonov solution `(A^T A + lambda^2 I)^-1 A^T b` for every lambda from one
/// symmetric eigendecomposition (f64) of the smaller Gram matrix of `A = A_train`
/// (n x k): with `A^T A = Q E Q^T` (k <= n) the prediction is
/// `(A_test Q) diag(1 / (e + lambda^2)) (Q^T A^T b)`; with `A A^T = P E P^T` (n < k) it is
/// `(A_test A^T P) diag(1 / (e + lambda^2)) (P^T b)`. Both are the SVD's
/// `Q diag(s / (s^2 + lambda^2)) P^T b`, several times cheaper than the thin SVD, and well
/// conditioned for every lambda of the search (its smallest `lambda^2` is `1e-10` of the
/// largest `e`, far above the eigenvalues' rounding).
fn prepare_fold(
    (su, su_test): (MatRef<'_, f64>, MatRef<'_, f64>),
    extra: Option<&Mat<f64>>,
    b: &Mat<f64>,
    y: Option<&Mat<f64>>,
    root_w: &[f64],
    offsets: Option<(&[f64], &[f64])>,
    (train, test): (&[usize], &[usize]),
) -> Result<Option<Fold>, SolveError> {
    use faer::linalg::matmul::matmul;
    use faer::Accum::Replace;
    if train.is_empty() || test.is_empty() {
        return Ok(None);
    }
    let k = su.ncols();
    let par = Par::rayon(0);
    let a_train = Mat::<f64>::from_fn(train.len(), k, |i, j| root_w[train[i]] * su[(train[i], j)]);
    let a_test = Mat::<f64>::from_fn(test.len(), k, |i, j| su_test[(test[i], j)]);
    let o = |s: usize| offsets.map_or(0.0, |o| o.0[s]);
    let b_train = Mat::<f64>::from_fn(train.len(), b.ncols(), |i, t| {
        root_w[train[i]] * (b[(train[i], t)] - o(train[i]))
    });
    // With extra terms in the normal equations only the k x k Gram matrix holds them.
    let wide = train.len() < k && extra.is_none();
    let f32_of =
        |m: MatRef<'_, f64>| Mat::<f32>::from_fn(m.nrows(), m.ncols(), |i, j| m[(i, j)] as f32);
    let mut h = if wide {
        Mat::<f64>::zeros(train.len(), train.len())
    } else {
        Mat::<f64>::zeros(k, k)
    };
    if wide {
        matmul(
            h.as_mut(),
            Replace,
            a_train.as_ref(),
            a_train.transpose(),
            1.0,
            par,
        );
    } else {
        matmul(
            h.as_mut(),
            Replace,
            a_train.transpose(),
            a_train.as_ref(),
            1.0,
            par,
        );
        if let Some(p) = extra {
            h += p;
        }
    }
    let evd = h
        .self_adjoint_eigen(faer::Side::Lower)
        .map_err(|_| SolveError::Svd)?;
    let e: Vec<f64> = (0..evd.U().ncols())
        .map(|i| evd.S().column_vector()[i].max(0.0))
        .collect();
    let r = e.len();
    // The eigenvectors are f64; the products below only score, in f32.
    let vecs = f32_of(evd.U());
    let a_train = f32_of(a_train.as_ref());
    let a_test = f32_of(a_test.as_ref());
    let b_train = f32_of(b_train.as_ref());
    let mut g = Mat::<f32>::zeros(test.len(), r);
    let mut c = Mat::<f32>::zeros(r, b.ncols());
    if wide {
        // G = A_test A^T P, C = P^T b.
        let mut ap = Mat::<f32>::zeros(k, r);
        matmul(
            ap.as_mut(),
            Replace,
            a_train.transpose(),
            vecs.as_ref(),
            1.0,
            par,
        );
        matmul(g.as_mut(), Replace, a_test.as_ref(), ap.as_ref(), 1.0, par);
        matmul(
            c.as_mut(),
            Replace,
            vecs.transpose(),
            b_train.as_ref(),
            1.0,
            par,
        );
    } else {
        // G = A_test Q, C = (A Q)^T b.
        let mut aq = Mat::<f32>::zeros(train.len(), r);
        matmul(
            aq.as_mut(),
            Replace,
            a_train.as_ref(),
            vecs.as_ref(),
            1.0,
            par,
        );
        matmul(
            g.as_mut(),
            Replace,
            a_test.as_ref(),
            vecs.as_ref(),
            1.0,
            par,
        );
        matmul(
            c.as_mut(),
            Replace,
            aq.transpose(),
            b_train.as_ref(),
            1.0,
            par,
        );
    }
    let o_test: Vec<f32> = test
        .iter()
        .map(|&s| offsets.map_or(0.0, |o| o.1[s]) as f32)
        .collect();
    // Luminance is scored as exp(pred) - exp(b): exp(b) once here.
    let b_test = Mat::<f32>::from_fn(test.len(), b.ncols(), |i, t| {
        let v = b[(test[i], t)];
        (if y.is_none() { v.exp() } else { v }) as f32
    });
    let y_test =
        y.map(|y| Mat::<f32>::from_fn(test.len(), b.ncols(), |i, t| y[(test[i], t)] as f32));
    Ok(Some(Fold {
        e,
        g,
        c,
        b_test,
        o_test,
        y_test,
    }))
}

/// Sum of squared held-out errors and the count of predicted values at `lambda`, over
/// the first `texels` of the fold's texels (all when larger).
fn fold_error(f: &Fold, lambda: f64, texels: usize) -> (f64, usize) {
    let l2 = lambda * lambda;
    let n = texels.min(f.c.ncols());
    let w: Vec<f32> = f.e.iter().map(|&e| (1.0 / (e + l2)) as f32).collect();
    let gw = Mat::<f32>::from_fn(f.g.nrows(), f.g.ncols(), |i, j| f.g[(i, j)] * w[j]);
    let mut pred = Mat::<f32>::zeros(f.g.nrows(), n);
    faer::linalg::matmul::matmul(
        pred.as_mut(),
        faer::Accum::Replace,
        gw.as_ref(),
        f.c.as_ref().subcols(0, n),
        1.0,
        Par::rayon(0),
    );
    let mut sum = 0.0f64;
    for t in 0..n {
        let (p, b) = (pred.col(t), f.b_test.col(t));
        let mut col = 0.0f32;
        match &f.y_test {
            None => {
                for i in 0..p.nrows() {
                    let d = (p[i] + f.o_test[i]).exp() - b[i];
                    col += d * d;
                }
            }
            Some(y) => {
                let y = y.col(t);
                for i in 0..p.nrows() {
                    let d = y[i] * (p[i] + f.o_test[i] - b[i]);
                    col += d * d;
                }
            }
        }
        sum += col as f64;
    }
    (sum, pred.nrows() * n)
}

/// Chooses `(LY, LC)` by cross-validation (module docs).
pub fn choose_lambda(
    basis: &Basis,
    stack: &Stack,
    sampling: &SampleMap,
    opts: &AutoLambda,
) -> Result<LambdaChoice, SolveError> {
    let texels = sample_texels(stack, sampling, opts.texels, opts.seed);
    if texels.is_empty() {
        return Err(SolveError::NoValidTexels);
    }
    let tolerance = opts.tolerance();
    // Folds over distinct basis views: a held-out fold is whole views with all their
    // lights, as the directions the reconstruction must predict are (rows of one pair or
    // one view never straddle the split).
    let nl = basis.lights.len().max(1);
    let zen = |row: usize| (basis.views.get(row / nl).theta.to_degrees() / 7.5).round() as usize;
    let mut distinct: Vec<usize> = sampling.rows[0].iter().map(|&r| zen(r)).collect();
    distinct.sort_unstable();
    distinct.dedup();
    if distinct.len() < 2 {
        // One ring: nothing to hold out that the others could predict.
        return Err(SolveError::OneRing);
    }
    let folds = distinct.len();
    let fold_of = |row: usize| distinct.iter().position(|&v| v == zen(row)).unwrap_or(0) % folds;
    // Light rings, when asked: folds `folds..folds + light_rings`.
    let lzen = |row: usize| (basis.lights.get(row % nl).theta.to_degrees() / 7.5).round() as usize;
    let mut light_rings: Vec<usize> = if opts.light_folds {
        sampling.rows[0].iter().map(|&r| lzen(r)).collect()
    } else {
        Vec::new()
    };
    light_rings.sort_unstable();
    light_rings.dedup();
    if light_rings.len() < 2 {
        light_rings.clear();
    }
    let held_out = |f: usize, row: usize| {
        if f < folds {
            fold_of(row) == f
        } else {
            light_rings[f - folds] == lzen(row)
        }
    };

    let mut channel_folds: Vec<Vec<Fold>> = Vec::with_capacity(3);
    let mut smax = [0.0f64; 3];
    for (c, top) in smax.iter_mut().enumerate() {
        let rows = &sampling.rows[c];
        let bu = basis.channels[c].u.as_ref();
        let su = sampling.design_all(bu, c);
        let su_test = if opts.score_rows {
            Mat::<f64>::from_fn(rows.len(), bu.ncols(), |i, j| bu[(rows[i], j)])
        } else {
            su.clone()
        };
        let root_w: Vec<f64> = (0..rows.len())
            .map(|i| sampling.weight(c, i).sqrt())
            .collect();
        let b = measurements(stack, sampling, c, &texels);
        // The prior's values through the fit's design and through the scored one.
        let offsets = sampling.prior_mean.as_ref().map(|m| {
            let at = |a: &Mat<f64>| super::mat_vec(a.as_ref(), &m[c]);
            (at(&su), at(&su_test))
        });
        // The linear luminance of each color sample's image, to score chroma linearly.
        let y = (c > 0).then(|| {
            let imgs = &sampling.images[c];
            Mat::<f64>::from_fn(imgs.len(), texels.len(), |s, t| {
                encoded(stack, imgs[s], 0, texels[t]).map_or(0.0, |e| e.exp() - crate::color::EPS)
            })
        });
        let mut fs = Vec::new();
        for f in 0..folds + light_rings.len() {
            let (test, train): (Vec<usize>, Vec<usize>) =
                (0..rows.len()).partition(|&i| held_out(f, rows[i]));
            let split = (&train[..], &test[..]);
            let o = offsets.as_ref().map(|(a, b)| (&a[..], &b[..]));
            let designs = (su.as_ref(), su_test.as_ref());
            // The tap anchors of the fold's training samples.
            let extra = (sampling.anchor > 0.0).then(|| sampling.spread_gram(bu, c, &train));
            if let Some(fold) =
                prepare_fold(designs, extra.as_ref(), &b, y.as_ref(), &root_w, o, split)?
            {
                *top = top.max(fold.top());
                fs.push(fold);
            }
        }
        channel_folds.push(fs);
    }
    // A weight whose samples no fold splits (the color images all on one view-zenith
    // ring, say) has no curve: refuse rather than keep a default silently.
    for (weight, c) in [("luminance", 0), ("color", 1)] {
        // (A weight without samples, a mono-only capture's color, has nothing to choose.)
        if channel_folds[c].is_empty() && !sampling.rows[c].is_empty() {
            let mut rings: Vec<usize> = sampling.rows[c].iter().map(|&r| zen(r)).collect();
            rings.sort_unstable();
            rings.dedup();
            return Err(SolveError::WeightNotCrossValidated {
                weight,
                samples: sampling.rows[c].len(),
                rings: rings.len(),
            });
        }
    }
    let score = |channels: &[usize], lambda: f64| -> f64 {
        let (mut sum, mut n) = (0.0, 0usize);
        for &c in channels {
            for f in &channel_folds[c] {
                let (s, k) = fold_error(f, lambda, usize::MAX);
                sum += s;
                n += k;
            }
        }
        if n == 0 {
            f64::INFINITY
        } else {
            sum / n as f64
        }
    };
    // Per fold (channels summed): mean squared error, for the standard error of the score.
    let per_fold = |channels: &[usize], lambda: f64| -> Vec<f64> {
        let k = channels
            .iter()
            .map(|&c| channel_folds[c].len())
            .max()
            .unwrap_or(0);
        (0..k)
            .map(|f| {
                let (mut sum, mut n) = (0.0, 0usize);
                for &c in channels {
                    if let Some(fold) = channel_folds[c].get(f) {
                        let (s, m) = fold_error(fold, lambda, usize::MAX);
                        sum += s;
                        n += m;
                    }
                }
                sum / n.max(1) as f64
            })
            .collect()
    };
    let mut curves = Vec::with_capacity(2);
    let mut chosen = [0.0f64; 2];
    for (w, (name, channels)) in [("luminance", vec![0usize]), ("color", vec![1, 2])]
        .into_iter()
        .enumerate()
    {
        let top = channels.iter().map(|&c| smax[c]).fold(0.0, f64::max);
        if top == 0.0 || channels.iter().all(|&c| channel_folds[c].is_empty()) {
            // No samples (a mono-only capture has no color): nothing to choose from.
            curves.push(Curve {
                weight: name.into(),
                points: Vec::new(),
                chosen: 1.0,
                error: f64::NAN,
                bound: f64::NAN,
            });
            chosen[w] = 1.0;
            continue;
        }
        let (lo, hi) = ((top * 1e-5).ln(), (top * 3.0).ln());
        let n = opts.grid.max(3);
        let mut points: Vec<CurvePoint> = (0..n)
            .map(|i| {
                let lambda = (lo + (hi - lo) * i as f64 / (n - 1) as f64).exp();
                CurvePoint {
                    lambda,
                    error: score(&channels, lambda),
                }
            })
            .collect();
        let best = (0..n)
            .min_by(|&a, &b| points[a].error.total_cmp(&points[b].error))
            .expect("grid");
        // Golden-section search in log lambda between the best's neighbours.
        let (mut a, mut b) = (
            points[best.saturating_sub(1)].lambda.ln(),
            points[(best + 1).min(n - 1)].lambda.ln(),
        );
        let phi = (5f64.sqrt() - 1.0) / 2.0;
        let mut x1 = b - phi * (b - a);
        let mut x2 = a + phi * (b - a);
        let mut f1 = score(&channels, x1.exp());
        let mut f2 = score(&channels, x2.exp());
        points.push(CurvePoint {
            lambda: x1.exp(),
            error: f1,
        });
        points.push(CurvePoint {
            lambda: x2.exp(),
            error: f2,
        });
        for _ in 0..12 {
            if f1 < f2 {
                b = x2;
                x2 = x1;
                f2 = f1;
                x1 = b - phi * (b - a);
                f1 = score(&channels, x1.exp());
                points.push(CurvePoint {
                    lambda: x1.exp(),
                    error: f1,
                });
            } else {
                a = x1;
                x1 = x2;
                f1 = f2;
                x2 = a + phi * (b - a);
                f2 = score(&channels, x2.exp());
                points.push(CurvePoint {
                    lambda: x2.exp(),
                    error: f2,
                });
            }
        }
        points.sort_by(|p, q| p.lambda.total_cmp(&q.lambda));
        let mut min = points
            .iter()
            .copied()
            .min_by(|p, q| p.error.total_cmp(&q.error))
            .expect("points");
        let bound;
        {
            // The one-standard-error rule: the largest lambda whose score is within one
            // standard error (over folds) of the minimum. Held-out folds are measured
            // directions; the directions nobody measured need at least as much prior.
            let f = per_fold(&channels, min.lambda);
            let k = f.len().max(2) as f64;
            let mean = f.iter().sum::<f64>() / k;
            let var = f.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (k - 1.0);
            let se = (var / k).sqrt();
            bound = min.error + tolerance * se;
            if let Some(p) = points.iter().rev().find(|p| {
                tolerance > 0.0 && p.lambda >= min.lambda && p.error <= min.error + tolerance * se
            }) {
                min = *p;
            }
        }
        chosen[w] = min.lambda;
        curves.push(Curve {
            weight: name.into(),
            points,
            chosen: min.lambda,
            error: min.error,
            bound,
        });
    }
    Ok(LambdaChoice {
        lambda: Lambda {
            luminance: chosen[0],
            color: chosen[1],
        },
        curves,
        folds: folds + light_rings.len(),
        texels: texels.len(),
        seed: opts.seed,
        rule: rule_name(tolerance),
        standard_errors: tolerance,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each name stands for its rule (case and blanks ignored); anything else is no name.
    #[test]
    fn automatic_choices_by_name() {
        let [auto, min, one] = AutoLambda::NAMES.map(|n| AutoLambda::from_name(n).unwrap());
        assert_eq!(auto, AutoLambda::default());
        assert!(min.minimum && min.tolerance() == 0.0);
        assert_eq!(one.standard_errors, Some(1.0));
        assert_eq!(AutoLambda::from_name(" AUTO-1SE "), Some(one));
        for bad in ["", "auto-", "automatic", "1.5", "auto-2se"] {
            assert_eq!(AutoLambda::from_name(bad), None, "{bad:?}");
        }
    }
}
