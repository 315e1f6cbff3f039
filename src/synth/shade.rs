//! The inner loops of the synthetic materials' shading: a light against the horizon
//! maps (self-shadowing), the per-view and per-light terms, and the per-texel shading
//! of a row slice in color model 11 (with an FMA variant where the CPU has it).

use super::material::*;
use glam::DVec3;

/// A light against the horizon maps: its elevation and its azimuth's two nearest bins.
pub(super) struct LightHorizon {
    /// Tangent of the elevation; infinite at the zenith (or for a flat material: never
    /// shadowed).
    pub(super) tan_elev: f64,
    pub(super) a0: usize,
    pub(super) a1: usize,
    pub(super) fa: f64,
}

impl LightHorizon {
    pub(super) fn new(light: DVec3, flat: bool) -> Self {
        let l_xy = (light.x * light.x + light.y * light.y).sqrt();
        let tan_elev = if l_xy > 1e-12 && !flat {
            light.z / l_xy
        } else {
            f64::INFINITY
        };
        let az = light.y.atan2(light.x).rem_euclid(std::f64::consts::TAU) / std::f64::consts::TAU
            * HORIZON_AZIMUTHS as f64;
        let (a0, fa) = (az.floor() as usize % HORIZON_AZIMUTHS, az.fract());
        Self {
            tan_elev,
            a0,
            a1: (a0 + 1) % HORIZON_AZIMUTHS,
            fa,
        }
    }

    /// 0 shadowed, 1 lit, soft over about 3 degrees of elevation: the tan of the angle
    /// between the light's elevation and the horizon's, which is the angle for small ones.
    pub(super) fn visibility(&self, hor: &[f32; HORIZON_AZIMUTHS]) -> f64 {
        if self.tan_elev.is_infinite() {
            return 1.0;
        }
        let horizon = hor[self.a0] as f64 * (1.0 - self.fa) + hor[self.a1] as f64 * self.fa;
        let d = (self.tan_elev - horizon) / (1.0 + self.tan_elev * horizon);
        ((d / 0.05) * 0.5 + 0.5).clamp(0.0, 1.0)
    }
}

/// The light-independent shading terms of one view, structure of arrays.
pub(super) struct ViewTerms {
    /// The normal's components.
    pub(super) n: [Vec<f64>; 3],
    /// The normal times the view.
    pub(super) nv: Vec<f64>,
    /// Y, U and V of the diffuse albedo over pi.
    pub(super) diffuse: [Vec<f64>; 3],
    /// Y, U and V of the inter-reflection per unit light cosine (0 for a flat material).
    pub(super) ir: [Vec<f64>; 3],
    /// Specular strength over `pi alpha^2`.
    pub(super) spec: Vec<f64>,
    /// `-1 / alpha^2`.
    pub(super) neg_inv_a2: Vec<f64>,
    /// Horizon tangents, azimuth-major: `horizon[a][t]`.
    pub(super) horizon: Vec<Vec<f32>>,
}

impl ViewTerms {
    pub(super) fn new(
        view: DVec3,
        samples: &[(TexelMaps, [f32; HORIZON_AZIMUTHS])],
        k_ir: f64,
        flat: bool,
    ) -> Self {
        let col =
            |f: &dyn Fn(&TexelMaps) -> f64| samples.iter().map(|(m, _)| f(m)).collect::<Vec<f64>>();
        let yuv = |f: &dyn Fn(&TexelMaps) -> [f64; 3]| {
            let v: Vec<[f64; 3]> = samples
                .iter()
                .map(|(m, _)| crate::color::rgb_to_yuv(f(m)))
                .collect();
            [0, 1, 2].map(|c| v.iter().map(|x| x[c]).collect::<Vec<f64>>())
        };
        Self {
            n: [
                col(&|m| m.normal.x),
                col(&|m| m.normal.y),
                col(&|m| m.normal.z),
            ],
            nv: col(&|m| m.normal.dot(view)),
            diffuse: yuv(&|m| m.albedo.map(|a| a / std::f64::consts::PI)),
            ir: yuv(&|m| {
                if flat {
                    [0.0; 3]
                } else {
                    m.albedo.map(|a| k_ir * a * a * m.occlusion)
                }
            }),
            spec: col(&|m| m.specular / (std::f64::consts::PI * m.alpha * m.alpha)),
            neg_inv_a2: col(&|m| -1.0 / (m.alpha * m.alpha)),
            horizon: (0..HORIZON_AZIMUTHS)
                .map(|a| samples.iter().map(|(_, h)| h[a]).collect())
                .collect(),
        }
    }
}

/// Per light: the values [`shade_encoded_slice`] needs.
pub(super) struct LightTerms {
    pub(super) l: DVec3,
    /// `|l + v|^2`.
    pub(super) hh: f64,
    /// The light's cosine with the sample plane, at least 0.
    pub(super) lz: f64,
    pub(super) floor: f64,
    pub(super) horizon: LightHorizon,
}

/// [`shade_encoded_slice`] compiled for AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(super) fn shade_encoded_wide(
    terms: &ViewTerms,
    t0: usize,
    lt: &LightTerms,
    out: [&mut [f64]; 3],
) {
    shade_encoded_slice::<true>(terms, t0, lt, out)
}

/// The body of `Material::shade_encoded`: [`Material::shade`]'s model rewritten in the
/// (Y, U, V) basis, which is linear, so the gray terms (specular, floor) only touch Y.
#[inline(always)]
pub(super) fn shade_encoded_slice<const FMA: bool>(
    terms: &ViewTerms,
    t0: usize,
    lt: &LightTerms,
    out: [&mut [f64]; 3],
) {
    let [o0, o1, o2] = out;
    let n = o0.len();
    let r = t0..t0 + n;
    let (nx, ny, nz) = (
        &terms.n[0][r.clone()],
        &terms.n[1][r.clone()],
        &terms.n[2][r.clone()],
    );
    let nv = &terms.nv[r.clone()];
    let (dy, du, dv) = (
        &terms.diffuse[0][r.clone()],
        &terms.diffuse[1][r.clone()],
        &terms.diffuse[2][r.clone()],
    );
    let (iy, iu, iv) = (
        &terms.ir[0][r.clone()],
        &terms.ir[1][r.clone()],
        &terms.ir[2][r.clone()],
    );
    let spec = &terms.spec[r.clone()];
    let nia2 = &terms.neg_inv_a2[r.clone()];
    let lh = &lt.horizon;
    let (h0, h1) = (&terms.horizon[lh.a0][r.clone()], &terms.horizon[lh.a1][r]);
    let (o1, o2) = (&mut o1[..n], &mut o2[..n]);
    let (l, hh, lz, floor) = (lt.l, lt.hh, lt.lz, lt.floor);
    let (tan_e, fa, open) = (lh.tan_elev, lh.fa, lh.tan_elev.is_infinite());
    const Y_MIN: f64 = crate::color::Y_MIN;
    const EPS: f64 = crate::color::EPS;
    for t in 0..n {
        let nl = nx[t] * l.x + ny[t] * l.y + nz[t] * l.z;
        let lit = nl > 0.0 && nv[t] > 0.0;
        let hn = nl + nv[t];
        let hn2 = hn * hn;
        let inv = 1.0 / hn2;
        let tan2 = (hh - hn2).max(0.0) * inv;
        let e = crate::vmath::exp_with::<FMA>(tan2 * nia2[t]);
        let s = if lit {
            spec[t] * hh * inv * inv * e
        } else {
            0.0
        };
        let vis = if open {
            1.0
        } else {
            let hz = h0[t] as f64 * (1.0 - fa) + h1[t] as f64 * fa;
            let d = (tan_e - hz) / (1.0 + tan_e * hz);
            ((d / 0.05) * 0.5 + 0.5).clamp(0.0, 1.0)
        };
        let direct = vis * nl.max(0.0);
        let y = (dy[t] + s) * direct + iy[t] * lz + floor;
        let u = du[t] * direct + iu[t] * lz;
        let v = dv[t] * direct + iv[t] * lz;
        let ok = y > Y_MIN;
        o0[t] = crate::vmath::ln_with::<FMA>(if ok { y + EPS } else { Y_MIN + EPS });
        let inv_y = 1.0 / y;
        o1[t] = if ok { (u - EPS) * inv_y } else { 0.0 };
        o2[t] = if ok { (v - EPS) * inv_y } else { 0.0 };
    }
}
