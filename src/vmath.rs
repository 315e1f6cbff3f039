//! Branch-free f64 `exp` and `ln` for loops that the compiler vectorizes, and the
//! run-time switch that compiles such a loop for AVX2 + FMA where the CPU has them.
//!
//! libm's `exp` and `log` are calls with branches, so a loop over a slice that uses them
//! runs one element at a time. These are polynomials on a reduced argument with the
//! exponent handled by bit operations, accurate to a few units in the last place
//! (`tests` below), for the renderer's inner loops ([`crate::synth`]) and the Ward fit's
//! ([`crate::fit`]: `exp_in_place` and `ln_in_place` over a texel's images and samples).

/// `2^52 + 2^51`: adding it to a number of magnitude below `2^51` rounds that number to
/// the nearest integer, which then sits in the low bits of the sum's representation.
const SHIFT: f64 = 6_755_399_441_055_744.0;

/// `ln 2 = LN2_HI + LN2_LO` (fdlibm's split): `LN2_HI` has its low 32 bits zero, so
/// `k LN2_HI` is exact for the exponents `k` here.
const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
/// See [`LN2_HI`].
const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);

/// `e^x`, within 2 ulp for `x` in `[-708, 709]` (below: the value at -708, about
/// 3.3e-308; above: the value at 709; NaN: the value at -708).
///
/// `x = k ln 2 + r` with `|r| <= ln 2 / 2` (Cody-Waite, `ln 2` in two parts), `e^r` from
/// its Taylor polynomial of degree 13 (remainder below `1e-17` relative), and `2^k` built
/// from its exponent bits.
#[inline(always)]
pub fn exp(x: f64) -> f64 {
    exp_with::<false>(x)
}

/// `a * b + c`, as one fused operation when `FMA` (for callers compiled with the FMA
/// feature; elsewhere `mul_add` is a slow library call).
#[inline(always)]
fn madd<const FMA: bool>(a: f64, b: f64, c: f64) -> f64 {
    if FMA {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

/// [`exp`], with fused multiply-adds when `FMA` (same bound).
#[inline(always)]
pub(crate) fn exp_with<const FMA: bool>(x: f64) -> f64 {
    const LOG2E: f64 = std::f64::consts::LOG2_E;
    // Not clamp: f64::max returns the other operand for NaN, and this must not branch.
    #[allow(clippy::manual_clamp)]
    let x = x.max(-708.0).min(709.0);
    let t = madd::<FMA>(x, LOG2E, SHIFT);
    let k = t - SHIFT;
    let r = madd::<FMA>(-k, LN2_LO, madd::<FMA>(-k, LN2_HI, x));
    // 1/i!, i = 13 down to 0.
    const C: [f64; 14] = [
        1.0 / 6_227_020_800.0,
        1.0 / 479_001_600.0,
        1.0 / 39_916_800.0,
        1.0 / 3_628_800.0,
        1.0 / 362_880.0,
        1.0 / 40_320.0,
        1.0 / 5_040.0,
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ];
    let mut p = C[0];
    for c in &C[1..] {
        p = madd::<FMA>(p, r, *c);
    }
    // k as a two's complement integer in the low bits of t; 2^k from its biased exponent.
    let ki = t.to_bits().wrapping_sub(SHIFT.to_bits());
    let scale = f64::from_bits(ki.wrapping_add(1023) << 52);
    p * scale
}

/// `ln x` for positive, finite, normal `x` (anything else gives an unspecified value),
/// within 2 ulp: `x = m 2^e` with `m` in `[sqrt(1/2), sqrt(2))`, and `ln m` by the fdlibm
/// method (`e_log.c`, Sun Microsystems 1993: `s = (m - 1) / (m + 1)`, a polynomial of
/// degree 14 in `s`).
#[inline(always)]
pub fn ln(x: f64) -> f64 {
    ln_with::<false>(x)
}

/// [`ln`], with fused multiply-adds when `FMA` (same bound).
#[inline(always)]
pub(crate) fn ln_with<const FMA: bool>(x: f64) -> f64 {
    // As printed in e_log.c (more digits than an f64 holds).
    #[allow(clippy::excessive_precision)]
    const LG: [f64; 7] = [
        6.666_666_666_666_735_130e-1,
        3.999_999_999_940_941_908e-1,
        2.857_142_874_366_239_149e-1,
        2.222_219_843_214_978_396e-1,
        1.818_357_216_161_805_012e-1,
        1.531_383_769_920_937_332e-1,
        1.479_819_860_511_658_591e-1,
    ];
    let bits = x.to_bits();
    // The biased exponent as an f64, exactly, without an integer conversion.
    let biased = f64::from_bits(0x4330_0000_0000_0000 | (bits >> 52)) - 4_503_599_627_370_496.0;
    let m = f64::from_bits((bits & 0x000f_ffff_ffff_ffff) | 0x3ff0_0000_0000_0000);
    let big = m > std::f64::consts::SQRT_2;
    let m = if big { m * 0.5 } else { m };
    let e = biased - 1023.0 + if big { 1.0 } else { 0.0 };
    let f = m - 1.0;
    let s = f / (2.0 + f);
    let z = s * s;
    let w = z * z;
    let t1 = w * madd::<FMA>(w, madd::<FMA>(w, LG[5], LG[3]), LG[1]);
    let t2 = z * madd::<FMA>(
        w,
        madd::<FMA>(w, madd::<FMA>(w, LG[6], LG[4]), LG[2]),
        LG[0],
    );
    let r = t2 + t1;
    let hfsq = 0.5 * f * f;
    e * LN2_HI - ((hfsq - (s * (hfsq + r) + e * LN2_LO)) - f)
}

/// `x = e^x` for every element: [`exp`] over the slice, in a loop the compiler
/// vectorizes (AVX2 with fused multiply-adds where the CPU has them, `exp_with::<true>`;
/// elsewhere [`exp`]: the two differ in the last bits, each within 2 ulp).
pub(crate) fn exp_in_place(xs: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA (checked just above).
        unsafe { exp_wide(xs) };
        return;
    }
    xs.iter_mut().for_each(|x| *x = exp(*x));
}

/// `x = ln x` for every element (positive, finite, normal values; [`ln`]), vectorized as
/// [`exp_in_place`] is.
pub(crate) fn ln_in_place(xs: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA (checked just above).
        unsafe { ln_wide(xs) };
        return;
    }
    xs.iter_mut().for_each(|x| *x = ln(*x));
}

/// [`exp_in_place`] compiled for AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn exp_wide(xs: &mut [f64]) {
    xs.iter_mut().for_each(|x| *x = exp_with::<true>(*x));
}

/// [`ln_in_place`] compiled for AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn ln_wide(xs: &mut [f64]) {
    xs.iter_mut().for_each(|x| *x = ln_with::<true>(*x));
}

/// Whether the CPU has AVX2 and FMA, for functions compiled with
/// `#[target_feature(enable = "avx2,fma")]` around an `#[inline(always)]` body (std caches
/// the detection: a load and a test).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub(crate) fn avx2_fma() -> bool {
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ulps(a: f64, b: f64) -> f64 {
        ((a - b) / b).abs() / f64::EPSILON
    }

    #[test]
    fn exp_is_within_two_ulp_over_its_range() {
        exp_bound(exp);
        exp_bound(exp_with::<true>);
    }

    #[test]
    fn ln_is_within_two_ulp_over_normal_numbers() {
        ln_bound(ln);
        ln_bound(ln_with::<true>);
    }

    #[test]
    fn the_slice_forms_give_the_element_forms() {
        // Odd lengths (a vector loop's tail) and the element form the CPU's path takes.
        #[cfg(target_arch = "x86_64")]
        let wide = avx2_fma();
        #[cfg(not(target_arch = "x86_64"))]
        let wide = false;
        for n in [0, 1, 3, 4, 5, 17] {
            let xs: Vec<f64> = (0..n).map(|i| -20.0 + 3.1 * i as f64).collect();
            let mut e = xs.clone();
            exp_in_place(&mut e);
            let mut l: Vec<f64> = xs.iter().map(|x| x.abs() + 0.1).collect();
            let ys = l.clone();
            ln_in_place(&mut l);
            for i in 0..n {
                let (ex, lx) = if wide {
                    (exp_with::<true>(xs[i]), ln_with::<true>(ys[i]))
                } else {
                    (exp(xs[i]), ln(ys[i]))
                };
                assert_eq!(e[i].to_bits(), ex.to_bits(), "exp({})", xs[i]);
                assert_eq!(l[i].to_bits(), lx.to_bits(), "ln({})", ys[i]);
                assert!(ulps(e[i], xs[i].exp()) <= 2.0);
                assert!(
                    (l[i] - ys[i].ln()).abs() <= 2.0 * f64::EPSILON * ys[i].ln().abs().max(1.0)
                );
            }
        }
    }

    fn exp_bound(exp: fn(f64) -> f64) {
        let mut worst: f64 = 0.0;
        for i in 0..=200_000 {
            let x = -708.0 + 1417.0 * i as f64 / 200_000.0;
            worst = worst.max(ulps(exp(x), x.exp()));
        }
        // Near zero, where the polynomial does all the work.
        for i in -1000..=1000 {
            let x = i as f64 * 1e-3;
            worst = worst.max(ulps(exp(x), x.exp()));
        }
        assert!(worst <= 2.0, "{worst} ulp");
        assert_eq!(exp(0.0), 1.0);
        assert!(exp(-1e300) > 0.0 && exp(-1e300) < 1e-307);
        assert!(exp(f64::NAN) < 1e-307);
        assert!(exp(1e300).is_finite());
    }

    fn ln_bound(ln: fn(f64) -> f64) {
        let mut worst: f64 = 0.0;
        let mut x = f64::MIN_POSITIVE;
        while x < 1e300 {
            for f in [
                1.0,
                1.000_001,
                1.1,
                std::f64::consts::SQRT_2 * (1.0 - 1e-9),
                std::f64::consts::SQRT_2 * (1.0 + 1e-9),
                1.7,
                1.999_999,
            ] {
                let y = x * f;
                let exact = y.ln();
                let err = if exact.abs() < 1.0 {
                    (ln(y) - exact).abs() / f64::EPSILON
                } else {
                    ulps(ln(y), exact)
                };
                worst = worst.max(err);
            }
            x *= 3.7;
        }
        for i in 1..=100_000 {
            let y = 0.5 + i as f64 * 1e-5;
            worst = worst.max((ln(y) - y.ln()).abs() / f64::EPSILON);
        }
        assert!(worst <= 2.0, "{worst}");
        assert_eq!(ln(1.0), 0.0);
    }
}
