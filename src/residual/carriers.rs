//! The carriers of many texels at one view and light, in loops the compiler vectorizes:
//! the fit's parameters as columns (f64), and the model of [`super::carrier`] and
//! [`super::carrier_encoded`] with the branch-free [`crate::vmath`] `exp` and `ln` (AVX2
//! with fused multiply-adds where the CPU has them). The same operations but for `h.n`,
//! taken as `n.l + n.v`, and the exponential and logarithm (within 2 ulp of libm's), so
//! the values agree with the scalar ones to about 1e-15 relative (`tests` below).

use glam::DVec3;

use super::CARRIER_FLOOR;
use crate::color::{EPS, KB_U, KG_U, KG_V, KR_V, Y_MIN};
use crate::fit::WardParams;

/// A fit's texels as columns.
pub(crate) struct Carriers {
    n: [Vec<f64>; 3],
    /// `rho_d / pi` per channel.
    diffuse: [Vec<f64>; 3],
    /// The specular strength where it is positive, else 0.
    specular: Vec<f64>,
    /// `alpha^2`.
    a2: Vec<f64>,
    /// The carrier's floor at normal incidence, `CARRIER_FLOOR albedo / pi`.
    floor: Vec<f64>,
}

/// What [`Carriers::at`] writes in its first output: the encoded luminance
/// `ln(max(Y, Y_MIN) + EPS)`, or `max(Y, Y_MIN) + EPS` itself.
#[derive(Clone, Copy, PartialEq, Eq)]
pub(crate) enum Luminance {
    Log,
    Linear,
}

impl Carriers {
    /// The columns of `texels`.
    pub fn new<'a>(texels: impl ExactSizeIterator<Item = &'a WardParams>) -> Self {
        let len = texels.len();
        let mut c = Carriers {
            n: [0, 1, 2].map(|_| Vec::with_capacity(len)),
            diffuse: [0, 1, 2].map(|_| Vec::with_capacity(len)),
            specular: Vec::with_capacity(len),
            a2: Vec::with_capacity(len),
            floor: Vec::with_capacity(len),
        };
        for p in texels {
            for k in 0..3 {
                c.n[k].push(p.normal[k] as f64);
                c.diffuse[k].push(p.diffuse[k] as f64 / std::f64::consts::PI);
            }
            c.specular.push(if p.specular > 0.0 {
                p.specular as f64
            } else {
                0.0
            });
            let alpha = p.alpha as f64;
            c.a2.push(alpha * alpha);
            let mean = p.diffuse.iter().map(|&d| d as f64).sum::<f64>() / 3.0;
            let albedo = if mean > 0.0 { mean } else { 1.0 };
            c.floor.push(CARRIER_FLOOR * albedo / std::f64::consts::PI);
        }
        c
    }

    /// Number of texels.
    pub fn len(&self) -> usize {
        self.a2.len()
    }

    /// The carriers of texels `t0..t0 + out[0].len()` at unit view `v` and light `l` in
    /// color model 11 (below the color model's floor: its clamp, as
    /// [`super::carrier_encoded`]), the first channel as `luminance` says.
    pub fn at(&self, t0: usize, v: DVec3, l: DVec3, luminance: Luminance, out: [&mut [f64]; 3]) {
        #[cfg(target_arch = "x86_64")]
        if crate::vmath::avx2_fma() {
            // SAFETY: the CPU has AVX2 and FMA (checked just above).
            unsafe { at_wide(self, t0, [v, l], luminance, out) };
            return;
        }
        at_slice::<false>(self, t0, [v, l], luminance, out);
    }
}

/// [`at_slice`] compiled for AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn at_wide(c: &Carriers, t0: usize, vl: [DVec3; 2], luminance: Luminance, out: [&mut [f64]; 3]) {
    at_slice::<true>(c, t0, vl, luminance, out)
}

/// The body of [`Carriers::at`].
#[inline(always)]
fn at_slice<const FMA: bool>(
    c: &Carriers,
    t0: usize,
    [v, l]: [DVec3; 2],
    luminance: Luminance,
    out: [&mut [f64]; 3],
) {
    let [o0, o1, o2] = out;
    let n = o0.len();
    let (o1, o2) = (&mut o1[..n], &mut o2[..n]);
    let r = t0..t0 + n;
    let (nx, ny, nz) = (&c.n[0][r.clone()], &c.n[1][r.clone()], &c.n[2][r.clone()]);
    let (d0, d1, d2) = (
        &c.diffuse[0][r.clone()],
        &c.diffuse[1][r.clone()],
        &c.diffuse[2][r.clone()],
    );
    let (spec, a2, floor) = (&c.specular[r.clone()], &c.a2[r.clone()], &c.floor[r]);
    let hh = (l + v).length_squared();
    let lz = l.z.max(0.0);
    // The luminance row of `color::rgb_to_yuv`.
    let (ka, kc) = (KG_U / KB_U, KG_V / KR_V);
    let ks = 1.0 + ka + kc;
    let log = luminance == Luminance::Log;
    for t in 0..n {
        let nl = nx[t] * l.x + ny[t] * l.y + nz[t] * l.z;
        let nv = nx[t] * v.x + ny[t] * v.y + nz[t] * v.z;
        let hn = nl + nv;
        let hn2 = hn * hn;
        let tan2 = (hh - hn2).max(0.0) / hn2;
        let e = crate::vmath::exp_with::<FMA>(-tan2 / a2[t]);
        let lobe = hh / (std::f64::consts::PI * a2[t] * (hn2 * hn2)) * e;
        let s = if nl > 0.0 && nv > 0.0 {
            spec[t] * lobe
        } else {
            0.0
        };
        let lit = nl.max(0.0);
        let f = floor[t] * lz;
        let (rr, gg, bb) = (
            (d0[t] + s) * lit + f,
            (d1[t] + s) * lit + f,
            (d2[t] + s) * lit + f,
        );
        let y = (gg + ka * bb + kc * rr) / ks;
        let ok = y > Y_MIN && y <= f64::MAX;
        let ye = if ok { y + EPS } else { Y_MIN + EPS };
        o0[t] = if log {
            crate::vmath::ln_with::<FMA>(ye)
        } else {
            ye
        };
        let inv = 1.0 / y;
        o1[t] = if ok {
            ((bb - y) / KB_U - EPS) * inv
        } else {
            0.0
        };
        o2[t] = if ok {
            ((rr - y) / KR_V - EPS) * inv
        } else {
            0.0
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Texels of every kind (lit and unlit lobes, a tilted normal, no lobe, black, a
    /// negative strength) at directions above and below their horizons: the columns give
    /// the scalar carrier, encoded and linear, at every length (vector tails included).
    #[test]
    fn columns_give_the_scalar_carrier() {
        let texels = [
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
                normal: [0.3, -0.2, 0.932_737_9],
            },
            WardParams {
                diffuse: [0.6, 0.6, 0.5],
                specular: 0.0,
                alpha: 1.0,
                normal: [0.0, 0.0, 1.0],
            },
            WardParams::EMPTY,
            WardParams {
                diffuse: [0.2, 0.0, 0.3],
                specular: -0.1,
                alpha: 0.05,
                normal: [-0.5, 0.1, 0.860_232_5],
            },
        ];
        let all: Vec<WardParams> = (0..23).map(|i| texels[i % texels.len()]).collect();
        let columns = Carriers::new(all.iter());
        assert_eq!(columns.len(), all.len());
        let dir = |t: f64, p: f64| {
            let (t, p) = (t.to_radians(), p.to_radians());
            DVec3::new(t.sin() * p.cos(), t.sin() * p.sin(), t.cos())
        };
        for (v, l) in [
            (dir(0.0, 0.0), dir(0.0, 0.0)),
            (dir(30.0, 0.0), dir(30.0, 180.0)),
            (dir(60.0, 45.0), dir(20.0, 200.0)),
            (dir(75.0, 90.0), dir(80.0, 10.0)),
            (dir(10.0, 0.0), dir(95.0, 0.0)),
        ] {
            for t0 in [0, 3] {
                for len in [1, 4, 5, 20] {
                    let mut out = [
                        vec![f64::NAN; len],
                        vec![f64::NAN; len],
                        vec![f64::NAN; len],
                    ];
                    let [a, b, c] = &mut out;
                    columns.at(t0, v, l, Luminance::Log, [a, b, c]);
                    let mut lin = [
                        vec![f64::NAN; len],
                        vec![f64::NAN; len],
                        vec![f64::NAN; len],
                    ];
                    let [a, b, c] = &mut lin;
                    columns.at(t0, v, l, Luminance::Linear, [a, b, c]);
                    for i in 0..len {
                        let want = super::super::carrier_encoded(&all[t0 + i], v, l);
                        for ch in 0..3 {
                            let got = out[ch][i];
                            assert!(
                                (got - want[ch]).abs() <= 1e-12 * (1.0 + want[ch].abs()),
                                "texel {} channel {ch}: {got} vs {}",
                                t0 + i,
                                want[ch]
                            );
                        }
                        let y = want[0].exp();
                        assert!((lin[0][i] - y).abs() <= 1e-12 * y);
                        assert_eq!(lin[1][i], out[1][i]);
                        assert_eq!(lin[2][i], out[2][i]);
                    }
                }
            }
        }
    }
}
