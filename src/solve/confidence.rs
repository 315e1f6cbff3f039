//! The confidence map: the predicted error of every reconstructed view-light row, from the
//! Tikhonov problem's posterior (`docs/method.md#confidence-map`).
//!
//! Per channel the reconstruction `v = G^-1 (SU)^T b`, `G = (SU)^T SU + lambda^2 I`, is the
//! posterior mean of `b = SU v + e`, `e ~ N(0, sigma^2 I)`, under the prior
//! `v ~ N(0, (sigma / lambda)^2 I)`, and the posterior covariance is `sigma^2 G^-1`: the
//! same for every texel (the shared inverse), up to the noise level `sigma`. Row `r` of the
//! reconstruction, `U[r] v`, then has the predicted standard deviation
//! `sigma sqrt(U[r] G^-1 U[r]^T)`. Where the capture constrains a row it is near the noise
//! level; where no image came near it tends to `sigma |U[r]| / lambda`, the prior's alone,
//! and [`ChannelConfidence::prior_fraction`] is the ratio of the two.
//!
//! `sigma` is estimated per channel from the fit's residuals on a seeded sample of the
//! capture's texels: `sigma^2 = RSS / (texels (n - tr H))`, `H = SU G^-1 (SU)^T` the hat
//! matrix, `tr H = k - lambda^2 tr G^-1`.

use faer::linalg::solvers::DenseSolveCore;
use faer::Mat;
use serde::Serialize;

use super::lambda::{measurements, sample_texels};
use super::{Lambda, SampleMap, SolveError, Stack};
use crate::basis::{Basis, CHANNEL_NAMES};

/// Texels whose residuals estimate the noise level.
pub const NOISE_TEXELS: usize = 2048;

/// The confidence of one channel.
#[derive(Clone, Debug, Serialize)]
pub struct ChannelConfidence {
    /// `Y`, `U` or `V` (encoded as log Y, U/Y, V/Y: `docs/color-model.md`).
    pub channel: &'static str,
    /// The channel's weight.
    pub lambda: f64,
    /// Samples of the channel in the capture.
    pub samples: usize,
    /// Estimated noise level of one sample, encoded units; `None` when the channel has no
    /// samples or no residual degrees of freedom.
    pub sigma: Option<f64>,
    /// Predicted standard deviation of every row (`view * lights + light`), encoded units;
    /// empty when `sigma` is unknown.
    pub sd: Vec<f64>,
    /// Per row, `sqrt(U[r] G^-1 U[r]^T) lambda / |U[r]|`: the fraction of the prior's
    /// uncertainty the capture leaves (near 0: measured; 1: the class prior alone).
    /// Independent of `sigma`, so present for every channel.
    pub prior_fraction: Vec<f64>,
}

/// The confidence map of a reconstruction.
#[derive(Clone, Debug, Serialize)]
pub struct Confidence {
    /// `btfgpu-confidence`.
    pub format: &'static str,
    /// Basis views.
    pub views: usize,
    /// Basis lights.
    pub lights: usize,
    /// Per channel (Y, U, V).
    pub channels: Vec<ChannelConfidence>,
}

/// The confidence map of reconstructing `stack` (sampled by `sampling`) with `basis` and
/// `lambda`. The noise level comes from a seeded sample of [`NOISE_TEXELS`] fully valid
/// texels of `stack` (`reconstruct` passes rows spread over the whole capture).
pub fn confidence(
    basis: &Basis,
    stack: &Stack,
    sampling: &SampleMap,
    lambda: Lambda,
) -> Result<Confidence, SolveError> {
    lambda.check()?;
    let texels = sample_texels(stack, sampling, NOISE_TEXELS, 0x00c0_ffee);
    let mut channels = Vec::with_capacity(3);
    for (c, &name) in CHANNEL_NAMES.iter().enumerate() {
        let u = basis.channels[c].u.as_ref();
        let (rows, k) = (u.nrows(), u.ncols());
        let l = lambda.of(c);
        let su = sampling.design_all(u, c);
        let n = su.nrows();
        let ginv = super::regularized_llt(su.as_ref(), None, l, name)?.inverse();
        // diag(U G^-1 U^T), row by row.
        let ug = u * &ginv;
        let quad: Vec<f64> = (0..rows)
            .map(|r| (0..k).map(|j| ug[(r, j)] * u[(r, j)]).sum::<f64>().max(0.0))
            .collect();
        let prior_fraction: Vec<f64> = (0..rows)
            .map(|r| {
                let norm = (0..k).map(|j| u[(r, j)] * u[(r, j)]).sum::<f64>().sqrt();
                if norm > 0.0 {
                    (quad[r].sqrt() * l / norm).min(1.0)
                } else {
                    0.0
                }
            })
            .collect();
        let sigma = noise_level(&su, &ginv, l, stack, sampling, c, &texels);
        let sd = match sigma {
            Some(s) => quad.iter().map(|q| s * q.sqrt()).collect(),
            None => Vec::new(),
        };
        channels.push(ChannelConfidence {
            channel: name,
            lambda: l,
            samples: n,
            sigma,
            sd,
            prior_fraction,
        });
    }
    Ok(Confidence {
        format: "btfgpu-confidence",
        views: basis.views.len(),
        lights: basis.lights.len(),
        channels,
    })
}

/// `sqrt(RSS / (texels (n - tr H)))` over `texels`, or `None` without samples or degrees of
/// freedom.
fn noise_level(
    su: &Mat<f64>,
    ginv: &Mat<f64>,
    lambda: f64,
    stack: &Stack,
    sampling: &SampleMap,
    c: usize,
    texels: &[usize],
) -> Option<f64> {
    let (n, k) = (su.nrows(), su.ncols());
    if n == 0 || texels.is_empty() {
        return None;
    }
    let trace_h = k as f64 - lambda * lambda * (0..k).map(|j| ginv[(j, j)]).sum::<f64>();
    let dof = n as f64 - trace_h;
    if dof.is_nan() || dof <= 0.5 {
        return None;
    }
    let b = measurements(stack, sampling, c, texels);
    // Residual b - SU G^-1 SU^T b.
    let v = ginv * (su.transpose() * &b);
    let fit = su * &v;
    let mut rss = 0.0;
    let mut count = 0usize;
    for t in 0..b.ncols() {
        for s in 0..n {
            let (x, y) = (b[(s, t)], fit[(s, t)]);
            if x.is_finite() {
                rss += (x - y) * (x - y);
                count += 1;
            }
        }
    }
    if count == 0 {
        return None;
    }
    let per_texel = count as f64 / n as f64;
    Some((rss / (per_texel * dof)).sqrt())
}

impl Confidence {
    /// Writes the map as JSON, atomically.
    pub fn write_json(&self, path: &std::path::Path) -> Result<(), crate::output::OutputError> {
        crate::output::write_json(path, self)
    }
}

/// Spearman's rank correlation of two equally long lists (average ranks for ties); `None`
/// when shorter than 2 or either is constant.
pub fn spearman(a: &[f64], b: &[f64]) -> Option<f64> {
    if a.len() != b.len() || a.len() < 2 {
        return None;
    }
    let (ra, rb) = (ranks(a), ranks(b));
    let n = a.len() as f64;
    let (ma, mb) = (ra.iter().sum::<f64>() / n, rb.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in ra.iter().zip(&rb) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma) * (x - ma);
        sbb += (y - mb) * (y - mb);
    }
    (saa > 0.0 && sbb > 0.0).then(|| sab / (saa * sbb).sqrt())
}

fn ranks(x: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..x.len()).collect();
    idx.sort_by(|&i, &j| x[i].total_cmp(&x[j]));
    let mut r = vec![0.0; x.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && x[idx[j + 1]] == x[idx[i]] {
            j += 1;
        }
        let avg = (i + j) as f64 / 2.0 + 1.0;
        for &id in &idx[i..=j] {
            r[id] = avg;
        }
        i = j + 1;
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spearman_of_monotone_and_reversed_lists() {
        let a = [1.0, 2.0, 3.0, 4.0, 5.0];
        let b = [10.0, 20.0, 25.0, 100.0, 1000.0];
        assert!((spearman(&a, &b).unwrap() - 1.0).abs() < 1e-12);
        let c: Vec<f64> = b.iter().rev().copied().collect();
        assert!((spearman(&a, &c).unwrap() + 1.0).abs() < 1e-12);
        assert_eq!(spearman(&a, &[1.0; 5]), None);
        // Ties get average ranks: [1, 2.5, 2.5, 4] against [1, 2, 3, 4].
        let r = spearman(&[1.0, 2.0, 2.0, 3.0], &[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert!((r - 0.9486832980505138).abs() < 1e-12, "{r}");
    }
}
