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
//!
//! `fit_linear_normals` adds a normal per texel the same closed-form way: photometric
//! stereo on the texel's luminance (weighted least squares for `rho n` over the lit
//! images, refitted once without the samples far above it, which are the highlights;
//! optionally averaged over the texel's neighbours, so that the normals of noisy samples
//! do not vary texel to texel more than the surface does; the tilt capped at
//! [`MAX_TILT_DEG`]), then the grid fit above at that normal and at `z`, whichever leaves
//! the smaller weighted residual.
//!
//! `fit_refined` starts the Ward fit of [`crate::fit`] (log-domain Huber loss, normal,
//! lobe and albedo free) from that closed-form solution and takes a few
//! Levenberg-Marquardt steps per texel: the normals and lobes the nonlinear fit finds, at
//! a fraction of its cost (one start instead of three, a few steps instead of up to 100;
//! `docs/method.md#the-refined-carrier`).

use glam::DVec3;
use rayon::prelude::*;

use super::texel::TILT_MAX;
use super::{
    load_stack, FitError, FitModel, WardFit, WardParams, ALPHA_MAX, DEFAULT_ALPHA_MIN, SPECULAR_MAX,
};
use crate::capture::{Capture, Kind};
use crate::solve::Stack;

/// The roughness values tried per texel.
pub const ALPHA_GRID: [f64; 5] = [0.05, 0.1, 0.2, 0.35, 0.6];

/// The largest tilt of a photometric-stereo normal from `z`, degrees: beyond it the
/// estimate is pulled back to this tilt (the scanner's lights reach 70 degrees, and a
/// steeper estimate rests on the few lights on one side).
pub const MAX_TILT_DEG: f64 = 50.0;

/// The geometry of one image at a normal `n`: the diffuse factor `max(n.l, 0) / pi` and
/// the specular factor `lobe(l, v, n, alpha) max(n.l, 0)` for each roughness of the grid.
struct Factors {
    diffuse: f64,
    specular: [f64; ALPHA_GRID.len()],
}

/// Each image's unit view and light (sample frame).
fn directions(entries: &[crate::capture::Entry]) -> Vec<(DVec3, DVec3)> {
    entries
        .iter()
        .map(|e| (e.view.to_vec(), e.light.to_vec()))
        .collect()
}

fn factors_at(dirs: &[(DVec3, DVec3)], n: DVec3) -> Vec<Factors> {
    const G: usize = ALPHA_GRID.len();
    // The lobe's direction terms once for the whole grid (`ward::lobe` per roughness, the
    // same terms), and every image's exponentials of one roughness at once.
    let terms: Vec<(f64, Option<crate::ward::Half>)> = dirs
        .iter()
        .map(|&(v, l)| {
            let nl = n.dot(l).max(0.0);
            let half = crate::ward::Half::new(l, v, n).filter(|_| nl > 0.0);
            (nl, half)
        })
        .collect();
    let exps: [Vec<f64>; G] = std::array::from_fn(|g| {
        let mut e: Vec<f64> = terms
            .iter()
            .map(|(_, half)| half.map_or(0.0, |h| h.exponent(ALPHA_GRID[g])))
            .collect();
        crate::vmath::exp_in_place(&mut e);
        e
    });
    terms
        .iter()
        .enumerate()
        .map(|(i, &(nl, half))| Factors {
            diffuse: nl / std::f64::consts::PI,
            specular: match half {
                Some(h) => std::array::from_fn(|g| h.lobe_with(ALPHA_GRID[g], exps[g][i]) * nl),
                None => [0.0; G],
            },
        })
        .collect()
}

#[cfg(test)]
fn factors(entries: &[crate::capture::Entry]) -> Vec<Factors> {
    factors_at(&directions(entries), DVec3::Z)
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
    fit_closed_form(capture, texels, None)
}

/// [`fit_linear`] with a normal per texel from photometric stereo (module documentation),
/// the estimates `rho n` averaged over the `(2 radius + 1)^2` texels around each texel
/// (clipped at the image's edges; 0: each texel its own) before they are normalized: the
/// texel keeps `z` where that fits its samples better.
pub(crate) fn fit_linear_normals(
    capture: &Capture,
    texels: &[usize],
    radius: usize,
) -> Result<WardFit, FitError> {
    fit_closed_form(capture, texels, Some(radius))
}

/// [`fit_linear_normals`] refined per texel by at most `iterations` Levenberg-Marquardt
/// steps of the Ward fit ([`crate::fit`]'s loss, roughness from [`DEFAULT_ALPHA_MIN`]; the
/// normal free with `free_normal`, else held at the closed form's), started from the
/// closed-form solution: normals and lobes as
/// accurate as the nonlinear fit's where the samples determine them, at a fraction of its
/// cost (one start, a few steps).
pub(crate) fn fit_refined(
    capture: &Capture,
    texels: &[usize],
    radius: usize,
    iterations: usize,
    free_normal: bool,
) -> Result<WardFit, FitError> {
    let stack = load_texels(capture, texels)?;
    let start = fit_closed_form_from(capture, &stack, texels, Some(radius))?;
    Ok(refine_from(
        capture,
        &stack,
        texels,
        start,
        iterations,
        free_normal,
    ))
}

/// [`fit_refined`] with the normal held (first), and a refinement with the normal free
/// (second): with `free_from_held` `None`, from the same closed-form start with the same
/// steps, bit for bit what two [`fit_refined`] calls give, for the cost of one closed
/// form; with `Some(k)`, `k` steps from the held refinement's result.
///
/// `stages` receives the seconds of each part: the capture's images loaded, the closed
/// form (normals included), the refinements.
pub(crate) fn fit_refined_pair(
    capture: &Capture,
    texels: &[usize],
    radius: usize,
    iterations: usize,
    free_from_held: Option<usize>,
    stages: &mut Vec<(String, f64)>,
) -> Result<(WardFit, WardFit), FitError> {
    let mut t = std::time::Instant::now();
    let mut lap = |name: &str, stages: &mut Vec<(String, f64)>| {
        stages.push((name.to_string(), t.elapsed().as_secs_f64()));
        t = std::time::Instant::now();
    };
    let stack = load_texels(capture, texels)?;
    lap("load", stages);
    let start = fit_closed_form_from(capture, &stack, texels, Some(radius))?;
    lap("closed form", stages);
    let (held, free) = match free_from_held {
        None => {
            let held = refine_from(capture, &stack, texels, start.clone(), iterations, false);
            let free = refine_from(capture, &stack, texels, start, iterations, true);
            (held, free)
        }
        Some(k) => refine_pair_from(capture, &stack, texels, start, iterations, k),
    };
    lap("refinements", stages);
    Ok((held, free))
}

/// At most `iterations` Levenberg-Marquardt steps per texel from the closed-form `fit`.
fn refine_from(
    capture: &Capture,
    stack: &Stack,
    texels: &[usize],
    mut fit: WardFit,
    iterations: usize,
    free_normal: bool,
) -> WardFit {
    let model = if free_normal {
        FitModel::Ward
    } else {
        FitModel::WardNoNormal
    };
    let geom = super::geometry(capture);
    // Per texel whether it has no observation (the closed form's empty texels, left as
    // they are).
    let empty: Vec<bool> = fit
        .texels
        .par_iter_mut()
        .zip(fit.rms.par_iter_mut())
        .zip(texels.par_iter())
        .map_init(
            || (Vec::new(), super::texel::Workspace::default()),
            |(obs, ws), ((p, r), &t)| {
                super::observations(stack, t, obs);
                if obs.is_empty() {
                    return true;
                }
                let start = start_of(p);
                let (x, err) = super::texel::refine(
                    &geom,
                    obs,
                    &start,
                    model,
                    REFINE_ALPHA_MIN,
                    iterations,
                    ws,
                );
                *p = super::to_params(&x, model);
                *r = err as f32;
                false
            },
        )
        .collect();
    refined(&mut fit, &empty);
    fit
}

/// The roughness floor of the refinements.
const REFINE_ALPHA_MIN: f64 = DEFAULT_ALPHA_MIN;

/// The refinement's start from a fit's parameters (roughness clamped to the refinement's
/// range, the normal as its tilt).
fn start_of(p: &WardParams) -> [f64; super::texel::N] {
    let n = p.normal.map(f64::from);
    let tilt = |c: f64| (c / n[2].max(1e-6)).clamp(-TILT_MAX, TILT_MAX);
    [
        p.diffuse[0] as f64,
        p.diffuse[1] as f64,
        p.diffuse[2] as f64,
        p.specular as f64,
        (p.alpha as f64).clamp(REFINE_ALPHA_MIN, ALPHA_MAX),
        tilt(n[0]),
        tilt(n[1]),
    ]
}

/// A refined fit's model, roughness floor and counts, `empty` per texel.
fn refined(fit: &mut WardFit, empty: &[bool]) {
    fit.model = FitModel::Ward;
    fit.alpha_min = REFINE_ALPHA_MIN;
    fit.empty_texels = empty.iter().filter(|&&e| e).count();
    fit.selected = kinds(
        fit.texels
            .iter()
            .zip(empty)
            .filter(|(_, &e)| !e)
            .map(|(p, _)| p),
    );
}

/// [`refine_from`] with the normals held (`iterations` steps from `fit`), then with them
/// free (`free_steps` from the held result, as a fit stores it): bit for bit the two
/// calls in turn, each texel's observations gathered once
/// ([`super::texel::refine_held_then_free`]).
fn refine_pair_from(
    capture: &Capture,
    stack: &Stack,
    texels: &[usize],
    fit: WardFit,
    iterations: usize,
    free_steps: usize,
) -> (WardFit, WardFit) {
    let geom = super::geometry(capture);
    let mut held = fit.clone();
    let mut free = fit;
    let restart =
        |x: &[f64; super::texel::N]| start_of(&super::to_params(x, FitModel::WardNoNormal));
    let empty: Vec<bool> = held
        .texels
        .par_iter_mut()
        .zip(held.rms.par_iter_mut())
        .zip(free.texels.par_iter_mut().zip(free.rms.par_iter_mut()))
        .zip(texels.par_iter())
        .map_init(
            || (Vec::new(), super::texel::Workspace::default()),
            |(obs, ws), (((ph, rh), (pf, rf)), &t)| {
                super::observations(stack, t, obs);
                if obs.is_empty() {
                    return true;
                }
                let start = start_of(ph);
                let [h, f] = super::texel::refine_held_then_free(
                    &geom,
                    obs,
                    &start,
                    REFINE_ALPHA_MIN,
                    iterations,
                    free_steps,
                    &restart,
                    ws,
                );
                *ph = super::to_params(&h.0, FitModel::WardNoNormal);
                *rh = h.1 as f32;
                *pf = super::to_params(&f.0, FitModel::Ward);
                *rf = f.1 as f32;
                false
            },
        )
        .collect();
    refined(&mut held, &empty);
    refined(&mut free, &empty);
    (held, free)
}

/// How many of `params` are diffuse only, carry a lobe with the normal `z`, and have a
/// tilted normal ([`WardFit::selected`]'s three counts).
fn kinds<'a>(params: impl Iterator<Item = &'a WardParams>) -> [usize; 3] {
    let mut selected = [0usize; 3];
    for p in params {
        selected[if p.normal != [0.0, 0.0, 1.0] {
            2
        } else if p.specular > 0.0 {
            1
        } else {
            0
        }] += 1;
    }
    selected
}

/// The capture's images, checked against the texel list first.
fn load_texels(capture: &Capture, texels: &[usize]) -> Result<Stack, FitError> {
    let all = capture.manifest.width * capture.manifest.height;
    if let Some(bad) = texels.iter().find(|&&t| t >= all) {
        return Err(FitError::Options(format!(
            "texel {bad} is outside the capture's {all} texels"
        )));
    }
    load_stack(capture)
}

fn fit_closed_form(
    capture: &Capture,
    texels: &[usize],
    normals: Option<usize>,
) -> Result<WardFit, FitError> {
    let stack = load_texels(capture, texels)?;
    fit_closed_form_from(capture, &stack, texels, normals)
}

fn fit_closed_form_from(
    capture: &Capture,
    stack: &Stack,
    texels: &[usize],
    normals: Option<usize>,
) -> Result<WardFit, FitError> {
    let (w, h) = (capture.manifest.width, capture.manifest.height);
    let all = w * h;
    let dirs = directions(&capture.manifest.images);
    let geo = factors_at(&dirs, DVec3::Z);
    let lum = luminance_weights();
    let field = normals.map(|radius| normal_field(stack, &dirs, lum, w, h, radius));
    let fitted: Vec<(WardParams, f32, bool)> = texels
        .par_iter()
        .map_init(Vec::new, |samples, &t| {
            texel_samples(stack, t, samples);
            let flat = fit_samples(samples, &geo, lum);
            let Some(n) = field.as_ref().and_then(|f| f[t]) else {
                return flat;
            };
            if flat.2 {
                return flat;
            }
            let tilted = fit_samples(samples, &factors_at(&dirs, n), lum);
            if tilted.3 < flat.3 {
                let mut p = tilted.0;
                p.normal = n.as_vec3().to_array();
                (p, tilted.1, false, tilted.3)
            } else {
                flat
            }
        })
        .map(|f| (f.0, f.1, f.2))
        .collect();
    let whole = texels.len() == all && texels.iter().enumerate().all(|(i, &t)| i == t);
    let (width, height) = if whole { (w, h) } else { (texels.len(), 1) };
    let empty_texels = fitted.iter().filter(|f| f.2).count();
    let selected = kinds(fitted.iter().filter(|f| !f.2).map(|f| &f.0));
    Ok(WardFit {
        width,
        height,
        model: if normals.is_some() {
            FitModel::Ward
        } else {
            FitModel::WardNoNormal
        },
        texels: fitted.iter().map(|f| f.0).collect(),
        rms: fitted.iter().map(|f| f.1).collect(),
        empty_texels,
        alpha_min: ALPHA_GRID[0],
        selected,
        capture: capture.dir.clone(),
    })
}

/// The normal of every texel of a `w` x `h` capture: the photometric-stereo estimates
/// `rho n` ([`stereo_estimate`]) summed over the window of `radius` texels around it, then
/// normalized and capped ([`capped`]); `None` where no estimate in the window is usable.
fn normal_field(
    stack: &Stack,
    dirs: &[(DVec3, DVec3)],
    lum: [f64; 3],
    w: usize,
    h: usize,
    radius: usize,
) -> Vec<Option<DVec3>> {
    let estimates: Vec<Option<DVec3>> = (0..w * h)
        .into_par_iter()
        .map(|t| stereo_estimate(stack, dirs, lum, t))
        .collect();
    (0..w * h)
        .into_par_iter()
        .map(|t| {
            let (x, y) = (t % w, t / w);
            let mut sum = DVec3::ZERO;
            let mut any = false;
            for yy in y.saturating_sub(radius)..(y + radius + 1).min(h) {
                for xx in x.saturating_sub(radius)..(x + radius + 1).min(w) {
                    if let Some(b) = estimates[yy * w + xx] {
                        sum += b;
                        any = true;
                    }
                }
            }
            if any {
                capped(sum)
            } else {
                None
            }
        })
        .collect()
}

/// The unit normal along `b` with its tilt from `z` capped at [`MAX_TILT_DEG`] (same
/// azimuth); `None` for a `b` that is not finite or points below the surface.
fn capped(b: DVec3) -> Option<DVec3> {
    if !b.is_finite() || b.z <= 0.0 {
        return None;
    }
    let n = b.normalize();
    let max_tilt = MAX_TILT_DEG.to_radians();
    if n.z.clamp(-1.0, 1.0).acos() <= max_tilt {
        return Some(n);
    }
    let xy = DVec3::new(n.x, n.y, 0.0).normalize();
    Some(xy * max_tilt.sin() + DVec3::Z * max_tilt.cos())
}

/// The photometric-stereo normal of texel `t` alone: [`stereo_estimate`], [`capped`].
#[cfg(test)]
fn stereo_normal(stack: &Stack, dirs: &[(DVec3, DVec3)], lum: [f64; 3], t: usize) -> Option<DVec3> {
    stereo_estimate(stack, dirs, lum, t).and_then(capped)
}

/// The photometric-stereo estimate of texel `t`: `b = rho n` by least squares on the
/// luminance of the images lit from above (each sample weighted by `1 / (y + m)^2` as in
/// the grid fit), refitted once without the samples more than 1.5 times (plus a tenth of
/// the mean) above the first fit, which are the highlights a diffuse model cannot carry.
/// `None` when fewer than 4 samples remain or the system is singular.
fn stereo_estimate(
    stack: &Stack,
    dirs: &[(DVec3, DVec3)],
    lum: [f64; 3],
    t: usize,
) -> Option<DVec3> {
    let mut samples: Vec<(DVec3, f64)> = Vec::with_capacity(stack.images.len());
    for (i, (kind, planes)) in stack.images.iter().enumerate() {
        let l = dirs[i].1;
        if l.z <= 0.0 {
            continue;
        }
        let y = match kind {
            Kind::Mono => planes[0][t] as f64,
            Kind::Rgb => (0..3).map(|c| lum[c] * planes[c][t] as f64).sum(),
        };
        if y.is_finite() {
            samples.push((l, y));
        }
    }
    let m =
        (samples.iter().map(|s| s.1.abs()).sum::<f64>() / samples.len().max(1) as f64).max(1e-12);
    let solve3 = |keep: &dyn Fn(DVec3, f64) -> bool| -> Option<DVec3> {
        let (mut n, mut b, mut count) = (glam::DMat3::ZERO, DVec3::ZERO, 0usize);
        for &(l, y) in &samples {
            if !keep(l, y) {
                continue;
            }
            let w = 1.0 / (y.max(0.0) + m).powi(2);
            n += glam::DMat3::from_cols(l * l.x, l * l.y, l * l.z) * w;
            b += l * (w * y);
            count += 1;
        }
        let trace = n.x_axis.x + n.y_axis.y + n.z_axis.z;
        if count < 4 || n.determinant().abs() <= 1e-12 * trace.powi(3) {
            return None;
        }
        Some(n.inverse() * b)
    };
    let first = solve3(&|_, _| true)?;
    Some(solve3(&|l, y| y <= 1.5 * first.dot(l).max(0.0) + 0.1 * m).unwrap_or(first))
}

/// One valid sample of a texel: its image, its channel (0, 1, 2: R, G, B of an rgb
/// image; [`MONO`]: a mono image's luminance) and its value.
type Sample = (u32, u8, f64);

/// The channel of a mono image's sample in a [`Sample`].
const MONO: u8 = 3;

/// The valid (finite) samples of texel `t`, into `out`.
fn texel_samples(stack: &Stack, t: usize, out: &mut Vec<Sample>) {
    out.clear();
    for (i, (kind, planes)) in stack.images.iter().enumerate() {
        for (c, plane) in planes.iter().enumerate() {
            let y = plane[t] as f64;
            if y.is_finite() {
                let c = match kind {
                    Kind::Mono => MONO,
                    Kind::Rgb => c as u8,
                };
                out.push((i as u32, c, y));
            }
        }
    }
}

/// The weighted normal equations `N x = b` of every roughness of the grid, in the
/// unknowns `x = (rho_d R, G, B, rho_s)`, and `sum w y^2`, from the samples with weights
/// `w = 1 / (max(y, 0) + m)^2`. A sample's design row is `d e_c` for an rgb sample of
/// channel `c` and `d lum` for a mono one (`d` the image's diffuse factor), then its
/// specular factor `s_g`; the diffuse block is therefore `sum_mono w d^2 lum lum^T` plus
/// the diagonal of the rgb channels' `sum w d^2`, and the specular column `sum_mono w d
/// s_g lum` plus the rgb channels' `sum w d s_g`: sums of scalars per sample, the
/// outer products assembled once (`tests`: the same system as the rows summed one by one).
struct Grid {
    n: [[[f64; 4]; 4]; ALPHA_GRID.len()],
    b: [[f64; 4]; ALPHA_GRID.len()],
    wyy: f64,
}

fn normal_equations(samples: &[Sample], geo: &[Factors], lum: [f64; 3], m: f64) -> Grid {
    const G: usize = ALPHA_GRID.len();
    // Per channel (R, G, B, mono): sum w d^2, sum w d y, and sum w d s_g per roughness.
    let mut dd = [0.0f64; 4];
    let mut dy = [0.0f64; 4];
    let mut ds = [[0.0f64; G]; 4];
    let (mut ss, mut sy, mut wyy) = ([0.0f64; G], [0.0f64; G], 0.0f64);
    for &(i, c, y) in samples {
        let w = 1.0 / (y.max(0.0) + m).powi(2);
        let f = &geo[i as usize];
        let c = c as usize;
        let wd = w * f.diffuse;
        dd[c] += wd * f.diffuse;
        dy[c] += wd * y;
        for g in 0..G {
            let spec = f.specular[g];
            ds[c][g] += wd * spec;
            ss[g] += w * spec * spec;
            sy[g] += w * spec * y;
        }
        wyy += w * y * y;
    }
    let mono = MONO as usize;
    let mut n0 = [[0.0f64; 4]; 4];
    let mut b0 = [0.0f64; 4];
    for p in 0..3 {
        for q in 0..3 {
            n0[p][q] = dd[mono] * lum[p] * lum[q];
        }
        n0[p][p] += dd[p];
        b0[p] = dy[mono] * lum[p] + dy[p];
    }
    let (mut n, mut b) = ([n0; G], [b0; G]);
    for g in 0..G {
        for p in 0..3 {
            let v = ds[mono][g] * lum[p] + ds[p][g];
            n[g][p][3] = v;
            n[g][3][p] = v;
        }
        n[g][3][3] = ss[g];
        b[g][3] = sy[g];
    }
    Grid { n, b, wyy }
}

/// One texel: the best roughness of the grid by weighted residual ([`fit_samples`] of
/// [`texel_samples`]).
#[cfg(test)]
fn fit_texel(
    stack: &Stack,
    geo: &[Factors],
    lum: [f64; 3],
    t: usize,
) -> (WardParams, f32, bool, f64) {
    let mut samples = Vec::new();
    texel_samples(stack, t, &mut samples);
    fit_samples(&samples, geo, lum)
}

/// A texel's samples: the best roughness of the grid by weighted residual; (parameters,
/// relative RMS error of the linear values, no valid sample, weighted residual).
fn fit_samples(samples: &[Sample], geo: &[Factors], lum: [f64; 3]) -> (WardParams, f32, bool, f64) {
    const G: usize = ALPHA_GRID.len();
    if samples.is_empty() {
        return (WardParams::EMPTY, 0.0, true, f64::INFINITY);
    }
    let mean = samples.iter().map(|s| s.2.abs()).sum::<f64>() / samples.len() as f64;
    let m = mean.max(1e-12);
    let grid = normal_equations(samples, geo, lum, m);
    let xs: [[f64; 4]; G] = std::array::from_fn(|g| clamped_solution(&grid.n[g], &grid.b[g]));
    // The weighted residual of each solution, sum w (a.x - y)^2 = x.N x - 2 b.x + sum w y^2
    // (exact for any x, the clamped ones too).
    let costs: [f64; G] = std::array::from_fn(|g| {
        let (x, n, b) = (&xs[g], &grid.n[g], &grid.b[g]);
        let mut c = grid.wyy;
        for p in 0..4 {
            c -= 2.0 * b[p] * x[p];
            for q in 0..4 {
                c += x[p] * n[p][q] * x[q];
            }
        }
        c
    });
    let mut best: Option<(f64, [f64; 4], usize)> = None;
    for g in 0..G {
        if best.is_none_or(|(c, _, _)| costs[g] < c) {
            best = Some((costs[g], xs[g], g));
        }
    }
    let (cost, x, g) = best.expect("the grid is not empty");
    let lx = lum[0] * x[0] + lum[1] * x[1] + lum[2] * x[2];
    let (mut sse, mut yy) = (0.0f64, 0.0f64);
    for &(i, c, y) in samples {
        let f = &geo[i as usize];
        let diffuse = if c == MONO { lx } else { x[c as usize] };
        let p = f.diffuse * diffuse + f.specular[g] * x[3];
        sse += (p - y) * (p - y);
        yy += y * y;
    }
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
    (params, rms as f32, false, cost)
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

    /// Each configuration's image of `truth`'s texels (Ward values; a mono image their
    /// luminance), as the fit's stack holds them.
    fn rendered(
        configs: &[crate::capture::device::Configuration],
        truth: &[WardParams],
    ) -> Vec<(Kind, Vec<Vec<f32>>)> {
        let lum = luminance_weights();
        configs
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
            .collect()
    }

    /// The normal equations assembled from per-channel sums are the design rows' summed
    /// one sample at a time, on random samples of mono and rgb images.
    #[test]
    #[allow(clippy::needless_range_loop)] // a 4 x 4 system's entries
    fn normal_equations_are_the_rows_summed() {
        let configs = crate::capture::device::Device::preset("tac7-30")
            .unwrap()
            .configurations();
        let entries: Vec<_> = configs.iter().map(|c| c.entry("x.exr".into())).collect();
        let n = DVec3::new(0.2, -0.1, 1.0).normalize();
        let geo = factors_at(&directions(&entries), n);
        let lum = luminance_weights();
        let mut rng = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            (rng >> 11) as f64 / (1u64 << 53) as f64
        };
        let samples: Vec<Sample> = (0..geo.len())
            .flat_map(|i| {
                let c = if i % 5 == 0 {
                    vec![0, 1, 2]
                } else {
                    vec![MONO]
                };
                c.into_iter().map(move |c| (i as u32, c, 0.0))
            })
            .collect::<Vec<_>>()
            .into_iter()
            .map(|(i, c, _)| (i, c, next() * 2.0 - 0.2))
            .collect();
        let m = 0.37;
        let grid = normal_equations(&samples, &geo, lum, m);
        for g in 0..ALPHA_GRID.len() {
            let (mut nn, mut bb, mut wyy) = ([[0.0f64; 4]; 4], [0.0f64; 4], 0.0);
            for &(i, c, y) in &samples {
                let f = &geo[i as usize];
                let mut a = [0.0, 0.0, 0.0, f.specular[g]];
                if c == MONO {
                    (0..3).for_each(|k| a[k] = lum[k] * f.diffuse);
                } else {
                    a[c as usize] = f.diffuse;
                }
                let w = 1.0 / (y.max(0.0) + m).powi(2);
                for p in 0..4 {
                    bb[p] += w * a[p] * y;
                    for q in 0..4 {
                        nn[p][q] += w * a[p] * a[q];
                    }
                }
                wyy += w * y * y;
            }
            let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * (1.0 + b.abs());
            assert!(close(grid.wyy, wyy));
            for p in 0..4 {
                assert!(close(grid.b[g][p], bb[p]), "b[{g}][{p}]");
                for q in 0..4 {
                    assert!(close(grid.n[g][p][q], nn[p][q]), "n[{g}][{p}][{q}]");
                }
            }
        }
    }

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
        let images = rendered(&configs, &truth);
        let stack = Stack { texels: 2, images };
        for (t, want) in truth.iter().enumerate() {
            let (got, rms, empty, _) = fit_texel(&stack, &geo, lum, t);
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

    /// A tilted texel: photometric stereo finds its normal (exactly for a diffuse one,
    /// within a few degrees beside a highlight), and the grid fit at that normal explains
    /// the samples better than at `z`; a level glossy texel's estimate stays within a few
    /// degrees of `z` (its highlights trimmed).
    #[test]
    fn photometric_stereo_finds_a_tilted_normal() {
        let configs = crate::capture::device::Device::preset("tac7-30")
            .unwrap()
            .configurations();
        let entries: Vec<_> = configs.iter().map(|c| c.entry("x.exr".into())).collect();
        let dirs = directions(&entries);
        let tilt = |deg: f64, az: f64| {
            let (t, a) = (deg.to_radians(), az.to_radians());
            DVec3::new(t.sin() * a.cos(), t.sin() * a.sin(), t.cos())
        };
        let truth = [
            (tilt(20.0, 30.0), 0.0, 1.0),
            (tilt(15.0, 200.0), 0.2, 5.0),
            (DVec3::Z, 0.2, 5.0),
        ];
        let truth: Vec<WardParams> = truth
            .iter()
            .map(|&(n, s, _)| WardParams {
                diffuse: [0.4, 0.3, 0.2],
                specular: s as f32,
                alpha: 0.2,
                normal: n.as_vec3().to_array(),
            })
            .collect();
        let lum = luminance_weights();
        let images = rendered(&configs, &truth);
        let stack = Stack {
            texels: truth.len(),
            images,
        };
        let angle = |a: DVec3, b: DVec3| a.dot(b).clamp(-1.0, 1.0).acos().to_degrees();
        let want = |t: usize| DVec3::from_array(truth[t].normal.map(f64::from));
        let diffuse = stereo_normal(&stack, &dirs, lum, 0).expect("a normal");
        assert!(angle(diffuse, want(0)) < 0.01, "{diffuse}");
        let glossy = stereo_normal(&stack, &dirs, lum, 1).expect("a normal");
        assert!(angle(glossy, want(1)) < 5.0, "{glossy} against {}", want(1));
        let flat = fit_texel(&stack, &factors_at(&dirs, DVec3::Z), lum, 1);
        let tilted = fit_texel(&stack, &factors_at(&dirs, glossy), lum, 1);
        assert!(tilted.3 < flat.3, "{} against {}", tilted.3, flat.3);
        let level = stereo_normal(&stack, &dirs, lum, 2).expect("a normal");
        assert!(angle(level, DVec3::Z) < 5.0, "{level}");
    }

    /// The refined fit of a Ward-rendered capture (a glossy texel tilted 15 degrees, a
    /// level glossy one, a tilted diffuse one, as a capture on disk): the closed form's
    /// start misses the glossy texel's roughness (0.15 is not on the grid) and normal, three
    /// nonlinear steps recover them, and fifty recover every texel; with the normal held,
    /// the normals stay the closed form's and the roughness moves toward the truth.
    #[test]
    fn refinement_moves_the_closed_form_start_to_the_ward_fit() {
        let configs = crate::capture::device::Device::preset("tac7-30")
            .unwrap()
            .configurations();
        let tilt = |deg: f64, az: f64| {
            let (t, a) = (deg.to_radians(), az.to_radians());
            DVec3::new(t.sin() * a.cos(), t.sin() * a.sin(), t.cos())
        };
        let truth: Vec<WardParams> = [
            (tilt(15.0, 200.0), 0.3, 0.15),
            (DVec3::Z, 0.2, 0.25),
            (tilt(20.0, 30.0), 0.0, 1.0),
        ]
        .iter()
        .map(|&(n, s, a)| WardParams {
            diffuse: [0.4, 0.3, 0.2],
            specular: s as f32,
            alpha: a as f32,
            normal: n.as_vec3().to_array(),
        })
        .collect();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cap");
        let mut writer =
            crate::capture::CaptureWriter::new(&path, 3, 1, crate::formats::Scalar::F32).unwrap();
        for (c, (kind, planes)) in configs.iter().zip(rendered(&configs, &truth)) {
            let channels = planes.len();
            let data = (0..truth.len())
                .flat_map(|t| planes.iter().map(move |p| p[t]))
                .collect();
            let img = crate::formats::image::Image {
                width: 3,
                height: 1,
                channels,
                data,
            };
            writer.add(kind, c.view, c.light, &img).unwrap();
        }
        writer.finish().unwrap();
        let capture = Capture::open(&path).unwrap();
        let texels = [0, 1, 2];
        let start = fit_linear_normals(&capture, &texels, 0).unwrap();
        let few = fit_refined(&capture, &texels, 0, 3, true).unwrap();
        let many = fit_refined(&capture, &texels, 0, 50, true).unwrap();
        let normal = |p: &WardParams| DVec3::from_array(p.normal.map(f64::from));
        let angle = |a: DVec3, b: DVec3| a.dot(b).clamp(-1.0, 1.0).acos().to_degrees();
        let miss = |fit: &WardFit, t: usize| angle(normal(&fit.texels[t]), normal(&truth[t]));
        // The closed form misses the glossy texel's roughness (not on its grid) and
        // normal; three steps recover them.
        assert!(miss(&start, 0) > 0.5, "{:?}", start.texels[0]);
        assert!(
            (start.texels[0].alpha - 0.15).abs() > 0.04,
            "{:?}",
            start.texels[0]
        );
        assert!(miss(&few, 0) < 0.1, "{:?}", few.texels[0]);
        assert!(
            (few.texels[0].alpha - 0.15).abs() < 0.001,
            "{:?}",
            few.texels[0]
        );
        assert!(
            (few.texels[0].specular - 0.3).abs() < 0.001,
            "{:?}",
            few.texels[0]
        );
        for (t, want) in truth.iter().enumerate() {
            let got = &many.texels[t];
            assert!(miss(&many, t) < 0.5, "texel {t}: {got:?}");
            assert!(many.rms[t] < 0.01, "texel {t}: rms {}", many.rms[t]);
            for k in 0..3 {
                let d = (got.diffuse[k] - want.diffuse[k]).abs();
                assert!(d < 0.01, "texel {t}: {got:?}");
            }
        }
        assert!(
            (many.texels[0].alpha - 0.15).abs() < 0.01,
            "{:?}",
            many.texels[0]
        );
        assert!(
            (many.texels[1].alpha - 0.25).abs() < 0.01,
            "{:?}",
            many.texels[1]
        );
        assert_eq!(many.model, FitModel::Ward);
        // With the normal held: the closed form's normals exactly, the roughness refined
        // toward the truth's as far as that normal allows.
        let held = fit_refined(&capture, &texels, 0, 3, false).unwrap();
        for t in 0..truth.len() {
            let (a, b) = (normal(&held.texels[t]), normal(&start.texels[t]));
            assert!(angle(a, b) < 0.05, "texel {t}: {a} against {b}");
        }
        assert!(
            (held.texels[0].alpha - 0.15).abs() < (start.texels[0].alpha - 0.15).abs(),
            "{:?} against {:?}",
            held.texels[0],
            start.texels[0]
        );
        // Both ways from one start: bit for bit the two separate fits.
        let (h, f) = fit_refined_pair(&capture, &texels, 0, 3, None, &mut Vec::new()).unwrap();
        assert_eq!(h, held);
        assert_eq!(f, few);
        // The free refinement from the held one: the same held fit, the free steps taken
        // from its result (bit for bit a refinement of it), and one step brings the
        // glossy texel's normal closer to the truth than the held normal is.
        let (h, f) = fit_refined_pair(&capture, &texels, 0, 3, Some(1), &mut Vec::new()).unwrap();
        assert_eq!(h, held);
        let stack = load_texels(&capture, &texels).unwrap();
        assert_eq!(
            f,
            refine_from(&capture, &stack, &texels, held.clone(), 1, true)
        );
        assert!(
            miss(&f, 0) < 0.5 * miss(&held, 0),
            "{} against {}",
            miss(&f, 0),
            miss(&held, 0)
        );
    }

    /// A tilt beyond the cap comes back at the cap, in the same azimuth.
    #[test]
    fn steep_normals_are_capped() {
        let configs = crate::capture::device::Device::preset("tac7-30")
            .unwrap()
            .configurations();
        let entries: Vec<_> = configs.iter().map(|c| c.entry("x.exr".into())).collect();
        let dirs = directions(&entries);
        // A pure linear field rho (n . l) with n tilted 70 degrees (negative values where
        // n . l < 0 kept, so the least-squares estimate is exact).
        let t = 70f64.to_radians();
        let n = DVec3::new(t.sin(), 0.0, t.cos());
        let images = dirs
            .iter()
            .zip(&configs)
            .map(|(&(_, l), c)| {
                let y = (0.5 * n.dot(l)) as f32;
                match c.kind {
                    Kind::Mono => (c.kind, vec![vec![y]]),
                    Kind::Rgb => (c.kind, vec![vec![y]; 3]),
                }
            })
            .collect();
        let stack = Stack { texels: 1, images };
        let got = stereo_normal(&stack, &dirs, luminance_weights(), 0).expect("a normal");
        let tilt = got.z.acos().to_degrees();
        assert!((tilt - MAX_TILT_DEG).abs() < 1e-6, "{got}");
        assert!(got.y.abs() < 1e-9 && got.x > 0.0, "{got}");
    }

    /// The field's window: alone, each texel keeps its own normal; over a radius of 1,
    /// the middle of tilts +20, 0 and -20 degrees (equal albedo) is `z` and an end is the
    /// bisector of itself and its neighbour, 10 degrees.
    #[test]
    fn the_normal_field_averages_over_the_window() {
        let configs = crate::capture::device::Device::preset("tac7-30")
            .unwrap()
            .configurations();
        let entries: Vec<_> = configs.iter().map(|c| c.entry("x.exr".into())).collect();
        let dirs = directions(&entries);
        let tilt = |deg: f64| {
            let t = deg.to_radians();
            DVec3::new(t.sin(), 0.0, t.cos())
        };
        let normals = [tilt(20.0), tilt(0.0), tilt(-20.0)];
        let images = dirs
            .iter()
            .zip(&configs)
            .map(|(&(_, l), c)| {
                let row: Vec<f32> = normals.iter().map(|n| (0.5 * n.dot(l)) as f32).collect();
                match c.kind {
                    Kind::Mono => (c.kind, vec![row]),
                    Kind::Rgb => (c.kind, vec![row.clone(), row.clone(), row]),
                }
            })
            .collect();
        let stack = Stack { texels: 3, images };
        let lum = luminance_weights();
        let angle = |a: DVec3, b: DVec3| a.dot(b).clamp(-1.0, 1.0).acos().to_degrees();
        let alone = normal_field(&stack, &dirs, lum, 3, 1, 0);
        for (got, want) in alone.iter().zip(&normals) {
            let got = got.expect("a normal");
            assert!(angle(got, *want) < 1e-3, "{got} against {want}");
        }
        let window = normal_field(&stack, &dirs, lum, 3, 1, 1);
        let middle = window[1].expect("a normal");
        assert!(angle(middle, DVec3::Z) < 1e-3, "{middle}");
        let end = window[0].expect("a normal");
        assert!(angle(end, tilt(10.0)) < 1e-3, "{end}");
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
