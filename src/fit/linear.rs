//! A closed-form Ward fit for where a per-texel nonlinear fit costs too much: the normal
//! fixed to the geometric normal `z` and, per texel, the roughness chosen from
//! [`ALPHA_GRID`], with the diffuse albedo (RGB) and the specular strength by weighted
//! linear least squares on the linear values, which are linear in them at a fixed normal
//! and roughness (`docs/method.md#linear-ward`).
//!
//! Each sample `y` is weighted by `1 / (y + m)^2`, `m` the texel's mean value, so that a
//! highlight counts by its relative error (as the nonlinear fit's log-domain loss does)
//! and a near-black sample by its absolute one. Negative solutions are clamped: a negative
//! specular strength refits the diffuse alone, a negative albedo channel becomes 0.
//! It costs four 4 x 4 normal equations per texel and roughness, so a 256 x 256 capture
//! fits in about a second.

use rayon::prelude::*;

use super::{load_stack, FitError, FitModel, WardFit, WardParams, ALPHA_MAX, SPECULAR_MAX};
use crate::capture::{Capture, Kind};
use crate::solve::Stack;

/// The roughness values tried per texel.
pub const ALPHA_GRID: [f64; 5] = [0.05, 0.1, 0.2, 0.35, 0.6];

/// The geometry of one image: the diffuse factor `max(l.z, 0) / pi` and the specular
/// factor `lobe(l, v, z, alpha) max(l.z, 0)` for each roughness of the grid.
struct Factors {
    diffuse: f64,
    specular: [f64; ALPHA_GRID.len()],
}

fn factors(entries: &[crate::capture::Entry]) -> Vec<Factors> {
    let z = glam::DVec3::Z;
    entries
        .iter()
        .map(|e| {
            let (v, l) = (e.view.to_vec(), e.light.to_vec());
            let nl = l.z.max(0.0);
            Factors {
                diffuse: nl / std::f64::consts::PI,
                specular: ALPHA_GRID.map(|a| crate::ward::lobe(l, v, z, a) * nl),
            }
        })
        .collect()
}

/// The luminance weights of R, G and B (the first row of [`crate::color::rgb_to_yuv`]).
fn luminance_weights() -> [f64; 3] {
    let a = crate::color::KG_U / crate::color::KB_U;
    let c = crate::color::KG_V / crate::color::KR_V;
    let s = 1.0 + a + c;
    [c / s, 1.0 / s, a / s]
}

/// Fits the listed texels (row-major indices into the capture's images) of a capture: a
/// [`WardFit`] of `texels.len()` x 1 texels in the order given, or of the capture's own
/// size when `texels` lists every texel in order.
pub(crate) fn fit_linear(capture: &Capture, texels: &[usize]) -> Result<WardFit, FitError> {
    let (w, h) = (capture.manifest.width, capture.manifest.height);
    let all = w * h;
    if let Some(bad) = texels.iter().find(|&&t| t >= all) {
        return Err(FitError::Options(format!(
            "texel {bad} is outside the capture's {all} texels"
        )));
    }
    let stack = load_stack(capture)?;
    let geo = factors(&capture.manifest.images);
    let lum = luminance_weights();
    let fitted: Vec<(WardParams, f32, bool)> = texels
        .par_iter()
        .map(|&t| fit_texel(&stack, &geo, lum, t))
        .collect();
    let whole = texels.len() == all && texels.iter().enumerate().all(|(i, &t)| i == t);
    let (width, height) = if whole { (w, h) } else { (texels.len(), 1) };
    let empty_texels = fitted.iter().filter(|f| f.2).count();
    let mut selected = [0usize; 3];
    for f in fitted.iter().filter(|f| !f.2) {
        selected[if f.0.specular > 0.0 { 1 } else { 0 }] += 1;
    }
    Ok(WardFit {
        width,
        height,
        model: FitModel::WardNoNormal,
        texels: fitted.iter().map(|f| f.0).collect(),
        rms: fitted.iter().map(|f| f.1).collect(),
        empty_texels,
        alpha_min: ALPHA_GRID[0],
        selected,
        capture: capture.dir.clone(),
    })
}

/// One texel: the best roughness of the grid by weighted residual; (parameters, relative
/// RMS error of the linear values, no valid sample).
fn fit_texel(stack: &Stack, geo: &[Factors], lum: [f64; 3], t: usize) -> (WardParams, f32, bool) {
    // The valid samples: (image, design row without the specular factor, value).
    let mut rows: Vec<(usize, [f64; 3], f64)> = Vec::with_capacity(stack.images.len() * 3);
    for (i, (kind, planes)) in stack.images.iter().enumerate() {
        for (c, plane) in planes.iter().enumerate() {
            let y = plane[t] as f64;
            if !y.is_finite() {
                continue;
            }
            let d = geo[i].diffuse;
            let row = match kind {
                Kind::Mono => lum.map(|w| w * d),
                Kind::Rgb => {
                    let mut r = [0.0; 3];
                    r[c] = d;
                    r
                }
            };
            rows.push((i, row, y));
        }
    }
    if rows.is_empty() {
        return (WardParams::EMPTY, 0.0, true);
    }
    let mean = rows.iter().map(|r| r.2.abs()).sum::<f64>() / rows.len() as f64;
    let m = mean.max(1e-12);
    let yy: f64 = rows.iter().map(|r| r.2 * r.2).sum();
    let mut best: Option<(f64, [f64; 4], usize)> = None;
    for g in 0..ALPHA_GRID.len() {
        let mut n = [[0.0f64; 4]; 4];
        let mut b = [0.0f64; 4];
        for &(i, d, y) in &rows {
            let wgt = 1.0 / (y.max(0.0) + m).powi(2);
            let a = [d[0], d[1], d[2], geo[i].specular[g]];
            for p in 0..4 {
                b[p] += wgt * a[p] * y;
                for q in 0..4 {
                    n[p][q] += wgt * a[p] * a[q];
                }
            }
        }
        let x = clamped_solution(&n, &b);
        // The weighted residual of x: sum w (a.x - y)^2.
        let cost: f64 = rows
            .iter()
            .map(|&(i, d, y)| {
                let wgt = 1.0 / (y.max(0.0) + m).powi(2);
                let p = d[0] * x[0] + d[1] * x[1] + d[2] * x[2] + geo[i].specular[g] * x[3];
                wgt * (p - y) * (p - y)
            })
            .sum();
        if best.is_none_or(|(c, _, _)| cost < c) {
            best = Some((cost, x, g));
        }
    }
    let (_, x, g) = best.expect("the grid is not empty");
    let sse: f64 = rows
        .iter()
        .map(|&(i, d, y)| {
            let p = d[0] * x[0] + d[1] * x[1] + d[2] * x[2] + geo[i].specular[g] * x[3];
            (p - y) * (p - y)
        })
        .sum();
    let params = WardParams {
        diffuse: [x[0] as f32, x[1] as f32, x[2] as f32],
        specular: x[3] as f32,
        alpha: if x[3] > 0.0 {
            ALPHA_GRID[g] as f32
        } else {
            ALPHA_MAX as f32
        },
        normal: [0.0, 0.0, 1.0],
    };
    let rms = if yy > 0.0 { (sse / yy).sqrt() } else { 0.0 };
    (params, rms as f32, false)
}

/// The least-squares solution of `n x = b` with `x >= 0` enforced the simple way: a
/// negative specular strength (x[3]) is set to 0 and the diffuse refitted, a negative
/// albedo channel is set to 0, and the strength is capped at [`SPECULAR_MAX`].
fn clamped_solution(n: &[[f64; 4]; 4], b: &[f64; 4]) -> [f64; 4] {
    let mut x = solve(n, b, 4);
    if x[3] < 0.0 {
        x = solve(n, b, 3);
        x[3] = 0.0;
    }
    x[3] = x[3].min(SPECULAR_MAX);
    for v in x.iter_mut().take(3) {
        *v = v.max(0.0);
    }
    x
}

/// Solves the leading `k` x `k` block of `n x = b` (Gaussian elimination with partial
/// pivoting and a relative ridge of 1e-12 on the diagonal, so that an unlit channel
/// gives 0, not a division by zero); the other entries of `x` are 0.
fn solve(n: &[[f64; 4]; 4], b: &[f64; 4], k: usize) -> [f64; 4] {
    let trace: f64 = (0..k).map(|i| n[i][i]).sum::<f64>().max(1e-300);
    let mut a = [[0.0f64; 5]; 4];
    for i in 0..k {
        for j in 0..k {
            a[i][j] = n[i][j];
        }
        a[i][i] += 1e-12 * trace;
        a[i][4] = b[i];
    }
    for col in 0..k {
        let piv = (col..k)
            .max_by(|&p, &q| a[p][col].abs().total_cmp(&a[q][col].abs()))
            .unwrap_or(col);
        a.swap(col, piv);
        let d = a[col][col];
        if d.abs() < 1e-300 {
            continue;
        }
        for r in 0..k {
            if r != col {
                let f = a[r][col] / d;
                let pivot = a[col];
                for (x, p) in a[r][col..].iter_mut().zip(&pivot[col..]) {
                    *x -= f * p;
                }
            }
        }
    }
    let mut x = [0.0f64; 4];
    for i in 0..k {
        x[i] = if a[i][i].abs() < 1e-300 {
            0.0
        } else {
            a[i][4] / a[i][i]
        };
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Ward values with the normal z and a roughness of the grid are recovered exactly,
    /// from mono and rgb images together; a texel without a lobe gets none.
    #[test]
    fn recovers_ward_parameters_with_the_geometric_normal() {
        let configs = crate::capture::device::Device::preset("tac7-30")
            .unwrap()
            .configurations();
        let entries: Vec<_> = configs.iter().map(|c| c.entry("x.exr".into())).collect();
        let geo = factors(&entries);
        let truth = [
            WardParams {
                diffuse: [0.4, 0.25, 0.1],
                specular: 0.3,
                alpha: ALPHA_GRID[2] as f32,
                normal: [0.0, 0.0, 1.0],
            },
            WardParams {
                diffuse: [0.2, 0.2, 0.3],
                specular: 0.0,
                alpha: ALPHA_MAX as f32,
                normal: [0.0, 0.0, 1.0],
            },
        ];
        let lum = luminance_weights();
        let images = configs
            .iter()
            .map(|c| {
                let (v, l) = (c.view.to_vec(), c.light.to_vec());
                let rgb: Vec<[f64; 3]> = truth.iter().map(|p| p.eval(v, l)).collect();
                let planes = match c.kind {
                    Kind::Mono => vec![rgb
                        .iter()
                        .map(|x| (lum[0] * x[0] + lum[1] * x[1] + lum[2] * x[2]) as f32)
                        .collect()],
                    Kind::Rgb => (0..3)
                        .map(|k| rgb.iter().map(|x| x[k] as f32).collect())
                        .collect(),
                };
                (c.kind, planes)
            })
            .collect();
        let stack = Stack { texels: 2, images };
        for (t, want) in truth.iter().enumerate() {
            let (got, rms, empty) = fit_texel(&stack, &geo, lum, t);
            assert!(!empty);
            assert!(rms < 1e-5, "texel {t}: rms {rms}");
            for k in 0..3 {
                assert!(
                    (got.diffuse[k] - want.diffuse[k]).abs() < 1e-4,
                    "{t}: {got:?}"
                );
            }
            assert!((got.specular - want.specular).abs() < 1e-4, "{t}: {got:?}");
            if want.specular > 0.0 {
                assert_eq!(got.alpha, want.alpha, "{t}: {got:?}");
            }
        }
    }

    #[test]
    fn solve_inverts_a_small_system() {
        let n = [
            [4.0, 1.0, 0.0, 0.5],
            [1.0, 3.0, 0.2, 0.0],
            [0.0, 0.2, 2.0, 0.1],
            [0.5, 0.0, 0.1, 1.0],
        ];
        let x0 = [0.3, -0.2, 0.7, 0.1];
        let b: [f64; 4] = std::array::from_fn(|i| (0..4).map(|j| n[i][j] * x0[j]).sum());
        let x = solve(&n, &b, 4);
        for i in 0..4 {
            assert!((x[i] - x0[i]).abs() < 1e-9, "{x:?}");
        }
        // The 3 x 3 block ignores the fourth unknown.
        let x = solve(&n, &b, 3);
        assert_eq!(x[3], 0.0);
    }

    #[test]
    fn a_negative_strength_refits_the_diffuse_alone() {
        // Diffuse 1, strength -1 as the unconstrained solution.
        let n = [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let x = clamped_solution(&n, &[1.0, 0.5, -0.5, -1.0]);
        let want = [1.0, 0.5, 0.0, 0.0];
        for i in 0..4 {
            assert!((x[i] - want[i]).abs() < 1e-9, "{x:?}");
        }
    }
}
