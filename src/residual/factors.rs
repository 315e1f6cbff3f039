//! The carrier as DFMF factors, so that the residual model is written as one ordinary
//! `.btf` without recompressing the dense result (`docs/method.md#the-carrier-in-the-file`).
//!
//! A texel's carrier in color model 11, `c_t(row) = encode(carrier_t(v, l))` at every row
//! of the basis's direction sets, is a smooth function of a few parameters (albedo,
//! specular ratio, roughness, normal), so the carriers of all texels lie close to a
//! low-dimensional subspace. Per channel:
//!
//! 1. the carriers of at most [`SAMPLE_TEXELS`] texels spread over the image, at every
//!    row, give the subspace: `Q`, the leading `rank` left singular vectors of that
//!    rows x texels matrix (from the eigenvectors of its Gram matrix, f64);
//! 2. every texel's coefficients are the least-squares fit of its carrier at
//!    [`sample_rows`] (spread evenly over all rows) in that subspace:
//!    `a_t = (Q_S^T Q_S)^-1 Q_S^T c_t(S)`, one shared matrix for all texels.
//!
//! The written BTF's channel is then `[U | Q s] [r_t ; a_t / s]` (the residual's basis
//! and coefficients with the carrier's appended, `s` the carrier's singular values), the
//! sum `U r_t + Q a_t` that the DFMF readers decode.

use faer::{Mat, MatRef, Par};
use glam::DVec3;
use rayon::prelude::*;

use super::carriers::{Carriers, Luminance};
use super::ResidualError;
use crate::directions::DirectionSet;
use crate::fit::WardFit;
use crate::formats::dfmf::FactorizedBtf;

/// Most texels whose carriers span the carrier subspace.
pub const SAMPLE_TEXELS: usize = 384;

/// The carrier subspace's dimension per channel by default (`docs/method.md`: chosen on
/// the development set).
pub const DEFAULT_CARRIER_RANK: usize = 64;

/// The fewest rows at which every texel's carrier is fitted in the subspace by default
/// ([`sample_rows`]).
pub const MIN_SAMPLE_ROWS: usize = 1024;

/// Rows at which every texel's carrier is fitted in the subspace: `4 rank`, at least
/// `min_rows`, at most all, spread evenly (`i * rows / m`).
pub(crate) fn sample_rows(rows: usize, rank: usize, min_rows: usize) -> Vec<usize> {
    let m = (4 * rank).max(min_rows).min(rows);
    (0..m).map(|i| i * rows / m).collect()
}

/// One channel of the carrier's factors: `u` rows x rank (column-major, `Q diag(s)`),
/// `a` rank x texels (column `t`: texel `t`'s coefficients over `s`), `sigma` = `s`.
pub(crate) struct CarrierChannel {
    pub u: Mat<f64>,
    pub a: Mat<f64>,
    pub sigma: Vec<f64>,
}

/// The carrier of every texel of `fit` at the rows of `views` x `lights`, as `rank`
/// factors per channel (module documentation).
pub(crate) fn carrier_factors(
    fit: &WardFit,
    views: &DirectionSet,
    lights: &DirectionSet,
    rank: usize,
    min_rows: usize,
) -> Result<[CarrierChannel; 3], ResidualError> {
    let source = Source {
        held: fit,
        free: None,
    };
    factors_of(fit.texels.len(), views, lights, [rank, min_rows], &source)
}

/// The mixed carrier of [`super::NormalBlend`] as `rank` factors per channel: per view
/// `v` and texel, `(1 - w_v) c_held + w_v c_free` in the color model (`weights`: `w_v`
/// per view of `views`), the carriers of two fits of the same texels.
pub(crate) fn blended_carrier_factors(
    held: &WardFit,
    free: &WardFit,
    weights: &[f64],
    views: &DirectionSet,
    lights: &DirectionSet,
    rank: usize,
    min_rows: usize,
) -> Result<[CarrierChannel; 3], ResidualError> {
    if free.texels.len() != held.texels.len() || weights.len() != views.len() {
        return Err(ResidualError::Shape(format!(
            "carriers of {} and {} texels with {} weights for {} views",
            held.texels.len(),
            free.texels.len(),
            weights.len(),
            views.len()
        )));
    }
    let source = Source {
        held,
        free: Some((free, weights)),
    };
    factors_of(held.texels.len(), views, lights, [rank, min_rows], &source)
}

/// The encoded carrier that [`factors_of`] factors: one fit's, or two fits' mixed per
/// view, `(1 - w_v) c_held + w_v c_free` ([`blended_carrier_factors`]).
struct Source<'a> {
    held: &'a WardFit,
    free: Option<(&'a WardFit, &'a [f64])>,
}

impl Source<'_> {
    /// The carriers of `texels` (all with `None`) as columns.
    fn columns(&self, texels: Option<&[usize]>) -> Columns<'_> {
        let of = |fit: &WardFit| match texels {
            Some(ts) => Carriers::new(ts.iter().map(|&t| &fit.texels[t])),
            None => Carriers::new(fit.texels.iter()),
        };
        Columns {
            held: of(self.held),
            free: self.free.map(|(fit, w)| (of(fit), w)),
        }
    }
}

/// A [`Source`]'s carriers as columns ([`Carriers`]).
struct Columns<'a> {
    held: Carriers,
    free: Option<(Carriers, &'a [f64])>,
}

impl Columns<'_> {
    /// The encoded carriers of columns `t0..t0 + out[0].len()` at view `view` (unit
    /// direction `v`) and light `l`; `scratch` holds the free carriers while they are mixed
    /// in.
    fn at(
        &self,
        t0: usize,
        (view, v, l): (usize, DVec3, DVec3),
        out: [&mut [f64]; 3],
        scratch: &mut [Vec<f64>; 3],
    ) {
        let n = out[0].len();
        let [o0, o1, o2] = out;
        self.held
            .at(t0, v, l, Luminance::Log, [&mut *o0, &mut *o1, &mut *o2]);
        let Some((free, weights)) = &self.free else {
            return;
        };
        let w = weights[view];
        if w <= 0.0 {
            return;
        }
        for b in scratch.iter_mut() {
            b.resize(n, 0.0);
        }
        let [b0, b1, b2] = scratch;
        free.at(
            t0,
            v,
            l,
            Luminance::Log,
            [&mut b0[..n], &mut b1[..n], &mut b2[..n]],
        );
        for (o, b) in [o0, o1, o2].into_iter().zip([&*b0, &*b1, &*b2]) {
            for (a, b) in o.iter_mut().zip(&b[..n]) {
                *a = (1.0 - w) * *a + w * b;
            }
        }
    }
}

/// The encoded carrier of `source`'s `n` texels at the rows of `views` x `lights`, as
/// `rank` factors per channel, every texel fitted at [`sample_rows`] (at least
/// `min_rows`) (module documentation).
fn factors_of(
    n: usize,
    views: &DirectionSet,
    lights: &DirectionSet,
    [rank, min_rows]: [usize; 2],
    source: &Source<'_>,
) -> Result<[CarrierChannel; 3], ResidualError> {
    let (nv, nl) = (views.len(), lights.len());
    let rows = nv * nl;
    if n == 0 || rows == 0 {
        return Err(ResidualError::Shape("no texels or no directions".into()));
    }
    let stride = n.div_ceil(SAMPLE_TEXELS).max(1);
    let sampled: Vec<usize> = (0..n).step_by(stride).collect();
    let s = sampled.len();
    let rank = rank.clamp(1, s.min(rows));
    let dirs: Vec<_> = (0..rows)
        .map(|r| {
            (
                r / nl,
                views.get(r / nl).to_vec(),
                lights.get(r % nl).to_vec(),
            )
        })
        .collect();
    // The sampled texels' carriers, rows x s per channel (row-major: a row's carriers of
    // every sampled texel are computed together).
    let sub = source.columns(Some(&sampled));
    let mut carriers = [
        vec![0.0; rows * s],
        vec![0.0; rows * s],
        vec![0.0; rows * s],
    ];
    {
        let [c0, c1, c2] = &mut carriers;
        c0.par_chunks_mut(s)
            .zip(c1.par_chunks_mut(s))
            .zip(c2.par_chunks_mut(s))
            .zip(dirs.par_iter())
            .for_each_init(
                || [Vec::new(), Vec::new(), Vec::new()],
                |scratch, (((a, b), c), &dir)| sub.at(0, dir, [a, b, c], scratch),
            );
    }
    drop(sub);
    let picked = sample_rows(rows, rank, min_rows);
    let mut q_s = Vec::with_capacity(3);
    let mut channels = Vec::with_capacity(3);
    #[allow(clippy::needless_range_loop)] // three channels of parallel arrays
    for ch in 0..3 {
        let c = Mat::from_fn(rows, s, |r, j| carriers[ch][r * s + j]);
        let (q, sigma) = leading(&c, rank, ch)?;
        q_s.push(Mat::from_fn(picked.len(), q.ncols(), |i, j| {
            q[(picked[i], j)]
        }));
        let u = Mat::from_fn(rows, q.ncols(), |r, j| q[(r, j)] * sigma[j]);
        channels.push((u, sigma));
    }
    drop(carriers);
    // The shared least-squares maps (Q_S^T Q_S)^-1 Q_S^T, divided by s.
    let maps: Vec<Mat<f64>> = q_s
        .iter()
        .zip(&channels)
        .map(|(qs, (_, sigma))| {
            let g = crate::solve::gram(qs.as_ref(), qs.as_ref());
            let ridge = 1e-12 * (0..g.nrows()).map(|i| g[(i, i)]).sum::<f64>().max(1e-300);
            let g = Mat::from_fn(g.nrows(), g.ncols(), |i, j| {
                g[(i, j)] + if i == j { ridge } else { 0.0 }
            });
            let llt = g
                .llt(faer::Side::Lower)
                .map_err(|_| ResidualError::Eigen(crate::basis::CHANNEL_NAMES[0]))?;
            use faer::linalg::solvers::Solve;
            let m = llt.solve(qs.transpose().to_owned());
            Ok(Mat::from_fn(m.nrows(), m.ncols(), |i, j| {
                m[(i, j)] / sigma[i]
            }))
        })
        .collect::<Result<_, ResidualError>>()?;
    let picked_dirs: Vec<_> = picked.iter().map(|&r| dirs[r]).collect();
    // Every texel's coefficients, a chunk of texels at a time: its carriers at the picked
    // rows (texels x rows, column-major: one row's carriers of the chunk's texels are
    // computed together), times the maps.
    let all = source.columns(None);
    debug_assert_eq!(all.held.len(), n, "a column per texel");
    const CHUNK: usize = 512;
    let chunks: Vec<[Mat<f64>; 3]> = (0..n.div_ceil(CHUNK))
        .into_par_iter()
        .map_init(
            || [Vec::new(), Vec::new(), Vec::new()],
            |scratch, c| {
                let t0 = c * CHUNK;
                let nt = (t0 + CHUNK).min(n) - t0;
                let mut e = [0, 1, 2].map(|_| vec![0.0; nt * picked.len()]);
                {
                    let [e0, e1, e2] = &mut e;
                    let cols = e0
                        .chunks_exact_mut(nt)
                        .zip(e1.chunks_exact_mut(nt))
                        .zip(e2.chunks_exact_mut(nt));
                    for (((a, b), c), &dir) in cols.zip(&picked_dirs) {
                        all.at(t0, dir, [a, b, c], scratch);
                    }
                }
                [0, 1, 2].map(|ch| {
                    let e = MatRef::from_column_major_slice(&e[ch], nt, picked.len());
                    let mut a = Mat::<f64>::zeros(maps[ch].nrows(), nt);
                    faer::linalg::matmul::matmul(
                        a.as_mut(),
                        faer::Accum::Replace,
                        maps[ch].as_ref(),
                        e.transpose(),
                        1.0,
                        Par::Seq,
                    );
                    a
                })
            },
        )
        .collect();
    let mut out = Vec::with_capacity(3);
    for (ch, (u, sigma)) in channels.into_iter().enumerate() {
        let mut a = Mat::<f64>::zeros(u.ncols(), n);
        for (c, chunk) in chunks.iter().enumerate() {
            let t0 = c * CHUNK;
            a.as_mut()
                .submatrix_mut(0, t0, u.ncols(), chunk[ch].ncols())
                .copy_from(&chunk[ch]);
        }
        out.push(CarrierChannel { u, a, sigma });
    }
    Ok(out
        .try_into()
        .unwrap_or_else(|_| unreachable!("three channels")))
}

/// The leading `rank` left singular vectors (rows x rank, orthonormal) and singular
/// values of `c`, from the eigenvectors of its Gram matrix; directions whose singular
/// value is below `1e-9` of the largest are dropped.
fn leading(
    c: &Mat<f64>,
    rank: usize,
    channel: usize,
) -> Result<(Mat<f64>, Vec<f64>), ResidualError> {
    let evd = crate::solve::gram(c.as_ref(), c.as_ref())
        .self_adjoint_eigen(faer::Side::Lower)
        .map_err(|_| ResidualError::Eigen(crate::basis::CHANNEL_NAMES[channel]))?;
    let ev = evd.S().column_vector();
    let mut order: Vec<usize> = (0..ev.nrows()).collect();
    order.sort_by(|&a, &b| ev[b].total_cmp(&ev[a]));
    let top = ev[order[0]].max(0.0).sqrt();
    let kept: Vec<usize> = order
        .into_iter()
        .take(rank)
        .filter(|&i| ev[i].max(0.0).sqrt() > 1e-9 * top && top > 0.0)
        .collect();
    let kept = if kept.is_empty() { vec![0] } else { kept };
    let sigma: Vec<f64> = kept
        .iter()
        .map(|&i| ev[i].max(0.0).sqrt().max(1e-300))
        .collect();
    let vk = Mat::from_fn(c.ncols(), kept.len(), |r, j| evd.U()[(r, kept[j])]);
    let mut q = c * &vk;
    for (j, s) in sigma.iter().enumerate() {
        for r in 0..q.nrows() {
            q[(r, j)] /= s;
        }
    }
    Ok((q, sigma))
}

/// The residual model as one BTF: `residual`'s channels (the residual basis and
/// coefficients of the same texels and directions) with the carrier's factors appended.
pub(crate) fn join(
    residual: FactorizedBtf,
    carrier: [CarrierChannel; 3],
) -> Result<FactorizedBtf, ResidualError> {
    let rows = residual.views.len() * residual.lights.len();
    let n = residual.texels();
    let mut btf = residual;
    for (ch, c) in btf.channels.iter_mut().zip(carrier) {
        if c.u.nrows() != rows || c.a.ncols() != n {
            return Err(ResidualError::Shape(format!(
                "carrier factors of {} rows and {} texels for a residual of {rows} rows and {n} texels",
                c.u.nrows(),
                c.a.ncols()
            )));
        }
        let (k, kc) = (ch.components, c.sigma.len());
        let total = k + kc;
        let mut u = vec![0.0; rows * total];
        u.par_chunks_mut(total).enumerate().for_each(|(r, dst)| {
            dst[..k].copy_from_slice(&ch.u[r * k..(r + 1) * k]);
            for j in 0..kc {
                dst[k + j] = c.u[(r, j)];
            }
        });
        let mut sxv = vec![0.0; n * total];
        sxv.par_chunks_mut(total).enumerate().for_each(|(t, dst)| {
            dst[..k].copy_from_slice(&ch.sxv[t * k..(t + 1) * k]);
            for j in 0..kc {
                dst[k + j] = c.a[(j, t)];
            }
        });
        ch.sigma.extend_from_slice(&c.sigma);
        ch.components = total;
        ch.u = u;
        ch.sxv = sxv;
    }
    Ok(btf)
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)] // three channels of parallel arrays
mod tests {
    use super::*;
    use crate::fit::{FitModel, WardParams};
    use crate::residual::carrier_encoded;

    /// A fit of `n` texels cycling through a few Ward texels (one black).
    fn fit_of(n: usize) -> WardFit {
        let kinds = [
            WardParams {
                diffuse: [0.3, 0.2, 0.1],
                specular: 0.05,
                alpha: 0.15,
                normal: [0.0, 0.0, 1.0],
            },
            WardParams {
                diffuse: [0.05, 0.1, 0.4],
                specular: 0.2,
                alpha: 0.3,
                normal: [0.3, -0.2, 0.933_273],
            },
            WardParams {
                diffuse: [0.6, 0.6, 0.5],
                specular: 0.0,
                alpha: 0.6,
                normal: [0.0, 0.0, 1.0],
            },
            WardParams::EMPTY,
        ];
        WardFit {
            width: n,
            height: 1,
            model: FitModel::Ward,
            texels: (0..n).map(|t| kinds[(t * 7) % kinds.len()]).collect(),
            rms: vec![0.0; n],
            empty_texels: 0,
            alpha_min: 0.05,
            selected: [0; 3],
            capture: "<test>".into(),
        }
    }

    /// With as many components as distinct texels the factors are exact: every texel's
    /// carrier, at every row, over several coefficient chunks, appended after a residual.
    #[test]
    fn factors_reproduce_a_carrier_of_few_kinds_exactly_after_the_residual() {
        let set = DirectionSet::new(DirectionSet::ubo2014().as_slice()[..15].to_vec());
        let n = 2 * 512 + 37;
        let fit = fit_of(n);
        let f = carrier_factors(&fit, &set, &set, 4, MIN_SAMPLE_ROWS).unwrap();
        assert!(f.iter().all(|c| c.sigma.len() <= 4 && c.a.ncols() == n));
        let rows = set.len() * set.len();
        // A residual of 2 components, made-up values.
        let residual = FactorizedBtf::model11(
            &set,
            &set,
            n,
            1,
            (0..3)
                .map(|c| crate::formats::dfmf::Channel {
                    scalar: crate::formats::Scalar::F32,
                    components: 2,
                    sigma: vec![1.0, 0.5],
                    u: (0..rows * 2)
                        .map(|i| ((i * 13 + c) % 7) as f64 * 0.01)
                        .collect(),
                    sxv: (0..n * 2).map(|i| ((i * 5 + c) % 3) as f64 * 0.1).collect(),
                })
                .collect(),
        );
        let kc = f[0].sigma.len();
        let joined = join(residual.clone(), f).unwrap();
        assert_eq!(joined.channels[0].components, 2 + kc);
        assert_eq!(joined.channels[0].sigma.len(), 2 + kc);
        let mut worst = 0.0f64;
        for r in 0..rows {
            let (v, l) = (
                set.get(r / set.len()).to_vec(),
                set.get(r % set.len()).to_vec(),
            );
            for t in (0..n).step_by(11).chain([511, 512, 1023, 1024, n - 1]) {
                let e = carrier_encoded(&fit.texels[t], v, l);
                for c in 0..3 {
                    let got = joined.channels[c].value(r, t) - residual.channels[c].value(r, t);
                    worst = worst.max((got - e[c]).abs());
                }
            }
        }
        assert!(worst < 1e-8, "largest error {worst}");
    }

    /// Fewer components than kinds: still close (the subspace's leading directions), and
    /// a join of mismatched sizes is refused.
    #[test]
    fn fewer_components_approximate_and_mismatches_are_refused() {
        let set = DirectionSet::new(DirectionSet::ubo2014().as_slice()[..20].to_vec());
        let fit = fit_of(300);
        let f = carrier_factors(&fit, &set, &set, 3, MIN_SAMPLE_ROWS).unwrap();
        let rows = set.len() * set.len();
        let (mut se, mut ss) = (0.0, 0.0);
        for r in 0..rows {
            let (v, l) = (
                set.get(r / set.len()).to_vec(),
                set.get(r % set.len()).to_vec(),
            );
            for t in 0..8 {
                let e = carrier_encoded(&fit.texels[t], v, l);
                let c = &f[0];
                let a: f64 = (0..c.sigma.len()).map(|j| c.u[(r, j)] * c.a[(j, t)]).sum();
                se += (a - e[0]).powi(2);
                ss += e[0].powi(2);
            }
        }
        let rel = (se / ss).sqrt();
        assert!(rel > 1e-9 && rel < 0.05, "relative error {rel}");
        let other = FactorizedBtf::model11(
            &set,
            &set,
            299,
            1,
            (0..3)
                .map(|_| crate::formats::dfmf::Channel {
                    scalar: crate::formats::Scalar::F32,
                    components: 1,
                    sigma: vec![1.0],
                    u: vec![0.0; rows],
                    sxv: vec![0.0; 299],
                })
                .collect(),
        );
        assert!(matches!(join(other, f), Err(ResidualError::Shape(_))));
    }

    /// The mixed carrier: at a view of weight 0 the held carrier's values, at weight 1 the
    /// free one's, between the mix in the color model; exact with as many components as
    /// the two fits have kinds of texels together; mismatched inputs are refused.
    #[test]
    fn blended_factors_mix_the_two_carriers_by_view() {
        let set = DirectionSet::new(DirectionSet::ubo2014().as_slice()[..15].to_vec());
        // (Sampled every third texel, which meets every kind of `fit_of`.)
        let n = 2 * 512 + 37;
        let held = fit_of(n);
        let mut free = fit_of(n);
        for p in &mut free.texels {
            if p.diffuse[0] > 0.0 {
                p.normal = [-0.25, 0.1, (1.0f32 - 0.0725).sqrt()];
            }
        }
        let weights: Vec<f64> = (0..set.len()).map(|v| [0.0, 0.5, 1.0][v % 3]).collect();
        let f = blended_carrier_factors(&held, &free, &weights, &set, &set, 12, MIN_SAMPLE_ROWS)
            .unwrap();
        let mut worst = 0.0f64;
        for r in 0..set.len() * set.len() {
            let view = r / set.len();
            let (v, l) = (set.get(view).to_vec(), set.get(r % set.len()).to_vec());
            for t in (0..n).step_by(7).chain([511, 512, n - 1]) {
                let a = carrier_encoded(&held.texels[t], v, l);
                let b = carrier_encoded(&free.texels[t], v, l);
                let w = weights[view];
                for c in 0..3 {
                    let want = (1.0 - w) * a[c] + w * b[c];
                    let got: f64 = (0..f[c].sigma.len())
                        .map(|j| f[c].u[(r, j)] * f[c].a[(j, t)])
                        .sum();
                    worst = worst.max((got - want).abs());
                }
            }
        }
        assert!(worst < 1e-8, "largest error {worst}");
        // All weights 0: the held carrier's own factors.
        let zero = vec![0.0; set.len()];
        let f0 =
            blended_carrier_factors(&held, &free, &zero, &set, &set, 4, MIN_SAMPLE_ROWS).unwrap();
        let g = carrier_factors(&held, &set, &set, 4, MIN_SAMPLE_ROWS).unwrap();
        for c in 0..3 {
            assert_eq!(f0[c].sigma, g[c].sigma);
            assert_eq!(f0[c].a, g[c].a);
        }
        assert!(matches!(
            blended_carrier_factors(&held, &free, &weights[1..], &set, &set, 4, MIN_SAMPLE_ROWS),
            Err(ResidualError::Shape(_))
        ));
        assert!(matches!(
            blended_carrier_factors(
                &held,
                &fit_of(n - 1),
                &weights,
                &set,
                &set,
                4,
                MIN_SAMPLE_ROWS
            ),
            Err(ResidualError::Shape(_))
        ));
    }
}
