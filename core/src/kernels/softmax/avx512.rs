//! AVX-512 F lanes for the score-row softmax (compiled only when the build enables `avx512f`,
//! e.g. `-C target-cpu=native` here): the same gemmlowp formulas as [`super::simd`]'s `exp_x8`
//! and output scaling on sixteen lanes, bit-identical to [`super::reference`].
//!
//! Why: the exponential is a chain of twelve rounding doubling multiplies, each a pair of
//! 64-bit-lane `vpmuldq`; on eight-lane `wide` vectors it was most of the attention kernel's
//! time. Sixteen lanes halve the instructions, mask registers replace the blends, and the
//! intrinsics keep LLVM from turning the odd-lane `vpmuldq` into `vpmullq` (a 3-µop, 15-cycle
//! multiply) as it did with the `wide` code on AVX-512 DQ targets.
//!
//! Every intrinsic here is a value operation (vectors come from and go to arrays by `bytemuck`
//! casts; no pointer is read), safe inside `#[target_feature(enable = "avx512f")]` functions.
//! The one `unsafe` is the call into them from code compiled without the attribute, in
//! [`exponentials_in_place`] and [`probabilities`]: this module exists only when the whole build
//! enables AVX-512 F.

use crate::fixed_math::{EXP_BARREL, EXP_MINUS_ONE_EIGHTH, ONE_THIRD};
use crate::kernels::avx512_util::{rdbp, splat, srdhm, Lanes};
use core::arch::x86_64::*;

/// Lanes from an array.
#[inline]
#[target_feature(enable = "avx512f")]
fn load(a: [i32; 16]) -> Lanes {
    bytemuck::cast(a)
}

/// An array from lanes.
#[inline]
#[target_feature(enable = "avx512f")]
fn store(v: Lanes) -> [i32; 16] {
    bytemuck::cast(v)
}

/// exp on Q5.26 inputs ≤ 0, Q0.31 out: `fixed_math::exp_on_negative_values(·, 5)` per lane.
#[inline]
#[target_feature(enable = "avx512f")]
fn exp(a: Lanes) -> Lanes {
    let one_quarter = splat(1 << 24);
    let amq = _mm512_sub_epi32(_mm512_and_si512(a, splat((1 << 24) - 1)), one_quarter);
    // Rescale Q5 → Q0 (×32, cannot saturate on [−1/4, 0)), plus 1/8: the Taylor point.
    let x = _mm512_add_epi32(_mm512_slli_epi32::<5>(amq), splat(1 << 28));
    let x2 = srdhm(x, x);
    let x3 = srdhm(x2, x);
    let x4 = srdhm(x2, x2);
    let inner = srdhm(_mm512_add_epi32(rdbp(x4, 2), x3), splat(ONE_THIRD));
    let poly = rdbp(_mm512_add_epi32(inner, x2), 1);
    let c = splat(EXP_MINUS_ONE_EIGHTH);
    let mut r = _mm512_add_epi32(c, srdhm(c, _mm512_add_epi32(x, poly)));
    let rem = _mm512_sub_epi32(amq, a);
    for (k, m) in EXP_BARREL {
        let bit_set = _mm512_test_epi32_mask(rem, splat(1 << (26 + k)));
        r = _mm512_mask_mov_epi32(r, bit_set, srdhm(r, splat(m)));
    }
    let zero = _mm512_cmpeq_epi32_mask(a, _mm512_setzero_si512());
    _mm512_mask_mov_epi32(r, zero, splat(i32::MAX))
}

/// The softmax's Q5.26 score difference `(d·m + 2^(r−1)) >> r` in i64 per lane (the scalar
/// `SoftmaxPlan::scaled_score_diff`), for `d ≤ 0`, `m > 0`, `1 ≤ r ≤ 63`, results that fit i32:
/// `vpmuldq` of the even lanes and of the odd ones shifted down, `vpsraq`, blended back.
#[inline]
#[target_feature(enable = "avx512f")]
fn score_diff(d: Lanes, m: i32, r: i32) -> Lanes {
    let m = _mm512_set1_epi64(m as i64);
    let nudge = _mm512_set1_epi64(1i64 << (r - 1).clamp(0, 62));
    let count = _mm_cvtsi32_si128(r.clamp(0, 63));
    let even = _mm512_add_epi64(_mm512_mul_epi32(d, m), nudge);
    let odd = _mm512_add_epi64(_mm512_mul_epi32(_mm512_srli_epi64::<32>(d), m), nudge);
    let (even, odd) = (_mm512_sra_epi64(even, count), _mm512_sra_epi64(odd, count));
    _mm512_mask_blend_epi32(0xAAAA, even, _mm512_slli_epi64::<32>(odd))
}

/// First pass of a score row: for sixteen scores `s`, the exponential of `s − max` where
/// `s ≥ threshold` and `live`, else 0.
#[inline]
#[target_feature(enable = "avx512f")]
fn exp_of_scores(s: Lanes, live: u16, max: i32, threshold: i32, m: i32, r: i32) -> Lanes {
    let keep = _mm512_mask_cmpge_epi32_mask(live, s, splat(threshold));
    let d = _mm512_maskz_sub_epi32(keep, s, splat(max));
    _mm512_maskz_mov_epi32(keep, exp(score_diff(d, m, r)))
}

/// Whether any of sixteen scores counts (`s ≥ threshold`).
#[inline]
#[target_feature(enable = "avx512f")]
fn any_kept(s: Lanes, threshold: i32) -> bool {
    _mm512_cmpge_epi32_mask(s, splat(threshold)) != 0
}

/// `(Σ low 16 bits, Σ high 16 bits)` lane sums, accumulated (exponentials are ≥ 0).
#[inline]
#[target_feature(enable = "avx512f")]
fn accumulate(sums: (Lanes, Lanes), e: Lanes) -> (Lanes, Lanes) {
    (
        _mm512_add_epi32(sums.0, _mm512_and_si512(e, splat(0xFFFF))),
        _mm512_add_epi32(sums.1, _mm512_srli_epi32::<16>(e)),
    )
}

/// The u16 probabilities of sixteen exponentials: `RoundingDivideByPOT(SRDHM(scale, e),
/// exponent)` clamped to 0..=65535.
#[inline]
#[target_feature(enable = "avx512f")]
fn probabilities16(e: Lanes, scale: i32, exponent: i32) -> [u16; 16] {
    let p = rdbp(srdhm(splat(scale), e), exponent);
    let p = _mm512_min_epi32(_mm512_max_epi32(p, _mm512_setzero_si512()), splat(65535));
    store(p).map(|v| v as u16)
}

/// [`exponentials_lanes`]: each score replaced by its exponential (0 where dropped), their exact
/// sum returned. A row has at most 65 535 / 16 + 1 chunks, so each lane sum of 16-bit halves
/// stays below 2^28.
pub fn exponentials_in_place(x: &mut [i32], max: i32, threshold: i32, m: i32, r: i32) -> i64 {
    // SAFETY: the module is compiled only with `target_feature = "avx512f"` enabled for the
    // whole build, so the CPU it runs on has AVX-512 F; the function only computes on values.
    unsafe { exponentials_lanes(x, max, threshold, m, r) }
}

/// The u16 probabilities of a row of exponentials ([`probabilities_lanes`]).
pub fn probabilities(x: &[i32], out: &mut [u16], scale: i32, exponent: i32) {
    // SAFETY: as in `exponentials_in_place`.
    unsafe { probabilities_lanes(x, out, scale, exponent) }
}

/// [`super::simd`]'s table look-up of a row's exponentials on sixteen lanes: each score
/// `threshold ≤ s ≤ max` replaced by `table[max − s]` (a masked `vpgatherdd`), the rest by 0,
/// and their exact sum. `None` (nothing written) unless `max − threshold < table.len()`, which
/// bounds every gathered index, and the table is short enough for i32 byte offsets.
pub fn exponentials_from_table(
    x: &mut [i32],
    max: i32,
    threshold: i32,
    table: &[i32],
) -> Option<i64> {
    // Every kept index must be inside the table, or lanes would be dropped (not misread:
    // `look_up16` bounds its own gathers).
    let span = (max as i64 - threshold as i64).max(0) as u64;
    if span >= table.len().min(i32::MAX as usize / 4) as u64 {
        return None;
    }
    // SAFETY: AVX-512 F is enabled for the whole build (as in `exponentials_in_place`);
    // `look_up16` bounds its own gathers.
    Some(unsafe { table_lanes(x, max, threshold, table) })
}

/// Sixteen look-ups: `table[max − s]` where `threshold ≤ s ≤ max` and `live`, else 0.
#[inline]
#[target_feature(enable = "avx512f")]
fn look_up16(s: Lanes, live: u16, threshold: i32, max: i32, table: &[i32]) -> Lanes {
    let keep =
        _mm512_mask_cmple_epi32_mask(_mm512_cmpge_epi32_mask(s, splat(threshold)), s, splat(max));
    let at = _mm512_sub_epi32(splat(max), s);
    // The bound is checked here too, so no lane can read outside the table whatever the caller
    // passed (the caller's span check makes it true for every kept lane).
    let len = table.len().min(i32::MAX as usize / 4) as i32;
    let inside = _mm512_mask_cmplt_epu32_mask(keep & live, at, splat(len));
    // SAFETY: only the `inside` lanes are read; each has `0 ≤ max − s < len ≤ table.len()`
    // (`threshold ≤ s ≤ max` keeps the i32 difference exact and non-negative), and
    // `4·len ≤ i32::MAX`, so every byte offset fits the gather's signed 32-bit offsets.
    unsafe { _mm512_mask_i32gather_epi32::<4>(_mm512_setzero_si512(), inside, at, table.as_ptr()) }
}

#[target_feature(enable = "avx512f")]
fn table_lanes(x: &mut [i32], max: i32, threshold: i32, table: &[i32]) -> i64 {
    let zero = _mm512_setzero_si512();
    let mut sums = (zero, zero);
    let (x16, x_tail) = x.as_chunks_mut::<16>();
    for c in x16.iter_mut() {
        let e = look_up16(load(*c), u16::MAX, threshold, max, table);
        sums = accumulate(sums, e);
        *c = store(e);
    }
    if !x_tail.is_empty() {
        let mut last = [0i32; 16];
        for (d, &s) in last.iter_mut().zip(x_tail.iter()) {
            *d = s;
        }
        let live = (1u16 << x_tail.len().min(15)) - 1;
        let e = look_up16(load(last), live, threshold, max, table);
        sums = accumulate(sums, e);
        for (d, &e) in x_tail.iter_mut().zip(&store(e)) {
            *d = e;
        }
    }
    let lane_sum = |l: Lanes| store(l).iter().map(|&x| x as i64).sum::<i64>();
    (lane_sum(sums.1) << 16) + lane_sum(sums.0)
}

#[target_feature(enable = "avx512f")]
fn exponentials_lanes(x: &mut [i32], max: i32, threshold: i32, m: i32, r: i32) -> i64 {
    let (x16, x_tail) = x.as_chunks_mut::<16>();
    let zero = _mm512_setzero_si512();
    let mut sums = (zero, zero);
    for c in x16.iter_mut() {
        let s = load(*c);
        // Sixteen scores all more than 31 units below the maximum are all dropped: no exp.
        if !any_kept(s, threshold) {
            *c = [0; 16];
            continue;
        }
        let e = exp_of_scores(s, u16::MAX, max, threshold, m, r);
        sums = accumulate(sums, e);
        *c = store(e);
    }
    if !x_tail.is_empty() {
        let mut last = [0i32; 16];
        for (d, &s) in last.iter_mut().zip(x_tail.iter()) {
            *d = s;
        }
        let live = (1u16 << x_tail.len().min(15)) - 1;
        let e = exp_of_scores(load(last), live, max, threshold, m, r);
        sums = accumulate(sums, e);
        for (d, &e) in x_tail.iter_mut().zip(&store(e)) {
            *d = e;
        }
    }
    let lane_sum = |l: Lanes| store(l).iter().map(|&x| x as i64).sum::<i64>();
    (lane_sum(sums.1) << 16) + lane_sum(sums.0)
}

/// [`probabilities16`] for `e ≥ 0`, `scale ≥ 0` and `1 ≤ exponent ≤ 31`, in one rounding:
/// with `t = scale·e` (i64, `0 ≤ t < 2^62`), SRDHM is `⌊(t + 2^30) / 2^31⌋` and the rounding
/// divide of that non-negative value is `⌊(v + 2^(r−1)) / 2^r⌋`; since `⌊⌊a/b⌋ + n) / c⌋ =
/// ⌊(a + n·b) / (b·c)⌋` for integers, the probability is `⌊(t + 2^30 + 2^(30+r)) / 2^(31+r)⌋`
/// (below 2^31, so its low dword is the value): one add and one shift per i64 lane instead of
/// SRDHM's and the divide's twenty-odd operations. Bit-identical to [`probabilities16`].
#[inline]
#[target_feature(enable = "avx512f")]
fn probabilities16_positive(e: Lanes, scale: Lanes, nudge: Lanes, r: u32) -> [u16; 16] {
    let count = _mm_cvtsi32_si128(31 + r as i32);
    // Odd lanes: shifted by `r − 1` only, so the quotient lands in the high dword (the low
    // dword, not blended in, holds the remainder's bits).
    let count_odd = _mm_cvtsi32_si128(r as i32 - 1);
    let even = _mm512_srl_epi64(_mm512_add_epi64(_mm512_mul_epu32(e, scale), nudge), count);
    let odd = _mm512_mul_epu32(_mm512_srli_epi64::<32>(e), scale);
    let odd = _mm512_srl_epi64(_mm512_add_epi64(odd, nudge), count_odd);
    let p = _mm512_mask_blend_epi32(0xAAAA, even, odd);
    store(_mm512_min_epi32(p, splat(65535))).map(|v| v as u16)
}

#[target_feature(enable = "avx512f")]
fn probabilities_lanes(x: &[i32], out: &mut [u16], scale: i32, exponent: i32) {
    let (e16, e_tail) = x.as_chunks::<16>();
    let (o16, o_tail) = out.as_chunks_mut::<16>();
    // Exponentials are ≥ 0 (Q0.31) and a row's reciprocal scale is positive; the one-rounding
    // form needs that (checked per chunk: one mask test) and a right shift of at least one.
    if scale >= 0 && (1..=31).contains(&exponent) {
        let r = exponent as u32;
        let scale_lanes = _mm512_set1_epi64(scale as i64);
        let nudge = _mm512_set1_epi64((1i64 << 30) + (1i64 << (30 + r)));
        for (o, e) in o16.iter_mut().zip(e16) {
            let e = load(*e);
            *o = if _mm512_cmplt_epi32_mask(e, _mm512_setzero_si512()) == 0 {
                probabilities16_positive(e, scale_lanes, nudge, r)
            } else {
                probabilities16(e, scale, exponent)
            };
        }
    } else {
        for (o, e) in o16.iter_mut().zip(e16) {
            *o = probabilities16(load(*e), scale, exponent);
        }
    }
    let mut last = [0i32; 16];
    for (d, &e) in last.iter_mut().zip(e_tail) {
        *d = e;
    }
    for (o, &p) in o_tail
        .iter_mut()
        .zip(&probabilities16(load(last), scale, exponent))
    {
        *o = p;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The one-rounding probabilities equal the two-rounding ones at the edges: exponentials
    /// 0, 1, around 2^15, 2^30 and i32::MAX, scales 0, 1, 2^30 and i32::MAX, every exponent
    /// 1..=31.
    #[test]
    fn one_rounding_probabilities_equal_srdhm_then_divide() {
        if !std::arch::is_x86_feature_detected!("avx512f") {
            return;
        }
        let es: [i32; 16] = [
            0,
            1,
            2,
            3,
            32_767,
            32_768,
            65_535,
            1 << 20,
            (1 << 30) - 1,
            1 << 30,
            (1 << 30) + 1,
            i32::MAX - 1,
            i32::MAX,
            1_518_500_250,
            123_456_789,
            7,
        ];
        for scale in [
            0,
            1,
            2,
            1 << 15,
            (1 << 30) - 1,
            1 << 30,
            i32::MAX - 1,
            i32::MAX,
        ] {
            for r in 1..=31u32 {
                // SAFETY: AVX-512 F detected above; the functions compute on values only.
                let (a, b) = unsafe {
                    let scale_lanes = _mm512_set1_epi64(scale as i64);
                    let nudge = _mm512_set1_epi64((1i64 << 30) + (1i64 << (30 + r)));
                    (
                        probabilities16(load(es), scale, r as i32),
                        probabilities16_positive(load(es), scale_lanes, nudge, r),
                    )
                };
                assert_eq!(a, b, "scale {scale}, exponent {r}");
            }
        }
    }
}
