//! The cross-validated greedy design: each training material left out against a basis
//! of the others (a [`Fold`] per material and channel), and the step that adds the
//! candidate lowering their reconstruction error most (`docs/method.md#sampling-design`).

use super::a_optimal::expected_of;
use super::*;

/// Texels of each training material the cross-validated design scores (evenly strided).
pub const CV_TEXELS: usize = 256;

/// One left-out training material under the basis of the others, one channel: the state of
/// its reconstruction from the configurations chosen so far (`docs/method.md#sampling-design`).
#[derive(Clone)]
struct Fold {
    /// Candidate rows of `S U_f` (cands x k).
    a: Mat<f64>,
    /// The material's values at the candidates (cands x T).
    y: Mat<f64>,
    /// `U_f^T U_f`.
    g: Mat<f64>,
    /// `(A^T A + lambda^2 I)^-1`.
    m: Mat<f64>,
    /// The coefficients (k x T).
    c: Mat<f64>,
    /// `R^T U_f` for the residual `R = U_f C - X` (T x k).
    q: Mat<f64>,
    /// `||R||^2`.
    err: f64,
    /// `||X||^2` (the error with no configuration).
    err0: f64,
}

impl Fold {
    fn new(
        u: faer::MatRef<'_, f64>,
        x: faer::MatRef<'_, f64>,
        taps: &[crate::directions::Weights],
        lambda: f64,
    ) -> Self {
        use faer::linalg::matmul::matmul;
        let (k, t) = (u.ncols(), x.ncols());
        let n = taps.len();
        let mut a = Mat::<f64>::zeros(n, k);
        let mut y = Mat::<f64>::zeros(n, t);
        for (i, tp) in taps.iter().enumerate() {
            for &(row, w) in tp {
                for j in 0..k {
                    a[(i, j)] += w * u[(row, j)];
                }
                for j in 0..t {
                    y[(i, j)] += w * x[(row, j)];
                }
            }
        }
        let mut g = Mat::<f64>::zeros(k, k);
        matmul(
            g.as_mut(),
            faer::Accum::Replace,
            u.transpose(),
            u,
            1.0,
            Par::Seq,
        );
        // Q = R^T U with R = -X before any configuration.
        let mut q = Mat::<f64>::zeros(t, k);
        matmul(
            q.as_mut(),
            faer::Accum::Replace,
            x.transpose(),
            u,
            -1.0,
            Par::Seq,
        );
        let err0 = x.squared_norm_l2();
        let l2 = (lambda * lambda).max(1e-300);
        Self {
            a,
            y,
            g,
            m: Mat::from_fn(k, k, |i, j| if i == j { 1.0 / l2 } else { 0.0 }),
            c: Mat::zeros(k, t),
            q,
            err: err0,
            err0,
        }
    }

    /// `(s = M a, d = 1 + a^T s, r = y - C^T a)` of candidate `i`.
    fn step(&self, i: usize) -> (Vec<f64>, f64, Vec<f64>) {
        let (k, t) = (self.c.nrows(), self.c.ncols());
        let a = self.a.row(i);
        let s: Vec<f64> = (0..k)
            .map(|p| (0..k).map(|j| self.m[(p, j)] * a[j]).sum())
            .collect();
        let d = 1.0 + (0..k).map(|j| a[j] * s[j]).sum::<f64>();
        let r: Vec<f64> = (0..t)
            .map(|tt| self.y[(i, tt)] - (0..k).map(|j| self.c[(j, tt)] * a[j]).sum::<f64>())
            .collect();
        (s, d, r)
    }

    /// The change of `||R||^2` ([`Fold::delta_of`]) of every candidate at once, from four
    /// products: `S = A M` (rows `s_i`), the residuals `Y - A C` (rows `r_i`), `S Q^T`
    /// (rows `Q s_i`) and `S G`.
    fn deltas(&self) -> Vec<f64> {
        use faer::linalg::matmul::matmul;
        use faer::Accum;
        let (n, k, t) = (self.a.nrows(), self.a.ncols(), self.c.ncols());
        let mut s = Mat::<f64>::zeros(n, k);
        matmul(
            s.as_mut(),
            Accum::Replace,
            self.a.as_ref(),
            self.m.as_ref(),
            1.0,
            Par::Seq,
        );
        let mut r = self.y.clone();
        matmul(
            r.as_mut(),
            Accum::Add,
            self.a.as_ref(),
            self.c.as_ref(),
            -1.0,
            Par::Seq,
        );
        let mut qs = Mat::<f64>::zeros(n, t);
        matmul(
            qs.as_mut(),
            Accum::Replace,
            s.as_ref(),
            self.q.transpose(),
            1.0,
            Par::Seq,
        );
        let mut sg = Mat::<f64>::zeros(n, k);
        matmul(
            sg.as_mut(),
            Accum::Replace,
            s.as_ref(),
            self.g.as_ref(),
            1.0,
            Par::Seq,
        );
        (0..n)
            .map(|i| {
                let d = 1.0 + (0..k).map(|j| self.a[(i, j)] * s[(i, j)]).sum::<f64>();
                let gs: f64 = (0..k).map(|j| sg[(i, j)] * s[(i, j)]).sum();
                let rr: f64 = (0..t).map(|j| r[(i, j)] * r[(i, j)]).sum();
                let rqs: f64 = (0..t).map(|j| r[(i, j)] * qs[(i, j)]).sum();
                2.0 * rqs / d + gs * rr / (d * d)
            })
            .collect()
    }

    /// The change of `||R||^2` from adding candidate `i` (one at a time: the unit test's
    /// reference for [`Fold::deltas`]).
    #[cfg(test)]
    fn delta(&self, i: usize) -> f64 {
        let (s, d, r) = self.step(i);
        let gs = self.g_times(&s);
        self.delta_of(&s, d, &r, &gs)
    }

    /// `G s`.
    fn g_times(&self, s: &[f64]) -> Vec<f64> {
        let k = s.len();
        (0..k)
            .map(|p| (0..k).map(|j| self.g[(p, j)] * s[j]).sum())
            .collect()
    }

    /// The change of `||R||^2` from adding a candidate, from its `(s, d, r)` of
    /// [`Fold::step`] and `G s`: with `C' = C + s r^T / d`, `R' = R + (U s) r^T / d`, so
    /// the change is `2 r^T Q s / d + (s^T G s) |r|^2 / d^2`.
    fn delta_of(&self, s: &[f64], d: f64, r: &[f64], gs: &[f64]) -> f64 {
        let sgs: f64 = s.iter().zip(gs).map(|(a, b)| a * b).sum();
        let rr: f64 = r.iter().map(|x| x * x).sum();
        let rqs: f64 = r
            .iter()
            .enumerate()
            .map(|(tt, rt)| {
                rt * s
                    .iter()
                    .enumerate()
                    .map(|(j, sj)| self.q[(tt, j)] * sj)
                    .sum::<f64>()
            })
            .sum();
        2.0 * rqs / d + sgs * rr / (d * d)
    }

    fn add(&mut self, i: usize) {
        let (s, d, r) = self.step(i);
        let gs = self.g_times(&s);
        let delta = self.delta_of(&s, d, &r, &gs);
        // M -= s s^T / d, C += s r^T / d, Q += r (G s)^T / d.
        for (p, sp) in s.iter().enumerate() {
            for (j, sj) in s.iter().enumerate() {
                self.m[(p, j)] -= sp * sj / d;
            }
            for (tt, rt) in r.iter().enumerate() {
                self.c[(p, tt)] += sp * rt / d;
            }
        }
        for (tt, rt) in r.iter().enumerate() {
            for (j, g) in gs.iter().enumerate() {
                self.q[(tt, j)] += rt * g / d;
            }
        }
        self.err = (self.err + delta).max(0.0);
    }
}

/// The training materials of a class, each left out in turn against the basis of the
/// others, for `greedy_cross_validated` and `cross_validated_error`.
#[derive(Clone)]
pub(super) struct Folds {
    /// `[fold][channel]`.
    folds: Vec<[Fold; 3]>,
    kinds: Vec<Kind>,
}

/// Sets up the folds for each set of configurations in `sets`: for each of `materials`
/// (at least 2, on the basis's directions), a basis of the others at the basis's ranks
/// (capped by what they support), learned once for all sets, and the material's values at
/// up to [`CV_TEXELS`] texels mapped through each set's taps (the basis's sampling; U and
/// V only for rgb configurations). A fold's basis and values are dropped once its states
/// are built, so only the states stay in memory.
pub(super) fn folds(
    basis: &Basis,
    materials: &[(String, FactorizedBtf)],
    sets: &[&[Configuration]],
    lambda: Lambda,
    rule: SamplingRule,
) -> Result<Vec<Folds>, DesignError> {
    use crate::basis::{BasisLearner, Ranks};
    if materials.len() < 2 {
        return Err(DesignError::Settings(format!(
            "a cross-validated design needs at least 2 training materials, got {}",
            materials.len()
        )));
    }
    for (name, btf) in materials {
        if btf.color_model != crate::color::COLOR_MODEL_LOG_YUV || btf.channels.len() != 3 {
            return Err(DesignError::Settings(format!(
                "training material {name}: color model {} with {} channels; the design needs color model 11 (log Y, U/Y, V/Y) with 3",
                btf.color_model,
                btf.channels.len()
            )));
        }
        for (what, ours, theirs) in [
            ("view", &basis.views, &btf.views),
            ("light", &basis.lights, &btf.lights),
        ] {
            crate::basis::directions_match(ours, theirs).map_err(|detail| {
                DesignError::Settings(format!(
                    "training material {name}: its {what} directions are not the basis's: {detail}"
                ))
            })?;
        }
    }
    // Per set and channel, each configuration's taps.
    let taps = sets
        .iter()
        .map(|configs| {
            let s = sampling_of(basis, configs, rule)?;
            Ok([0, 1, 2].map(|c| {
                s.taps
                    .iter()
                    .zip(configs.iter())
                    .map(|(tp, cfg)| {
                        if c > 0 && cfg.kind != Kind::Rgb {
                            Vec::new()
                        } else {
                            tp.clone()
                        }
                    })
                    .collect::<Vec<crate::directions::Weights>>()
            }))
        })
        .collect::<Result<Vec<_>, DesignError>>()?;
    let ranks = Ranks([0, 1, 2].map(|c| basis.channels[c].rank()));
    // [fold][set]
    let per_fold = (0..materials.len())
        .into_par_iter()
        .map(|f| {
            let mut l = BasisLearner::new(Par::Seq);
            for (i, (name, btf)) in materials.iter().enumerate() {
                if i != f {
                    l.add(name, btf).map_err(|source| DesignError::Basis {
                        what: format!("training material {name}"),
                        source,
                    })?;
                }
            }
            let (b, _) = l.finish(ranks).map_err(|source| DesignError::Basis {
                what: format!("the fold basis without {}", materials[f].0),
                source,
            })?;
            let btf = &materials[f].1;
            let texels = btf.texels();
            let t = texels.min(CV_TEXELS);
            let pick: Vec<usize> = (0..t).map(|i| i * texels / t).collect();
            let xs = [0, 1, 2].map(|c| {
                let ch = &btf.channels[c];
                Mat::<f64>::from_fn(btf.rows(), t, |r, j| ch.value(r, pick[j]))
            });
            Ok(taps
                .iter()
                .map(|tp| {
                    [0, 1, 2].map(|c| {
                        Fold::new(
                            b.channels[c].u.as_ref(),
                            xs[c].as_ref(),
                            &tp[c],
                            lambda.of(c),
                        )
                    })
                })
                .collect::<Vec<_>>())
        })
        .collect::<Result<Vec<_>, DesignError>>()?;
    let mut out: Vec<Folds> = sets
        .iter()
        .map(|configs| Folds {
            folds: Vec::with_capacity(materials.len()),
            kinds: configs.iter().map(|c| c.kind).collect(),
        })
        .collect();
    for fold in per_fold {
        for (o, f) in out.iter_mut().zip(fold) {
            o.folds.push(f);
        }
    }
    Ok(out)
}

impl Folds {
    /// The relative error (per channel `||R|| / ||X||` over all folds, and their mean
    /// square root) of the reconstructions so far.
    pub fn error(&self) -> ExpectedError {
        let v: [f64; 3] = [0, 1, 2].map(|c| {
            let (e, e0) = self
                .folds
                .iter()
                .fold((0.0, 0.0), |(e, e0), f| (e + f[c].err, e0 + f[c].err0));
            e / e0.max(1e-300)
        });
        expected_of(v)
    }

    /// Per candidate, the decrease of the summed relative squared error from adding it
    /// (the folds and channels side by side; a mono candidate's U and V rows are zero,
    /// so it gains nothing there).
    fn gains(&self, e0: &[f64; 3]) -> Vec<f64> {
        let parts: Vec<(usize, Vec<f64>)> = self
            .folds
            .par_iter()
            .flat_map(|f| f.par_iter().enumerate().map(|(c, ch)| (c, ch.deltas())))
            .collect();
        let mut g = vec![0.0; self.kinds.len()];
        for (c, d) in parts {
            for (gi, di) in g.iter_mut().zip(d) {
                *gi -= di / e0[c];
            }
        }
        g
    }

    fn add(&mut self, i: usize) {
        let channels = if self.kinds[i] == Kind::Rgb { 3 } else { 1 };
        for f in &mut self.folds {
            for ch in f.iter_mut().take(channels) {
                ch.add(i);
            }
        }
    }

    fn e0(&self) -> [f64; 3] {
        [0, 1, 2].map(|c| {
            self.folds
                .iter()
                .map(|f| f[c].err0)
                .sum::<f64>()
                .max(1e-300)
        })
    }
}

/// The cross-validated error of configurations `chosen` (indices into the configurations
/// the folds were set up with), from a fresh copy of the folds' prior state.
pub(super) fn cross_validated_error(folds: &Folds, chosen: &[usize]) -> ExpectedError {
    let mut f = folds.clone();
    for &i in chosen {
        f.add(i);
    }
    f.error()
}

/// Greedy cross-validated design: like [`design`], but each step adds the candidate that
/// most lowers the reconstruction error of the class's own training materials, each left
/// out in turn against a basis of the others, so the material's part outside the class
/// model (which the noise model does not see) counts. Returns the indices into `configs`.
pub(super) fn greedy_cross_validated(
    folds: &mut Folds,
    costs: &[f64],
    budget: f64,
    progress: &mut dyn FnMut(usize, usize),
) -> Vec<usize> {
    let e0 = folds.e0();
    let n = costs.len();
    let mut used = vec![false; n];
    let mut chosen = Vec::new();
    let mut spent = 0.0;
    let expected = budget.floor() as usize;
    loop {
        if !(0..n).any(|i| !used[i] && spent + costs[i] <= budget + 1e-9) {
            break;
        }
        let gains = folds.gains(&e0);
        let best = (0..n)
            .filter(|&i| !used[i] && spent + costs[i] <= budget + 1e-9)
            .map(|i| (i, gains[i] / costs[i]))
            .reduce(|a, b| if b.1 > a.1 { b } else { a });
        let Some((i, _)) = best else { break };
        used[i] = true;
        spent += costs[i];
        folds.add(i);
        chosen.push(i);
        progress(chosen.len(), expected.max(chosen.len()));
    }
    chosen
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The rank-one updates of a fold equal the direct Tikhonov solve from the chosen
    /// rows, and each predicted change of the error is the change that adding makes.
    #[test]
    fn fold_updates_match_the_direct_solve() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let (rows, k, t) = (30, 5, 7);
        let u = Mat::<f64>::from_fn(rows, k, |_, _| rng.random::<f64>() - 0.5);
        let x = Mat::<f64>::from_fn(rows, t, |_, _| rng.random::<f64>() - 0.5);
        // Candidates: single rows, and one interpolated between two.
        let mut taps: Vec<crate::directions::Weights> =
            (0..12).map(|i| vec![(2 * i, 1.0)]).collect();
        taps.push(vec![(3, 0.25), (4, 0.75)]);
        let lambda = 0.7;
        let mut f = Fold::new(u.as_ref(), x.as_ref(), &taps, lambda);
        let mut chosen = Vec::new();
        for &i in &[12usize, 0, 5, 7, 3, 11] {
            let before = f.err;
            let predicted = f.delta(i);
            let all = f.deltas();
            for (j, dj) in all.iter().enumerate() {
                assert!((dj - f.delta(j)).abs() < 1e-10, "candidate {j}");
            }
            f.add(i);
            chosen.push(i);
            assert!((f.err - (before + predicted)).abs() < 1e-9);
            // Direct: A = rows of the chosen taps, C = (A^T A + l^2 I)^-1 A^T Y.
            let a = Mat::<f64>::from_fn(chosen.len(), k, |r, j| {
                taps[chosen[r]]
                    .iter()
                    .map(|&(row, w)| w * u[(row, j)])
                    .sum()
            });
            let y = Mat::<f64>::from_fn(chosen.len(), t, |r, j| {
                taps[chosen[r]]
                    .iter()
                    .map(|&(row, w)| w * x[(row, j)])
                    .sum()
            });
            let mut g = a.transpose() * &a;
            for j in 0..k {
                g[(j, j)] += lambda * lambda;
            }
            let c = g.llt(faer::Side::Lower).unwrap().inverse() * (a.transpose() * &y);
            let err = (&u * &c - &x).squared_norm_l2();
            assert!((f.c.as_ref() - c.as_ref()).norm_max() < 1e-10);
            assert!(
                (f.err - err).abs() < 1e-9 * err.max(1.0),
                "{} vs {err}",
                f.err
            );
        }
    }
}
