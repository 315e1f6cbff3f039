//! A small Levenberg-Marquardt solver on fixed-size `f64` arrays, with box bounds, fixed
//! parameters and a robust loss (IRLS weights).
//!
//! The cost is `C(p) = 1/2 sum_i rho(r_i(p))`, with `rho(r) = r^2` near 0 ([`Loss`]). Each
//! iteration forms the reweighted normal equations `A = sum_i w_i J_i J_i^T`,
//! `g = sum_i w_i r_i J_i` with `w_i = rho'(r_i) / (2 r_i)` (iteratively reweighted least
//! squares: for the squared loss this is Gauss-Newton), solves
//! `(A + mu diag(A)) delta = -g` by Cholesky (Marquardt's scaling, Nielsen's damping
//! update), and projects `p + delta` onto the bounds. A step is taken only when it lowers
//! the true robust cost. Parameters at a bound whose gradient pushes outward are held
//! fixed for that iteration (a simple active set), so a clamped parameter does not stall
//! the others.

// Small dense matrix loops index several arrays at once.
#![allow(clippy::needless_range_loop)]

/// The residual function of a least-squares problem with `N` parameters.
pub trait Problem<const N: usize> {
    /// The residuals at `p` into `r` (cleared first); the same count and order at every
    /// `p`.
    fn residuals(&self, p: &[f64; N], r: &mut Vec<f64>);

    /// The Jacobian rows (`j[i][k] = d r_i / d p_k`) at `p` (cleared first). The default
    /// takes forward differences of [`Problem::residuals`].
    fn jacobian(&self, p: &[f64; N], j: &mut Vec<[f64; N]>) {
        forward_difference(self, p, &mut Vec::new(), j);
    }

    /// [`Problem::residuals`] and [`Problem::jacobian`] at `p`, exactly what the two give
    /// (a problem that shares work between them overrides this; the default calls both).
    fn residuals_and_jacobian(&self, p: &[f64; N], r: &mut Vec<f64>, j: &mut Vec<[f64; N]>) {
        self.residuals(p, r);
        self.jacobian(p, j);
    }
}

/// Forward-difference Jacobian of a problem (step `sqrt(eps) * max(|p_k|, 1e-3)`); `r`
/// receives the residuals at `p`.
pub(crate) fn forward_difference<const N: usize, P: Problem<N> + ?Sized>(
    problem: &P,
    p: &[f64; N],
    r: &mut Vec<f64>,
    j: &mut Vec<[f64; N]>,
) {
    problem.residuals(p, r);
    j.clear();
    j.resize(r.len(), [0.0; N]);
    let mut shifted = Vec::with_capacity(r.len());
    for k in 0..N {
        let h = f64::EPSILON.sqrt() * p[k].abs().max(1e-3);
        let mut q = *p;
        q[k] += h;
        let h = q[k] - p[k];
        problem.residuals(&q, &mut shifted);
        for (row, (a, b)) in j.iter_mut().zip(shifted.iter().zip(r.iter())) {
            row[k] = (a - b) / h;
        }
    }
}

/// The loss `rho` applied to each residual; all equal `r^2` near 0.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Loss {
    /// `r^2`: plain least squares.
    Squared,
    /// Huber with threshold `delta`: `r^2` for `|r| <= delta`, `2 delta |r| - delta^2`
    /// beyond (linear growth: bounded influence).
    Huber(f64),
    /// Cauchy with scale `c`: `c^2 ln(1 + r^2 / c^2)` (influence falls off beyond `c`).
    Cauchy(f64),
}

impl Loss {
    /// `rho(r)`.
    pub fn rho(self, r: f64) -> f64 {
        match self {
            Loss::Squared => r * r,
            Loss::Huber(d) => {
                let a = r.abs();
                if a <= d {
                    r * r
                } else {
                    2.0 * d * a - d * d
                }
            }
            Loss::Cauchy(c) => c * c * (r * r / (c * c)).ln_1p(),
        }
    }

    /// The IRLS weight `rho'(r) / (2 r)` (1 for small residuals).
    pub fn weight(self, r: f64) -> f64 {
        match self {
            Loss::Squared => 1.0,
            Loss::Huber(d) => {
                let a = r.abs();
                if a <= d {
                    1.0
                } else {
                    d / a
                }
            }
            Loss::Cauchy(c) => 1.0 / (1.0 + r * r / (c * c)),
        }
    }

    /// `1/2 sum rho(r_i)`.
    pub fn cost(self, r: &[f64]) -> f64 {
        0.5 * r.iter().map(|&x| self.rho(x)).sum::<f64>()
    }
}

/// Settings of a minimisation.
#[derive(Clone, Copy, Debug)]
pub struct Options<const N: usize> {
    /// The loss.
    pub loss: Loss,
    /// Lower bounds (`f64::NEG_INFINITY` for none).
    pub lower: [f64; N],
    /// Upper bounds (`f64::INFINITY` for none).
    pub upper: [f64; N],
    /// Which parameters move; fixed ones keep their start value.
    pub free: [bool; N],
    /// Most iterations (Jacobian evaluations).
    pub max_iterations: usize,
    /// Stop when an accepted step lowers the cost by less than this fraction.
    pub cost_tolerance: f64,
    /// Stop when a step moves no parameter by more than this, relative to
    /// `|p_k| + step_tolerance`.
    pub step_tolerance: f64,
}

impl<const N: usize> Options<N> {
    /// Unbounded, all parameters free, the given loss, 100 iterations, tight tolerances.
    pub fn new(loss: Loss) -> Self {
        Self {
            loss,
            lower: [f64::NEG_INFINITY; N],
            upper: [f64::INFINITY; N],
            free: [true; N],
            max_iterations: 100,
            cost_tolerance: 1e-12,
            step_tolerance: 1e-10,
        }
    }

    /// `p` clamped into the bounds.
    pub(crate) fn project(&self, p: &[f64; N]) -> [f64; N] {
        let mut q = *p;
        for k in 0..N {
            q[k] = q[k].clamp(self.lower[k], self.upper[k]);
        }
        q
    }
}

/// Why a minimisation stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stop {
    /// The cost stopped decreasing (relative decrease below the tolerance).
    Cost,
    /// The step became negligible.
    Step,
    /// The projected gradient is zero.
    Gradient,
    /// No damping gave a lower cost.
    NoDescent,
    /// The iteration limit was reached.
    Iterations,
}

/// The result of `minimize`.
#[derive(Clone, Copy, Debug)]
pub struct Report<const N: usize> {
    /// The parameters reached.
    pub params: [f64; N],
    /// Their cost `1/2 sum rho(r_i)`.
    pub cost: f64,
    /// Jacobian evaluations.
    pub iterations: usize,
    /// Why it stopped.
    pub stop: Stop,
}

/// Buffers reused across minimisations (one per thread).
#[derive(Default)]
pub(crate) struct Workspace<const N: usize> {
    r: Vec<f64>,
    trial: Vec<f64>,
    j: Vec<[f64; N]>,
    trial_j: Vec<[f64; N]>,
}

/// Solves `m x = b` for a symmetric positive definite `m` (Cholesky); `None` when `m` is
/// not positive definite.
pub(crate) fn cholesky_solve<const N: usize>(m: &[[f64; N]; N], b: &[f64; N]) -> Option<[f64; N]> {
    let mut l = [[0.0; N]; N];
    for i in 0..N {
        for j in 0..=i {
            let mut s = m[i][j];
            for k in 0..j {
                s -= l[i][k] * l[j][k];
            }
            if i == j {
                if s <= 0.0 || !s.is_finite() {
                    return None;
                }
                l[i][i] = s.sqrt();
            } else {
                l[i][j] = s / l[j][j];
            }
        }
    }
    let mut y = [0.0; N];
    for i in 0..N {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i][k] * y[k];
        }
        y[i] = s / l[i][i];
    }
    let mut x = [0.0; N];
    for i in (0..N).rev() {
        let mut s = y[i];
        for k in i + 1..N {
            s -= l[k][i] * x[k];
        }
        x[i] = s / l[i][i];
    }
    Some(x)
}

/// Minimises `1/2 sum rho(r_i(p))` from `start` (projected onto the bounds first).
pub(crate) fn minimize<const N: usize, P: Problem<N> + ?Sized>(
    problem: &P,
    start: &[f64; N],
    opts: &Options<N>,
    ws: &mut Workspace<N>,
) -> Report<N> {
    let loss = opts.loss;
    let mut p = opts.project(start);
    problem.residuals_and_jacobian(&p, &mut ws.r, &mut ws.j);
    let mut cost = loss.cost(&ws.r);
    let mut mu = -1.0;
    let mut nu = 2.0;
    let mut iterations = 1;
    let stop = loop {
        // The reweighted normal equations, summed over every parameter (a fixed size the
        // compiler unrolls), then the fixed parameters' rows and columns cleared: they
        // are never summed otherwise, and a fixed parameter's derivatives do not enter.
        let mut a = [[0.0; N]; N];
        let mut g = [0.0; N];
        for (row, &r) in ws.j.iter().zip(&ws.r) {
            let w = loss.weight(r);
            for i in 0..N {
                let wi = w * row[i];
                g[i] += wi * r;
                for k in 0..=i {
                    a[i][k] += wi * row[k];
                }
            }
        }
        for i in (0..N).filter(|&i| !opts.free[i]) {
            g[i] = 0.0;
            for k in 0..N {
                a[i][k] = 0.0;
                a[k][i] = 0.0;
            }
        }
        for i in 0..N {
            for k in 0..i {
                a[k][i] = a[i][k];
            }
        }
        // Active set: free parameters not pushed against a bound.
        let mut active = opts.free;
        for k in 0..N {
            if (p[k] <= opts.lower[k] && g[k] > 0.0) || (p[k] >= opts.upper[k] && g[k] < 0.0) {
                active[k] = false;
            }
        }
        let gmax = (0..N)
            .filter(|&k| active[k])
            .map(|k| g[k].abs())
            .fold(0.0, f64::max);
        if gmax == 0.0 || !gmax.is_finite() {
            break Stop::Gradient;
        }
        let dmax = (0..N)
            .filter(|&k| active[k])
            .map(|k| a[k][k])
            .fold(0.0, f64::max);
        let diag: [f64; N] = std::array::from_fn(|k| a[k][k].max(1e-12 * dmax).max(1e-300));
        if mu < 0.0 {
            mu = 1e-3;
        }
        let mut accepted = None;
        for _ in 0..40 {
            let mut m = a;
            let mut rhs = [0.0; N];
            for i in 0..N {
                if active[i] {
                    m[i][i] += mu * diag[i];
                    rhs[i] = -g[i];
                } else {
                    for k in 0..N {
                        m[i][k] = 0.0;
                        m[k][i] = 0.0;
                    }
                    m[i][i] = 1.0;
                }
            }
            let Some(delta) = cholesky_solve(&m, &rhs) else {
                mu *= nu;
                nu *= 2.0;
                continue;
            };
            let mut q = p;
            for k in 0..N {
                if active[k] {
                    q[k] += delta[k];
                }
            }
            let q = opts.project(&q);
            let small = (0..N).all(|k| {
                (q[k] - p[k]).abs() <= opts.step_tolerance * (p[k].abs() + opts.step_tolerance)
            });
            if small {
                accepted = Some(None);
                break;
            }
            // The Jacobian at the trial point too, in the same pass, where an accepted
            // step would need it next (almost every step is accepted).
            let more = iterations < opts.max_iterations;
            if more {
                problem.residuals_and_jacobian(&q, &mut ws.trial, &mut ws.trial_j);
            } else {
                problem.residuals(&q, &mut ws.trial);
            }
            let trial_cost = loss.cost(&ws.trial);
            if trial_cost < cost {
                // Gain ratio against the model's predicted decrease for the projected step.
                let d: [f64; N] = std::array::from_fn(|k| q[k] - p[k]);
                let mut dad = 0.0;
                let mut gd = 0.0;
                for i in 0..N {
                    gd += g[i] * d[i];
                    for k in 0..N {
                        dad += d[i] * a[i][k] * d[k];
                    }
                }
                let predicted = -gd - 0.5 * dad;
                let rho = if predicted > 0.0 {
                    (cost - trial_cost) / predicted
                } else {
                    0.5
                };
                mu *= (1.0 - (2.0 * rho - 1.0).powi(3)).max(1.0 / 3.0);
                nu = 2.0;
                accepted = Some(Some((q, trial_cost, more)));
                break;
            }
            mu *= nu;
            nu *= 2.0;
        }
        match accepted {
            None => break Stop::NoDescent,
            Some(None) => break Stop::Step,
            Some(Some((q, trial_cost, with_jacobian))) => {
                let decrease = cost - trial_cost;
                std::mem::swap(&mut ws.r, &mut ws.trial);
                if with_jacobian {
                    std::mem::swap(&mut ws.j, &mut ws.trial_j);
                }
                p = q;
                cost = trial_cost;
                if decrease <= opts.cost_tolerance * cost {
                    break Stop::Cost;
                }
            }
        }
        if iterations >= opts.max_iterations {
            break Stop::Iterations;
        }
        iterations += 1;
    };
    Report {
        params: p,
        cost,
        iterations,
        stop,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rosenbrock as residuals: (1 - x, 10 (y - x^2)).
    struct Rosenbrock;
    impl Problem<2> for Rosenbrock {
        fn residuals(&self, p: &[f64; 2], r: &mut Vec<f64>) {
            r.clear();
            r.push(1.0 - p[0]);
            r.push(10.0 * (p[1] - p[0] * p[0]));
        }
    }

    /// `y = a exp(-b t) + c` sampled at 40 points, optionally with outliers.
    struct ExpDecay {
        t: Vec<f64>,
        y: Vec<f64>,
    }
    impl ExpDecay {
        fn new(a: f64, b: f64, c: f64, outliers: &[(usize, f64)]) -> Self {
            let t: Vec<f64> = (0..40).map(|i| i as f64 * 0.1).collect();
            let mut y: Vec<f64> = t.iter().map(|t| a * (-b * t).exp() + c).collect();
            for &(i, v) in outliers {
                y[i] += v;
            }
            Self { t, y }
        }
    }
    impl Problem<3> for ExpDecay {
        fn residuals(&self, p: &[f64; 3], r: &mut Vec<f64>) {
            r.clear();
            r.extend(
                self.t
                    .iter()
                    .zip(&self.y)
                    .map(|(t, y)| p[0] * (-p[1] * t).exp() + p[2] - y),
            );
        }
        fn jacobian(&self, p: &[f64; 3], j: &mut Vec<[f64; 3]>) {
            j.clear();
            j.extend(self.t.iter().map(|t| {
                let e = (-p[1] * t).exp();
                [e, -p[0] * t * e, 1.0]
            }));
        }
    }

    #[test]
    fn rosenbrock_converges_from_the_classic_start() {
        let mut ws = Workspace::default();
        let mut o = Options::new(Loss::Squared);
        o.max_iterations = 200;
        let rep = minimize(&Rosenbrock, &[-1.2, 1.0], &o, &mut ws);
        assert!((rep.params[0] - 1.0).abs() < 1e-6, "{rep:?}");
        assert!((rep.params[1] - 1.0).abs() < 1e-6, "{rep:?}");
        assert!(rep.cost < 1e-12);
    }

    #[test]
    fn analytic_and_forward_difference_jacobians_agree() {
        let prob = ExpDecay::new(2.0, 1.3, 0.5, &[]);
        let p = [1.5, 0.9, 0.2];
        let (mut r1, mut j1, mut r2, mut j2) = (vec![], vec![], vec![], vec![]);
        prob.residuals(&p, &mut r1);
        prob.jacobian(&p, &mut j1);
        forward_difference(&prob, &p, &mut r2, &mut j2);
        assert_eq!(r1, r2);
        for (a, b) in j1.iter().zip(&j2) {
            for k in 0..3 {
                assert!((a[k] - b[k]).abs() < 1e-6 * a[k].abs().max(1.0));
            }
        }
    }

    #[test]
    fn exponential_fit_recovers_exact_parameters() {
        let prob = ExpDecay::new(2.0, 1.3, 0.5, &[]);
        let mut ws = Workspace::default();
        let rep = minimize(
            &prob,
            &[1.0, 0.5, 0.0],
            &Options::new(Loss::Squared),
            &mut ws,
        );
        for (got, want) in rep.params.iter().zip([2.0, 1.3, 0.5]) {
            assert!((got - want).abs() < 1e-8, "{rep:?}");
        }
    }

    #[test]
    fn robust_losses_resist_outliers_that_pull_least_squares_away() {
        let prob = ExpDecay::new(2.0, 1.3, 0.5, &[(5, 3.0), (20, -2.0), (33, 4.0)]);
        let mut ws = Workspace::default();
        let start = [1.0, 0.5, 0.0];
        let err = |p: &[f64; 3]| (p[0] - 2.0).abs() + (p[1] - 1.3).abs() + (p[2] - 0.5).abs();
        let ls = minimize(&prob, &start, &Options::new(Loss::Squared), &mut ws);
        // Robust fits start from the least-squares one, as usual.
        let huber = minimize(&prob, &ls.params, &Options::new(Loss::Huber(0.05)), &mut ws);
        let cauchy = minimize(
            &prob,
            &ls.params,
            &Options::new(Loss::Cauchy(0.05)),
            &mut ws,
        );
        assert!(err(&ls.params) > 0.2, "least squares is pulled: {ls:?}");
        assert!(err(&huber.params) < 0.5 * err(&ls.params), "{huber:?}");
        // Cauchy ignores the far outliers almost completely.
        assert!(err(&cauchy.params) < 1e-3, "{cauchy:?}");
    }

    #[test]
    fn bounds_and_fixed_parameters_are_respected() {
        let prob = ExpDecay::new(2.0, 1.3, 0.5, &[]);
        let mut ws = Workspace::default();
        let mut o = Options::new(Loss::Squared);
        o.upper[2] = 0.3; // the true offset 0.5 is out of bounds
        let rep = minimize(&prob, &[1.0, 0.5, 0.0], &o, &mut ws);
        assert_eq!(rep.params[2], 0.3, "{rep:?}");
        // The other two still move to the constrained optimum: its gradient is zero in them.
        let (mut r, mut j) = (vec![], vec![]);
        prob.residuals(&rep.params, &mut r);
        prob.jacobian(&rep.params, &mut j);
        for k in 0..2 {
            let g: f64 = j.iter().zip(&r).map(|(row, r)| row[k] * r).sum();
            // Gauss-Newton converges linearly at a non-zero residual: stopped by the cost
            // tolerance, the gradient is small, not zero.
            assert!(g.abs() < 1e-6, "gradient {k} = {g}");
        }
        let mut o = Options::new(Loss::Squared);
        o.free[1] = false;
        let rep = minimize(&prob, &[1.0, 0.5, 0.0], &o, &mut ws);
        assert_eq!(rep.params[1], 0.5);
    }

    #[test]
    fn cholesky_solves_and_refuses_indefinite_matrices() {
        let m = [[4.0, 2.0, 0.4], [2.0, 5.0, 1.0], [0.4, 1.0, 3.0]];
        let b = [1.0, 2.0, 3.0];
        let x = cholesky_solve(&m, &b).unwrap();
        for i in 0..3 {
            let s: f64 = (0..3).map(|k| m[i][k] * x[k]).sum();
            assert!((s - b[i]).abs() < 1e-12);
        }
        assert!(cholesky_solve(&[[1.0, 2.0], [2.0, 1.0]], &[1.0, 1.0]).is_none());
    }

    #[test]
    fn losses_agree_with_squares_near_zero() {
        for l in [Loss::Squared, Loss::Huber(0.5), Loss::Cauchy(0.5)] {
            assert!((l.rho(1e-4) - 1e-8).abs() < 1e-15);
            assert!((l.weight(1e-4) - 1.0).abs() < 1e-6);
        }
        assert_eq!(Loss::Huber(0.5).rho(2.0), 2.0 * 0.5 * 2.0 - 0.25);
        assert_eq!(Loss::Huber(0.5).weight(-2.0), 0.25);
    }
}
