//! Color model 11: linear RGB <-> (log Y, U/Y, V/Y).
//!
//! The decoding is fixed by the public UBO2014 readers (`docs/color-model.md#decoding`):
//!
//! ```text
//! Y = exp(c0) - EPS,  U = c1 * Y + EPS,  V = c2 * Y + EPS       (EPS = 1e-5)
//! R = Y + 1.13983 V,  G = Y - 0.39465 U - 0.5806 V,  B = Y + 2.03211 U
//! ```
//!
//! [`encode`] is its exact inverse (the YUV matrix is inverted exactly, not replaced by
//! the BT.601 rounding), so `decode(encode(rgb)) == rgb` up to rounding for every RGB whose
//! luminance is above [`Y_MIN`].
//!
//! One policy for the values the logarithm cannot take (`docs/color-model.md#dark-pixels`),
//! the same in compression ([`encode`]), in the CPU reconstruction
//! (`solve::encoded`) and in the GPU gather (`shaders/gather.wgsl`):
//! - `Y <= Y_MIN` (black, or negative from noise): luminance is clamped to `Y_MIN` and the
//!   chroma channels are set to 0, which decodes to a near-black pixel (`Y_MIN`,
//!   `U = V = EPS`). Such a sample is a valid measurement of "dark", not a missing one.
//! - Non-finite input (NaN, inf): [`encode`] returns `None`; the caller decides (captures
//!   reject an unmasked one with an error naming the file; masked pixels arrive as NaN and
//!   the reconstruction treats them as missing samples).

/// The dynamic-range epsilon the readers hard-code.
pub const EPS: f64 = 1e-5;

/// Smallest luminance encoded; darker values are clamped to it.
pub const Y_MIN: f64 = 1e-6;

/// The color model number of this transform in DFMF files.
pub(crate) const COLOR_MODEL_LOG_YUV: u32 = 11;

/// The readers' YUV -> RGB coefficients: `R = Y + KR_V V`, `G = Y - KG_U U - KG_V V`,
/// `B = Y + KB_U U` (also substituted into `shaders/gather.wgsl`).
pub(crate) const KR_V: f64 = 1.13983;
/// See [`KR_V`].
pub(crate) const KG_U: f64 = 0.39465;
/// See [`KR_V`].
pub(crate) const KG_V: f64 = 0.5806;
/// See [`KR_V`].
pub(crate) const KB_U: f64 = 2.03211;

/// Linear RGB -> linear (Y, U, V), the exact inverse of the readers' YUV -> RGB matrix.
pub fn rgb_to_yuv([r, g, b]: [f64; 3]) -> [f64; 3] {
    // From B = Y + kb U and R = Y + kr V: U = (B - Y)/kb, V = (R - Y)/kr; substituting in
    // G = Y - kgu U - kgv V gives Y (1 + a + c) = G + a B + c R with a = kgu/kb, c = kgv/kr.
    let a = KG_U / KB_U;
    let c = KG_V / KR_V;
    let y = (g + a * b + c * r) / (1.0 + a + c);
    [y, (b - y) / KB_U, (r - y) / KR_V]
}

/// Linear (Y, U, V) -> linear RGB, the readers' matrix.
pub(crate) fn yuv_to_rgb([y, u, v]: [f64; 3]) -> [f64; 3] {
    [y + KR_V * v, y - KG_U * u - KG_V * v, y + KB_U * u]
}

/// Encodes linear RGB into the three channels of color model 11; `None` for non-finite
/// input.
pub fn encode(rgb: [f64; 3]) -> Option<[f64; 3]> {
    if !rgb.iter().all(|x| x.is_finite()) {
        return None;
    }
    let [y, u, v] = rgb_to_yuv(rgb);
    if y <= Y_MIN {
        return Some([(Y_MIN + EPS).ln(), 0.0, 0.0]);
    }
    Some([(y + EPS).ln(), (u - EPS) / y, (v - EPS) / y])
}

/// Encodes a luminance-only measurement: channel 0 of color model 11 (`log(Y + EPS)`),
/// with the same policy as [`encode`].
pub(crate) fn encode_luminance(y: f64) -> Option<f64> {
    if !y.is_finite() {
        return None;
    }
    Some((y.max(Y_MIN) + EPS).ln())
}

/// Luminance of linear RGB in f32, as the GPU gather computes it (`shaders/gather.wgsl`):
/// the first row of [`rgb_to_yuv`].
#[inline(always)]
pub(crate) fn luminance_f32(r: f32, g: f32, b: f32) -> f32 {
    let a = (KG_U / KB_U) as f32;
    let c = (KG_V / KR_V) as f32;
    (g + a * b + c * r) / (1.0 + a + c)
}

/// The natural logarithm in f32 for positive, finite, normal `x` (anything else gives an
/// unspecified value), without a call into libm and without branches, so a loop over a
/// slice vectorizes: `x = m 2^e` with `m` in `[sqrt(1/2), sqrt(2))`, and `ln m` from the
/// Cephes `logf` polynomial in `m - 1` (S. L. Moshier, Cephes Math Library, `logf.c`).
/// Within 2.5e-7 of the exact value (relative, or absolute below 1; `tests` below).
#[inline(always)]
pub(crate) fn ln_f32(x: f32) -> f32 {
    let bits = x.to_bits();
    let mut e = ((bits >> 23) & 0xff) as i32 - 126;
    // The mantissa scaled into [0.5, 1).
    let m = f32::from_bits((bits & 0x807f_ffff) | 0x3f00_0000);
    let small = m < std::f32::consts::FRAC_1_SQRT_2;
    e -= small as i32;
    let m = if small { m + m } else { m } - 1.0;
    let z = m * m;
    let mut y = 7.037_683_6e-2_f32;
    for c in [
        -1.151_461e-1,
        1.167_699_9e-1,
        -1.242_014_1e-1,
        1.424_932_3e-1,
        -1.666_805_8e-1,
        2.000_071_4e-1,
        -2.499_999_4e-1,
        3.333_333e-1,
    ] {
        y = y * m + c;
    }
    let ef = e as f32;
    let y = y * m * z - 2.121_944_4e-4 * ef - 0.5 * z;
    m + y + 0.693_359_4 * ef
}

/// Decodes the three channels of color model 11 into linear RGB, exactly as the readers
/// do (before their clamp to `[0, 1]`).
pub fn decode([c0, c1, c2]: [f64; 3]) -> [f64; 3] {
    let y = c0.exp() - EPS;
    let u = c1 * y + EPS;
    let v = c2 * y + EPS;
    yuv_to_rgb([y, u, v])
}

/// Decodes in f32 arithmetic, as the C++ reader does.
pub(crate) fn decode_f32([c0, c1, c2]: [f32; 3]) -> [f32; 3] {
    let eps = EPS as f32;
    let y = c0.exp() - eps;
    let u = c1 * y + eps;
    let v = c2 * y + eps;
    [
        y + KR_V as f32 * v,
        y - KG_U as f32 * u - KG_V as f32 * v,
        y + KB_U as f32 * u,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ln_f32_is_within_its_bound_of_the_exact_logarithm() {
        let mut s = 7u64;
        let mut worst = 0f64;
        // Every binade the encoding meets (Y_MIN + EPS up to 1e6), and the extremes.
        let mut xs = vec![f32::MIN_POSITIVE, 1.0, 2.0, 0.5, f32::MAX, 1.1e-5];
        for _ in 0..200_000 {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let u = (s >> 11) as f64 / (1u64 << 53) as f64;
            xs.push(10f64.powf(-6.0 + 12.0 * u) as f32);
        }
        for x in xs {
            let exact = (x as f64).ln();
            let err = (ln_f32(x) as f64 - exact).abs() / exact.abs().max(1.0);
            worst = worst.max(err);
            assert!(err <= 2.5e-7, "ln_f32({x}) = {} vs {exact}", ln_f32(x));
        }
        assert!(worst > 0.0);
    }

    #[test]
    fn f32_luminance_is_the_yuv_matrix_row() {
        for rgb in [[0.2f32, 0.5, 0.9], [1.0, 1.0, 1.0], [3.0, 0.01, 0.4]] {
            let y = rgb_to_yuv(rgb.map(|x| x as f64))[0];
            let y32 = luminance_f32(rgb[0], rgb[1], rgb[2]) as f64;
            assert!((y32 - y).abs() <= 1e-6 * y, "{y32} vs {y}");
        }
    }

    #[test]
    fn yuv_matrix_round_trip() {
        for rgb in [[0.2, 0.5, 0.9], [1.0, 1.0, 1.0], [3.0, 0.01, 0.4]] {
            let back = yuv_to_rgb(rgb_to_yuv(rgb));
            for k in 0..3 {
                assert!((back[k] - rgb[k]).abs() < 1e-14, "{back:?} {rgb:?}");
            }
        }
    }

    #[test]
    fn encode_is_exact_inverse_of_decode() {
        let mut s = 1u64;
        for _ in 0..1000 {
            let mut rgb = [0.0; 3];
            for c in &mut rgb {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                *c = 1e-3 + 5.0 * ((s >> 11) as f64 / (1u64 << 53) as f64);
            }
            let back = decode(encode(rgb).unwrap());
            for k in 0..3 {
                assert!(
                    (back[k] - rgb[k]).abs() <= 1e-12 * rgb[k].max(1.0),
                    "{back:?} {rgb:?}"
                );
            }
        }
    }

    #[test]
    fn gray_has_zero_chroma_offset_only() {
        let [y, u, v] = rgb_to_yuv([0.5, 0.5, 0.5]);
        assert!((y - 0.5).abs() < 1e-15 && u.abs() < 1e-15 && v.abs() < 1e-15);
    }

    #[test]
    fn policy_for_dark_and_non_finite() {
        let c = encode([0.0, 0.0, 0.0]).unwrap();
        assert_eq!(c, [(Y_MIN + EPS).ln(), 0.0, 0.0]);
        let rgb = decode(c);
        assert!(rgb.iter().all(|x| x.abs() < 1e-4));
        assert!(encode([-1.0, -1.0, -1.0]).is_some());
        assert!(encode([f64::NAN, 0.0, 0.0]).is_none());
        assert!(encode([f64::INFINITY, 0.0, 0.0]).is_none());
        assert_eq!(encode_luminance(-2.0), Some((Y_MIN + EPS).ln()));
        assert_eq!(encode_luminance(f64::NAN), None);
    }
}
