//! The A-optimal greedy design: per configuration its rows of `S U`, per channel the
//! posterior covariance updated by Sherman-Morrison, and the expected error of a plan
//! under the class model ([`expected_error`]).

use super::*;

/// The rows of `S U` per channel of each configuration (U and V empty for a mono one).
struct Rows {
    /// `[channel][config]`: the row (k_c long), or empty.
    rows: [Vec<Vec<f64>>; 3],
}

/// How the reconstruction would sample configurations on the basis's directions.
pub(super) fn sampling_of(
    basis: &Basis,
    configs: &[Configuration],
    rule: SamplingRule,
) -> Result<SampleMap, SolveError> {
    let entries: Vec<Entry> = configs
        .iter()
        .enumerate()
        .map(|(i, c)| c.entry(format!("configuration {i}")))
        .collect();
    SampleMap::with_rule(&entries, basis, rule)
}

fn rows_of(
    basis: &Basis,
    configs: &[Configuration],
    rule: SamplingRule,
) -> Result<Rows, SolveError> {
    let s = sampling_of(basis, configs, rule)?;
    let mut rows: [Vec<Vec<f64>>; 3] = [vec![], vec![], vec![]];
    for (c, out) in rows.iter_mut().enumerate() {
        let u = basis.channels[c].u.as_ref();
        let k = u.ncols();
        *out = configs
            .iter()
            .enumerate()
            .map(|(i, cfg)| {
                if c > 0 && cfg.kind != Kind::Rgb {
                    return Vec::new();
                }
                let mut a = vec![0.0; k];
                for &(row, w) in &s.taps[i] {
                    for (j, x) in a.iter_mut().enumerate() {
                        *x += w * u[(row, j)];
                    }
                }
                a
            })
            .collect();
    }
    Ok(Rows { rows })
}

/// Per channel the state of the greedy design: `Sigma = (A^T A + lambda^2 I)^-1` and
/// `W = U^T U` (so the summed row variance is `trace(W Sigma)`).
struct Channel {
    sigma: Mat<f64>,
    w: Mat<f64>,
    rows: usize,
}

impl Channel {
    fn prior(basis: &Basis, c: usize, lambda: f64) -> Self {
        let u = basis.channels[c].u.as_ref();
        let k = u.ncols();
        let w = crate::solve::gram(u, u);
        let l2 = (lambda * lambda).max(1e-300);
        Self {
            sigma: Mat::from_fn(k, k, |i, j| if i == j { 1.0 / l2 } else { 0.0 }),
            w,
            rows: u.nrows(),
        }
    }

    /// `Sigma a`.
    fn apply(&self, a: &[f64]) -> Vec<f64> {
        let k = a.len();
        (0..k)
            .map(|i| (0..k).map(|j| self.sigma[(i, j)] * a[j]).sum())
            .collect()
    }

    /// The reduction of `trace(W Sigma)` from adding row `a`.
    fn gain(&self, a: &[f64]) -> f64 {
        if a.is_empty() {
            return 0.0;
        }
        let s = self.apply(a);
        let denom = 1.0 + a.iter().zip(&s).map(|(x, y)| x * y).sum::<f64>();
        let mut num = 0.0;
        for (i, si) in s.iter().enumerate() {
            let t: f64 = s
                .iter()
                .enumerate()
                .map(|(j, sj)| self.w[(i, j)] * sj)
                .sum();
            num += si * t;
        }
        num / denom
    }

    fn add(&mut self, a: &[f64]) {
        if a.is_empty() {
            return;
        }
        let s = self.apply(a);
        let denom = 1.0 + a.iter().zip(&s).map(|(x, y)| x * y).sum::<f64>();
        let k = s.len();
        for i in 0..k {
            for j in 0..k {
                self.sigma[(i, j)] -= s[i] * s[j] / denom;
            }
        }
    }

    fn mean_variance(&self) -> f64 {
        let k = self.sigma.nrows();
        let mut t = 0.0;
        for i in 0..k {
            for j in 0..k {
                t += self.w[(i, j)] * self.sigma[(j, i)];
            }
        }
        t.max(0.0) / self.rows.max(1) as f64
    }
}

pub(super) fn expected_of(v: [f64; 3]) -> ExpectedError {
    ExpectedError {
        channels: v.map(f64::sqrt),
        total: (v.iter().sum::<f64>() / 3.0).sqrt(),
    }
}

/// The expected error of a set of configurations under the class model (exact, from the
/// normal equations; [`ExpectedError`]).
pub(crate) fn expected_error(
    basis: &Basis,
    configs: &[Configuration],
    lambda: Lambda,
    rule: SamplingRule,
) -> Result<ExpectedError, DesignError> {
    lambda.check()?;
    let rows = rows_of(basis, configs, rule)?;
    let mut v = [0.0; 3];
    for (c, out) in v.iter_mut().enumerate() {
        let l = lambda.of(c);
        let a: Vec<&Vec<f64>> = rows.rows[c].iter().filter(|r| !r.is_empty()).collect();
        let k = basis.channels[c].rank();
        let am = Mat::<f64>::from_fn(a.len(), k, |i, j| a[i][j]);
        let sigma =
            crate::solve::regularized_llt(am.as_ref(), None, l, crate::basis::CHANNEL_NAMES[c])?
                .inverse();
        let mut ch = Channel::prior(basis, c, l);
        ch.sigma = sigma;
        *out = ch.mean_variance();
    }
    Ok(expected_of(v))
}

/// Greedy A-optimal selection among `configs` (costs per configuration) within the
/// budget: indices in the order chosen.
pub(super) fn greedy_a_optimal(
    basis: &Basis,
    configs: &[Configuration],
    costs: &[f64],
    opts: &DesignOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Vec<usize>, DesignError> {
    let rows = rows_of(basis, configs, opts.sampling)?;
    let mut channels: Vec<Channel> = (0..3)
        .map(|c| Channel::prior(basis, c, opts.lambda.of(c)))
        .collect();
    let mut used = vec![false; configs.len()];
    let mut chosen = Vec::new();
    let mut spent = 0.0;
    let expected_count = (opts.budget).floor() as usize;
    loop {
        let best = (0..configs.len())
            .into_par_iter()
            .filter(|&i| !used[i] && spent + costs[i] <= opts.budget + 1e-9)
            .map(|i| {
                let g: f64 = (0..3).map(|c| channels[c].gain(&rows.rows[c][i])).sum();
                (i, g / costs[i])
            })
            .reduce_with(|a, b| {
                if b.1 > a.1 || (b.1 == a.1 && b.0 < a.0) {
                    b
                } else {
                    a
                }
            });
        let Some((i, _)) = best else { break };
        used[i] = true;
        spent += costs[i];
        for (c, ch) in channels.iter_mut().enumerate() {
            ch.add(&rows.rows[c][i]);
        }
        chosen.push(i);
        progress(chosen.len(), expected_count.max(chosen.len()));
    }
    Ok(chosen)
}
