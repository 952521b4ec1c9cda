//! gemmlowp's fixed-point transcendental functions on i32, as TFLite's reference kernels use them
//! (softmax, logistic, tanh). A value with `I` integer bits is `raw / 2^(31 − I)`; products are
//! [`srdhm`](crate::fixed::saturating_rounding_doubling_high_mul), so integer bits add.
//!
//! Written from the definitions (Taylor expansion of exp around −1/8 on [−1/4, 0), a barrel
//! shifter of exp(−2^k) constants for the rest, Newton–Raphson for 1/(1 + x)); the constants are
//! the Q0.31 roundings of the named reals, checked in the tests.

use crate::fixed::{rounding_divide_by_pot, saturating_rounding_doubling_high_mul as mul};

/// `x · 2^e` with rounding (e < 0) or saturation (e > 0), gemmlowp's
/// `SaturatingRoundingMultiplyByPOT`.
#[inline]
pub fn saturating_rounding_multiply_by_pot(x: i32, e: i32) -> i32 {
    if e <= 0 {
        rounding_divide_by_pot(x, -e)
    } else {
        let threshold = (1i64 << (31 - e)) - 1;
        if (x as i64) > threshold {
            i32::MAX
        } else if (x as i64) < -threshold - 1 {
            i32::MIN
        } else {
            x << e
        }
    }
}

/// Changes the integer bits of a fixed-point value from `src` to `dst` (gemmlowp `Rescale`).
#[inline]
pub fn rescale(x: i32, src: i32, dst: i32) -> i32 {
    saturating_rounding_multiply_by_pot(x, src - dst)
}

/// `(a + b) / 2` rounded half away from zero, without overflow.
#[inline]
pub fn rounding_half_sum(a: i32, b: i32) -> i32 {
    let s = a as i64 + b as i64;
    let sign = if s >= 0 { 1 } else { -1 };
    ((s + sign) / 2) as i32
}

/// round(e^(−1/8) · 2^31): the Taylor expansion point of exp on [−1/4, 0).
pub(crate) const EXP_MINUS_ONE_EIGHTH: i32 = 1_895_147_668;
/// round(2^31 / 3).
pub(crate) const ONE_THIRD: i32 = 715_827_883;
/// (k, round(exp(−2^k) · 2^31)) for k = −2 … 4: exp's barrel shifter.
pub(crate) const EXP_BARREL: [(i32, i32); 7] = [
    (-2, 1_672_461_947),
    (-1, 1_302_514_674),
    (0, 790_015_084),
    (1, 290_630_308),
    (2, 39_332_535),
    (3, 720_401),
    (4, 242),
];

/// exp(x) for x in [−1/4, 0), x and the result in Q0.31.
#[inline]
fn exp_on_interval_between_negative_one_quarter_and_0_excl(a: i32) -> i32 {
    let x = a.wrapping_add(1 << 28); // x = a + 1/8
    let x2 = mul(x, x);
    let x3 = mul(x2, x);
    let x4 = mul(x2, x2);
    let x4_over_4 = saturating_rounding_multiply_by_pot(x4, -2);
    let poly = saturating_rounding_multiply_by_pot(
        mul(x4_over_4.wrapping_add(x3), ONE_THIRD).wrapping_add(x2),
        -1,
    );
    EXP_MINUS_ONE_EIGHTH.wrapping_add(mul(EXP_MINUS_ONE_EIGHTH, x.wrapping_add(poly)))
}

/// exp(a) for a ≤ 0, `a` with `integer_bits` integer bits (1..=30), the result in Q0.31.
pub fn exp_on_negative_values(a: i32, integer_bits: i32) -> i32 {
    let frac = 31 - integer_bits;
    let one_quarter = 1i32 << (frac - 2);
    let mask = one_quarter - 1;
    let a_mod_quarter_minus_one_quarter = (a & mask).wrapping_sub(one_quarter);
    let mut result = exp_on_interval_between_negative_one_quarter_and_0_excl(rescale(
        a_mod_quarter_minus_one_quarter,
        integer_bits,
        0,
    ));
    let remainder = a_mod_quarter_minus_one_quarter.wrapping_sub(a);
    for (exponent, multiplier) in EXP_BARREL {
        if integer_bits > exponent {
            let shift = frac + exponent;
            if remainder & (1 << shift) != 0 {
                result = mul(result, multiplier);
            }
        }
    }
    if integer_bits > 5 {
        let clamp = -(1i32 << (36 - integer_bits)); // −32
        if a < clamp {
            result = 0;
        }
    }
    if a == 0 {
        result = i32::MAX; // One() in Q0.31
    }
    result
}

/// 1 / (1 + x) for x in [0, 1), Q0.31 in and out (Newton–Raphson, three steps).
pub fn one_over_one_plus_x_for_x_in_0_1(a: i32) -> i32 {
    const C48_17: i32 = 1_515_870_810; // 48/17 in Q2.29
    const CNEG32_17: i32 = -1_010_580_540; // −32/17 in Q2.29
    const ONE_Q2: i32 = 1 << 29;
    let half_denominator = rounding_half_sum(a, i32::MAX);
    let mut x = C48_17.wrapping_add(mul(half_denominator, CNEG32_17));
    for _ in 0..3 {
        let hdx = mul(half_denominator, x);
        let one_minus = ONE_Q2.wrapping_sub(hdx);
        x = x.wrapping_add(rescale(mul(x, one_minus), 4, 2));
    }
    // ExactMulByPot<−1> then Rescale<0> from Q1: an overall rescale from 2 − 1 = 1 to 0.
    rescale(x, 1, 0)
}

/// TFLite's `GetReciprocal`: for `x` with `integer_digits` integer bits, returns
/// `(scale, bits_over_unit)` with `1/x ≈ scale · 2^−bits_over_unit`, scale in Q0.31.
pub fn get_reciprocal(x: i32, integer_digits: i32) -> (i32, i32) {
    let headroom_plus_one = (x as u32).leading_zeros() as i32;
    let bits_over_unit = integer_digits - headroom_plus_one;
    let shifted_minus_one = ((x as u32) << headroom_plus_one).wrapping_sub(1u32 << 31) as i32;
    (
        one_over_one_plus_x_for_x_in_0_1(shifted_minus_one),
        bits_over_unit,
    )
}

/// `round(2^46 / √q)` (0 for `q = 0`), from a u128 integer square root: `isqrt(q·2^40)` is
/// `floor(√q·2^20)`, so the result is within 2^−20 relative. Shared by LayerNorm and L2
/// normalization.
#[inline]
pub fn inverse_sqrt_q46(q: u64) -> i64 {
    if q == 0 {
        return 0;
    }
    let sq = ((q as u128) << 40).isqrt(); // ≥ 2^20
                                          // `checked_div`: sq ≥ 2^20 here; it keeps a division panic out of the build.
    ((1u128 << 66) + sq / 2).checked_div(sq).unwrap_or(0) as i64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constants_are_the_named_reals() {
        let q31 = |v: f64| (v * 2f64.powi(31)).round() as i64;
        assert_eq!(q31((-1.0f64 / 8.0).exp()), EXP_MINUS_ONE_EIGHTH as i64);
        assert_eq!(q31(1.0 / 3.0), ONE_THIRD as i64);
        for (k, m) in EXP_BARREL {
            assert_eq!(q31((-(2f64.powi(k))).exp()), m as i64, "exp(-2^{k})");
        }
        assert_eq!(
            ((48.0 / 17.0) * 2f64.powi(29)).round() as i64,
            1_515_870_810
        );
        assert_eq!(
            ((-32.0 / 17.0) * 2f64.powi(29)).round() as i64,
            -1_010_580_540
        );
    }

    #[test]
    /// gemmlowp's exp and reciprocal are accurate to a few 1e-7 relative (their own tests).
    fn exp_is_within_a_few_ulp_of_exp() {
        // Q5.26 inputs over [−32, 0].
        for i in 0..=4000 {
            let x = -(i as f64) * 32.0 / 4000.0;
            let raw = (x * 2f64.powi(26)).round() as i32;
            let got = exp_on_negative_values(raw, 5) as f64 / 2f64.powi(31);
            let want = (raw as f64 / 2f64.powi(26)).exp();
            assert!(
                (got - want).abs() < 2e-8 + 5e-7 * want,
                "exp({x}) = {got} vs {want}"
            );
        }
        assert_eq!(exp_on_negative_values(0, 5), i32::MAX);
    }

    #[test]
    fn inverse_sqrt_is_close() {
        assert_eq!(inverse_sqrt_q46(0), 0);
        assert_eq!(inverse_sqrt_q46(1), 1 << 46);
        for q in [2u64, 3, 1000, 65_025, 1 << 40, u64::MAX >> 4] {
            let want = 2f64.powi(46) / (q as f64).sqrt();
            let got = inverse_sqrt_q46(q) as f64;
            assert!(
                (got - want).abs() <= want * 2e-6 + 1.0,
                "{q}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn reciprocal_is_close() {
        for v in [1.0f64, 1.25, 2.0, 3.7, 17.0, 255.9, 1000.0, 4095.0] {
            let raw = (v * 2f64.powi(19)).round() as i32; // 12 integer bits
            let (s, bits) = get_reciprocal(raw, 12);
            let got = s as f64 / 2f64.powi(31) / 2f64.powi(bits);
            assert!((got - 1.0 / v).abs() < 1e-6 * (1.0 / v), "1/{v}: {got}");
        }
    }
}
