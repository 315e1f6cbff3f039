//! A per-texel prior mean: an analytic model of the capture (the per-texel Ward fit of
//! [`crate::fit`]) projected onto the class basis, so that the fit shrinks each texel's
//! coefficients toward what that model predicts instead of toward zero
//! (`docs/method.md#ward-prior`). Above both `solve` (the shared inverse it reuses) and
//! `eval` (the [`Appearance`] it projects), so it is a module of its own.
//!
//! With `P` (k x texels) the model's coefficients, the MAP solution
//! `min |W^1/2 (A c - b)|^2 + lambda^2 |c - p_t|^2` is `c = M b + (I - M A) p_t`: the
//! shared inverse `M` stays shared, and the prior adds `K P` with one k x k matrix
//! `K = I - M A` per channel after the multiply.

use faer::{Mat, Par};

use crate::basis::Basis;
use crate::eval::Appearance;
use crate::solve::{Lambda, SampleMap, SolveError};

/// The coefficients (per channel, k x texels) of an appearance model's values at every
/// basis row, encoded in color model 11: the MAP estimate under the fit's own prior,
/// `(U^T U + lambda^2 I)^-1 U^T w_t`, of each texel's encoded ABRDF `w_t` taken as dense
/// measurements (the plain projection puts large weights on basis vectors the class
/// barely uses wherever the model leaves the class's span).
pub(crate) fn appearance_prior(
    basis: &Basis,
    model: &dyn Appearance,
    lambda: Lambda,
) -> Result<[Mat<f64>; 3], SolveError> {
    use rayon::prelude::*;
    let (w, h) = model.size();
    let texels = w * h;
    let (nv, nl) = (basis.views.len(), basis.lights.len());
    let lights: Vec<_> = (0..nl).map(|l| basis.lights.get(l)).collect();
    let ranks = [0, 1, 2].map(|c| basis.channels[c].rank());
    let zero = || ranks.map(|k| Mat::<f64>::zeros(k, texels));
    // Sum over views of U_v^T W_v, U_v the view's nl rows of the basis.
    let sums = (0..nv)
        .into_par_iter()
        .try_fold(zero, |mut acc, v| -> Result<_, SolveError> {
            let images = model
                .render_view(basis.views.get(v), &lights)
                .map_err(|e| SolveError::Model(Box::new(e)))?;
            let mut enc = [0, 1, 2].map(|_| Mat::<f64>::zeros(nl, texels));
            for (l, img) in images.iter().enumerate() {
                for (t, p) in img.iter().enumerate() {
                    let e = crate::color::encode(p.map(f64::from))
                        .ok_or_else(|| SolveError::Model("a non-finite value".into()))?;
                    for c in 0..3 {
                        enc[c][(l, t)] = e[c];
                    }
                }
            }
            for c in 0..3 {
                let u = basis.channels[c].u.as_ref().subrows(v * nl, nl);
                faer::linalg::matmul::matmul(
                    acc[c].as_mut(),
                    faer::Accum::Add,
                    u.transpose(),
                    enc[c].as_ref(),
                    1.0,
                    Par::Seq,
                );
            }
            Ok(acc)
        })
        .try_reduce(zero, |mut a, b| {
            for c in 0..3 {
                a[c] += &b[c];
            }
            Ok(a)
        })?;
    let mut out = sums;
    for (c, p) in out.iter_mut().enumerate() {
        let u = basis.channels[c].u.as_ref();
        let llt =
            crate::solve::regularized_llt(u, None, lambda.of(c), crate::basis::CHANNEL_NAMES[c])?;
        use faer::linalg::solvers::Solve;
        *p = llt.solve(p.as_ref());
    }
    Ok(out)
}

/// The per-texel prior's term `(I - M A) p_t` (per channel, k x n) to add to
/// coefficients solved with the zero prior (`M b`) for texels `t0..t0 + n`.
pub(crate) fn texel_prior_terms(
    basis: &Basis,
    sampling: &SampleMap,
    lambda: Lambda,
    prior: &[Mat<f64>; 3],
    t0: usize,
    n: usize,
) -> Result<[Mat<f64>; 3], SolveError> {
    let mut out = [0, 1, 2].map(|_| Mat::<f64>::zeros(0, 0));
    for (c, o) in out.iter_mut().enumerate() {
        let u = basis.channels[c].u.as_ref();
        let p = prior[c].as_ref().subcols(t0, n);
        if sampling.len(c) == 0 {
            *o = p.to_owned();
            continue;
        }
        let m = sampling.inverse(u, c, None, lambda.of(c))?;
        let a = sampling.design_all(u, c);
        let mut kk = -(&m * &a);
        for j in 0..u.ncols() {
            kk[(j, j)] += 1.0;
        }
        *o = &kk * p;
    }
    Ok(out)
}

/// Adds [`texel_prior_terms`] for every texel to a BTF solved with the zero prior.
pub(crate) fn add_texel_prior(
    basis: &Basis,
    sampling: &SampleMap,
    lambda: Lambda,
    prior: &[Mat<f64>; 3],
    btf: &mut crate::formats::dfmf::FactorizedBtf,
) -> Result<(), SolveError> {
    let texels = btf.texels();
    let terms = texel_prior_terms(basis, sampling, lambda, prior, 0, texels)?;
    for (ch, add) in btf.channels.iter_mut().zip(&terms) {
        let k = ch.components;
        for t in 0..texels {
            for j in 0..k {
                ch.sxv[t * k + j] += add[(j, t)];
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::directions::SamplingRule;
    use crate::formats::dfmf::{Channel, FactorizedBtf};
    use crate::formats::Scalar;
    use rand::{Rng, SeedableRng};

    /// The benchmark's random basis on the UBO2014 directions, sampled as a `tac7-30`
    /// capture would be.
    fn basis_and_sampling(k: usize) -> (Basis, SampleMap) {
        let basis = crate::fixtures::random_basis(k);
        let entries = crate::fixtures::device_layout("tac7-30").expect("a preset");
        let s =
            SampleMap::with_rule(&entries, &basis, SamplingRule::Interpolated).expect("sampling");
        (basis, s)
    }

    /// `M b + term` is the solution of the MAP normal equations
    /// `(A^T A + lambda^2 I) c = A^T b + lambda^2 p` for every texel and channel.
    #[test]
    fn terms_make_the_map_solution() {
        let k = 6;
        let (basis, s) = basis_and_sampling(k);
        let lambda = Lambda {
            luminance: 3.0,
            color: 0.7,
        };
        let n = 5;
        let mut rng = rand::rngs::StdRng::seed_from_u64(8);
        let prior =
            [0, 1, 2].map(|_| Mat::from_fn(k, n + 2, |_, _| rng.random::<f64>() * 4.0 - 2.0));
        let terms = texel_prior_terms(&basis, &s, lambda, &prior, 2, n).expect("terms");
        for c in 0..3 {
            let u = basis.channels[c].u.as_ref();
            let a = s.design_all(u, c);
            let m = s.inverse(u, c, None, lambda.of(c)).expect("inverse");
            let l2 = lambda.of(c) * lambda.of(c);
            let b = Mat::from_fn(a.nrows(), n, |_, _| rng.random::<f64>() - 0.5);
            let coef = &m * &b + &terms[c];
            let mut normal = a.transpose() * &a;
            for j in 0..k {
                normal[(j, j)] += l2;
            }
            let lhs = &normal * &coef;
            let rhs = a.transpose() * &b + prior[c].as_ref().subcols(2, n) * l2;
            let scale = rhs.norm_max().max(1.0);
            assert!(
                (&lhs - &rhs).norm_max() < 1e-8 * scale,
                "channel {c}: residual {}",
                (&lhs - &rhs).norm_max()
            );
        }
    }

    /// A BTF in the basis's span is its own prior: with lambda 0 its coefficients come
    /// back, and a positive lambda shrinks them.
    #[test]
    fn appearance_prior_recovers_a_member_of_the_span() {
        let k = 4;
        let mut basis = crate::fixtures::random_basis(k);
        // Small values keep the decoded images finite and positive.
        for c in &mut basis.channels {
            for j in 0..k {
                for i in 0..c.u.nrows() {
                    c.u[(i, j)] *= 0.1;
                }
            }
        }
        let (w, h) = (3, 2);
        let mut rng = rand::rngs::StdRng::seed_from_u64(10);
        let coefs = [0, 1, 2].map(|c| {
            Mat::from_fn(k, w * h, |_, _| {
                (rng.random::<f64>() - 0.5) * if c == 0 { 1.0 } else { 0.2 }
            })
        });
        let channels = (0..3)
            .map(|c| {
                let u = &basis.channels[c].u;
                Channel {
                    scalar: Scalar::F32,
                    components: k,
                    sigma: vec![1.0; k],
                    u: (0..u.nrows())
                        .flat_map(|i| (0..k).map(move |j| u[(i, j)]))
                        .collect(),
                    sxv: {
                        let co = &coefs[c];
                        (0..w * h)
                            .flat_map(|t| (0..k).map(move |j| co[(j, t)]))
                            .collect()
                    },
                }
            })
            .collect();
        let btf = FactorizedBtf::model11(&basis.views, &basis.lights, w, h, channels);
        let zero = Lambda {
            luminance: 0.0,
            color: 0.0,
        };
        let p = appearance_prior(&basis, &btf, zero).expect("prior");
        for c in 0..3 {
            let err = (&p[c] - &coefs[c]).norm_max();
            // The BTF is decoded to f32 RGB and encoded again.
            assert!(err < 1e-3, "channel {c}: {err}");
        }
        let shrunk = appearance_prior(
            &basis,
            &btf,
            Lambda {
                luminance: 50.0,
                color: 50.0,
            },
        )
        .expect("prior");
        for c in 0..3 {
            assert!(shrunk[c].norm_l2() < p[c].norm_l2(), "channel {c}");
        }
    }
}
