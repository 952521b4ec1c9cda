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
use crate::kernels::avx512_util::{rdbp, splat, srdhm, srdhm_unsaturated, Lanes};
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
/// `SPARSE`: a barrel stage no lane takes is skipped (one mask test and a branch per stage),
/// for runs of nearby inputs — the exponential table's consecutive entries — whose lanes share
/// their quarter bits; rows of scattered scores take every stage, branch-free.
#[inline]
#[target_feature(enable = "avx512f")]
fn exp<const SPARSE: bool>(a: Lanes) -> Lanes {
    let one_quarter = splat(1 << 24);
    let amq = _mm512_sub_epi32(_mm512_and_si512(a, splat((1 << 24) - 1)), one_quarter);
    // Rescale Q5 → Q0 (×32, cannot saturate on [−1/4, 0)), plus 1/8: the Taylor point.
    let x = _mm512_add_epi32(_mm512_slli_epi32::<5>(amq), splat(1 << 28));
    // |x| ≤ 2^28, so no product here is SRDHM's one saturating case (both operands i32::MIN);
    // the products by constants fold that test away by themselves.
    let x2 = srdhm_unsaturated(x, x);
    let x3 = srdhm_unsaturated(x2, x);
    let x4 = srdhm_unsaturated(x2, x2);
    let inner = srdhm(_mm512_add_epi32(rdbp(x4, 2), x3), splat(ONE_THIRD));
    let poly = rdbp(_mm512_add_epi32(inner, x2), 1);
    let c = splat(EXP_MINUS_ONE_EIGHTH);
    let mut r = _mm512_add_epi32(c, srdhm(c, _mm512_add_epi32(x, poly)));
    let rem = _mm512_sub_epi32(amq, a);
    for (k, m) in EXP_BARREL {
        let bit_set = _mm512_test_epi32_mask(rem, splat(1 << (26 + k)));
        if SPARSE && bit_set == 0 {
            continue;
        }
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
fn exp_of_scores<const SPARSE: bool>(
    s: Lanes,
    live: u16,
    max: i32,
    threshold: i32,
    m: i32,
    r: i32,
) -> Lanes {
    let keep = _mm512_mask_cmpge_epi32_mask(live, s, splat(threshold));
    let d = _mm512_maskz_sub_epi32(keep, s, splat(max));
    _mm512_maskz_mov_epi32(keep, exp::<SPARSE>(score_diff(d, m, r)))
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

/// The u16 probabilities of sixteen exponentials as i32 lanes: `RoundingDivideByPOT(SRDHM(scale,
/// e), exponent)` clamped to 0..=65535.
#[inline]
#[target_feature(enable = "avx512f")]
fn probability_lanes(e: Lanes, scale: i32, exponent: i32) -> Lanes {
    let p = rdbp(srdhm(splat(scale), e), exponent);
    _mm512_min_epi32(_mm512_max_epi32(p, _mm512_setzero_si512()), splat(65535))
}

/// [`exponentials_lanes`]: each score replaced by its exponential (0 where dropped), their exact
/// sum returned. A row has at most 65 535 / 16 + 1 chunks, so each lane sum of 16-bit halves
/// stays below 2^28.
pub fn exponentials_in_place(x: &mut [i32], max: i32, threshold: i32, m: i32, r: i32) -> i64 {
    // SAFETY: the module is compiled only with `target_feature = "avx512f"` enabled for the
    // whole build, so the CPU it runs on has AVX-512 F; the function only computes on values.
    unsafe { exponentials_lanes::<false>(x, max, threshold, m, r) }
}

/// [`exponentials_in_place`] for runs of consecutive differences (the exponential table's
/// entries, `simd::ExpTable::reach`): the same values, with `exp`'s barrel stages skipped where
/// no lane of a vector takes them.
pub fn exponentials_of_run(x: &mut [i32], max: i32, threshold: i32, m: i32, r: i32) -> i64 {
    // SAFETY: as in `exponentials_in_place`.
    unsafe { exponentials_lanes::<true>(x, max, threshold, m, r) }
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
    if !super::gather_reaches(max, threshold, table) {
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
    let len = super::gather_len(table) as i32;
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
fn exponentials_lanes<const SPARSE: bool>(
    x: &mut [i32],
    max: i32,
    threshold: i32,
    m: i32,
    r: i32,
) -> i64 {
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
        let e = exp_of_scores::<SPARSE>(s, u16::MAX, max, threshold, m, r);
        sums = accumulate(sums, e);
        *c = store(e);
    }
    if !x_tail.is_empty() {
        let mut last = [0i32; 16];
        for (d, &s) in last.iter_mut().zip(x_tail.iter()) {
            *d = s;
        }
        let live = (1u16 << x_tail.len().min(15)) - 1;
        let e = exp_of_scores::<SPARSE>(load(last), live, max, threshold, m, r);
        sums = accumulate(sums, e);
        for (d, &e) in x_tail.iter_mut().zip(&store(e)) {
            *d = e;
        }
    }
    let lane_sum = |l: Lanes| store(l).iter().map(|&x| x as i64).sum::<i64>();
    (lane_sum(sums.1) << 16) + lane_sum(sums.0)
}

/// [`probability_lanes`] for `e ≥ 0`, `scale ≥ 0` and `1 ≤ exponent ≤ 31`, in one rounding:
/// with `t = scale·e` (i64, `0 ≤ t < 2^62`), SRDHM is `⌊(t + 2^30) / 2^31⌋` and the rounding
/// divide of that non-negative value is `⌊(v + 2^(r−1)) / 2^r⌋`; since `⌊⌊a/b⌋ + n) / c⌋ =
/// ⌊(a + n·b) / (b·c)⌋` for integers, the probability is `⌊(t + 2^30 + 2^(30+r)) / 2^(31+r)⌋`
/// (below 2^31, so its low dword is the value): one add and one shift per i64 lane instead of
/// SRDHM's and the divide's twenty-odd operations. Bit-identical to [`probability_lanes`].
#[inline]
#[target_feature(enable = "avx512f")]
fn positive_probability_lanes(e: Lanes, scale: Lanes, nudge: Lanes, r: u32) -> Lanes {
    let count = _mm_cvtsi32_si128(31 + r as i32);
    // Odd lanes: shifted by `r − 1` only, so the quotient lands in the high dword (the low
    // dword, not blended in, holds the remainder's bits).
    let count_odd = _mm_cvtsi32_si128(r as i32 - 1);
    let even = _mm512_srl_epi64(_mm512_add_epi64(_mm512_mul_epu32(e, scale), nudge), count);
    let odd = _mm512_mul_epu32(_mm512_srli_epi64::<32>(e), scale);
    let odd = _mm512_srl_epi64(_mm512_add_epi64(odd, nudge), count_odd);
    let p = _mm512_mask_blend_epi32(0xAAAA, even, odd);
    _mm512_min_epi32(p, splat(65535))
}

/// One row's probabilities from its reciprocal: the one-rounding form
/// ([`positive_probability_lanes`]) where it holds — a non-negative scale, an exponent in
/// 1..=31, and (checked per vector: one mask test) no negative exponential — else the two
/// roundings ([`probability_lanes`]). Shared by the u16 rows and the AMX attention's byte planes.
#[derive(Clone, Copy)]
struct RowScale {
    scale: i32,
    exponent: i32,
    positive: bool,
    scale_lanes: Lanes,
    nudge: Lanes,
    r: u32,
}

impl RowScale {
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn new(scale: i32, exponent: i32) -> Self {
        let r = exponent.clamp(1, 31) as u32;
        RowScale {
            scale,
            exponent,
            positive: scale >= 0 && (1..=31).contains(&exponent),
            scale_lanes: _mm512_set1_epi64(scale as i64),
            nudge: _mm512_set1_epi64((1i64 << 30) + (1i64 << (30 + r))),
            r,
        }
    }

    /// The probabilities of sixteen exponentials, as i32 lanes.
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn of(&self, e: Lanes) -> Lanes {
        if self.positive && _mm512_cmplt_epi32_mask(e, _mm512_setzero_si512()) == 0 {
            positive_probability_lanes(e, self.scale_lanes, self.nudge, self.r)
        } else {
            probability_lanes(e, self.scale, self.exponent)
        }
    }
}

#[target_feature(enable = "avx512f")]
fn probabilities_lanes(x: &[i32], out: &mut [u16], scale: i32, exponent: i32) {
    let rs = RowScale::new(scale, exponent);
    let u16s = |e: [i32; 16]| store(rs.of(load(e))).map(|v| v as u16);
    let (e16, e_tail) = x.as_chunks::<16>();
    let (o16, o_tail) = out.as_chunks_mut::<16>();
    for (o, e) in o16.iter_mut().zip(e16) {
        *o = u16s(*e);
    }
    let mut last = [0i32; 16];
    for (d, &e) in last.iter_mut().zip(e_tail) {
        *d = e;
    }
    for (o, &p) in o_tail.iter_mut().zip(&u16s(last)) {
        *o = p;
    }
}

/// `x·2^E` with saturation per lane (gemmlowp's `SaturatingRoundingMultiplyByPOT` for E > 0).
#[cfg_attr(any(not(vnni512), feature = "single-rounding"), allow(dead_code))] // the AMX attention
#[inline]
#[target_feature(enable = "avx512f")]
fn saturating_shl<const E: u32>(x: Lanes) -> Lanes {
    let threshold = (1i32 << (31 - E)) - 1;
    let above = _mm512_cmpgt_epi32_mask(x, splat(threshold));
    let below = _mm512_cmplt_epi32_mask(x, splat(-threshold - 1));
    let r = _mm512_sllv_epi32(x, splat(E as i32));
    let r = _mm512_mask_mov_epi32(r, above, splat(i32::MAX));
    _mm512_mask_mov_epi32(r, below, splat(i32::MIN))
}

/// `fixed_math::one_over_one_plus_x_for_x_in_0_1` per lane (any i32, bit-identical): the same
/// Newton–Raphson steps on sixteen lanes. `rounding_half_sum(a, i32::MAX)` is
/// `(a + 2^31) / 2` for `a > i32::MIN` (a non-negative sum, so the division is the shift of its
/// u32 form, `a ^ 2^31`) and −1 for `a = i32::MIN` (sum −1).
#[cfg_attr(any(not(vnni512), feature = "single-rounding"), allow(dead_code))] // the AMX attention
#[inline]
#[target_feature(enable = "avx512f")]
fn one_over_one_plus_x16(a: Lanes) -> Lanes {
    const C48_17: i32 = 1_515_870_810; // 48/17 in Q2.29
    const CNEG32_17: i32 = -1_010_580_540; // −32/17 in Q2.29
    const ONE_Q2: i32 = 1 << 29;
    let half = _mm512_srli_epi32::<1>(_mm512_xor_si512(a, splat(i32::MIN)));
    let half = _mm512_mask_mov_epi32(half, _mm512_cmpeq_epi32_mask(a, splat(i32::MIN)), splat(-1));
    let mut x = _mm512_add_epi32(splat(C48_17), srdhm(half, splat(CNEG32_17)));
    for _ in 0..3 {
        let one_minus = _mm512_sub_epi32(splat(ONE_Q2), srdhm(half, x));
        x = _mm512_add_epi32(x, saturating_shl::<2>(srdhm(x, one_minus)));
    }
    saturating_shl::<1>(x)
}

/// [`SoftmaxPlan::score_reciprocal`](super::SoftmaxPlan::score_reciprocal) of sixteen score
/// rows' exact sums at once: `(scale, bits_over_unit)` per row, bit-identical. The
/// normalization (a leading-zero count and two shifts per row) is scalar; the Newton–Raphson
/// steps, a chain of ten rounding multiplies per row that the AMX attention paid one row at a
/// time (a tenth of the 64-token bench), run on sixteen lanes.
#[cfg_attr(any(not(vnni512), feature = "single-rounding"), allow(dead_code))] // the AMX attention
pub(crate) fn reciprocals16(sums: &[i64; 16]) -> ([i32; 16], [i32; 16]) {
    let mut bits = [0i32; 16];
    let shifted: [i32; 16] = core::array::from_fn(|l| {
        // As `score_reciprocal`, then `fixed_math::get_reciprocal`.
        let sum = sums[l].max(1);
        let shift = (64 - sum.leading_zeros() as i32 - 31).max(0);
        let x = (sum >> shift) as i32;
        let headroom_plus_one = (x as u32).leading_zeros() as i32;
        bits[l] = shift - headroom_plus_one;
        ((x as u32) << headroom_plus_one).wrapping_sub(1u32 << 31) as i32
    });
    // SAFETY: AVX-512 F is enabled for the whole build (as in `exponentials_in_place`); the
    // function computes on values only.
    let scale = unsafe { store(one_over_one_plus_x16(load(shifted))) };
    (scale, bits)
}

/// A row of exponentials (`e`, each ≥ 0 and 0 where dropped) into its u16 probabilities
/// `RDBP(SRDHM(scale, e), exponent)` clamped to 0..=65535 (all 0 where `exponent > 31`, as
/// the row softmax gives), written as their low bytes into `lo` and high bytes into `hi`
/// (the first `e.len()` bytes of each; the rest of both zeroed), and the probabilities' exact
/// sum returned. The probabilities the AMX attention had stored as u16 and split in a second
/// pass; each vector's sixteen probabilities are now split where they are computed. The sum's
/// lanes are at most 65 535 · 4 096 < 2^28.
#[cfg_attr(any(not(vnni512), feature = "single-rounding"), allow(dead_code))] // the AMX attention
pub(crate) fn probability_planes(
    e: &[i32],
    scale: i32,
    exponent: i32,
    lo: &mut [u8],
    hi: &mut [u8],
) -> i32 {
    lo.fill(0);
    hi.fill(0);
    if exponent > 31 {
        return 0;
    }
    // SAFETY: as in `reciprocals16`.
    unsafe { planes_lanes(e, scale, exponent, lo, hi) }
}

#[cfg_attr(any(not(vnni512), feature = "single-rounding"), allow(dead_code))] // the AMX attention
#[target_feature(enable = "avx512f")]
fn planes_lanes(e: &[i32], scale: i32, exponent: i32, lo: &mut [u8], hi: &mut [u8]) -> i32 {
    let rs = RowScale::new(scale, exponent);
    let mut sum = _mm512_setzero_si512();
    // The planes cut to the row, so that their chunks line up with its.
    let n = e.len().min(lo.len()).min(hi.len());
    let (lo, hi) = (&mut lo[..n], &mut hi[..n]);
    let (e16, e_tail) = e.as_chunks::<16>();
    let (lo16, lo_rest) = lo.as_chunks_mut::<16>();
    let (hi16, hi_rest) = hi.as_chunks_mut::<16>();
    for ((x, l), h) in e16.iter().zip(lo16.iter_mut()).zip(hi16.iter_mut()) {
        let p = rs.of(load(*x));
        sum = _mm512_add_epi32(sum, p);
        *l = bytemuck::cast(_mm512_cvtepi32_epi8(p));
        *h = bytemuck::cast(_mm512_cvtepi32_epi8(_mm512_srli_epi32::<8>(p)));
    }
    let mut total = _mm512_reduce_add_epi32(sum);
    if !e_tail.is_empty() {
        let mut last = [0i32; 16];
        for (d, &x) in last.iter_mut().zip(e_tail) {
            *d = x;
        }
        let p = store(rs.of(load(last)));
        // The tail's bytes follow the whole chunks' (in `lo_rest`, `hi_rest`, where the planes
        // reach).
        for ((&p, l), h) in p
            .iter()
            .zip(lo_rest.iter_mut())
            .zip(hi_rest.iter_mut())
            .take(e_tail.len())
        {
            (*l, *h) = (p as u8, (p >> 8) as u8);
            total += p;
        }
    }
    total
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The planes and their sum equal the u16 probabilities split byte by byte: rows of 1 to
    /// 70 exponentials (whole chunks and tails), exponentials at 0, 1, 2^30 and i32::MAX,
    /// scales at 0, 1 and i32::MAX, exponents 1 to 33 (past 31: all zero), and the rest of
    /// both planes zeroed.
    #[test]
    fn probability_planes_equal_split_probabilities() {
        if !std::arch::is_x86_feature_detected!("avx512f") {
            return;
        }
        let mut x = 0x2545_F491_4F6C_DD1Du64;
        for n in 1..=70usize {
            let e: Vec<i32> = (0..n)
                .map(|j| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    match j % 7 {
                        0 => i32::MAX,
                        1 => 0,
                        2 => 1,
                        3 => 1 << 30,
                        _ => (x >> 33) as i32,
                    }
                })
                .collect();
            for scale in [0, 1, 1 << 29, 1_234_567_890, i32::MAX] {
                for exponent in 1..=33 {
                    let mut p = vec![0u16; n];
                    if exponent <= 31 {
                        probabilities(&e, &mut p, scale, exponent);
                    }
                    let (mut lo, mut hi) = (vec![0xA5u8; n + 9], vec![0x5Au8; n + 9]);
                    let sum = probability_planes(&e, scale, exponent, &mut lo, &mut hi);
                    let want_lo: Vec<u8> = p.iter().map(|&v| v as u8).chain([0; 9]).collect();
                    let want_hi: Vec<u8> =
                        p.iter().map(|&v| (v >> 8) as u8).chain([0; 9]).collect();
                    let want_sum: i32 = p.iter().map(|&v| v as i32).sum();
                    let at = format!("n {n}, scale {scale}, exponent {exponent}");
                    assert_eq!((lo, hi, sum), (want_lo, want_hi, want_sum), "{at}");
                }
            }
        }
    }

    /// The sixteen-lane reciprocals equal `score_reciprocal` row by row: sums at the edges of
    /// each normalization (1, around 2^31, every power of two to 2^47, a row of 65 535 maxima)
    /// and a spread of others; and the lanes' Newton–Raphson equals the scalar one for any
    /// i32, the half sum's `i32::MIN` case and the shifts' saturation included.
    #[test]
    fn sixteen_reciprocals_equal_the_scalar_ones() {
        if !std::arch::is_x86_feature_detected!("avx512f") {
            return;
        }
        let mut sums: Vec<i64> = vec![i64::MIN, -1, 0, 1, 2, 3, (1 << 31) - 2, (1 << 31) - 1];
        for b in 31..48 {
            sums.extend([(1i64 << b) - 1, 1i64 << b, (1i64 << b) + 1]);
        }
        sums.push(65_535 * i32::MAX as i64);
        let mut x = 0x9E37_79B9_7F4A_7C15u64;
        for _ in 0..4_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            sums.push((x >> (17 + x % 30)) as i64);
        }
        for chunk in sums.chunks(16) {
            let mut lanes = [0i64; 16];
            lanes[..chunk.len()].copy_from_slice(chunk);
            let (scale, bits) = reciprocals16(&lanes);
            for (l, &sum) in lanes.iter().enumerate() {
                let want = crate::kernels::softmax::SoftmaxPlan::score_reciprocal(sum);
                assert_eq!((scale[l], bits[l]), want, "sum {sum}");
            }
        }
        let mut a: Vec<i32> = vec![i32::MIN, i32::MIN + 1, -1, 0, 1, (1 << 30) - 1, 1 << 30];
        a.extend([
            i32::MAX - 1,
            i32::MAX,
            -(1 << 30),
            123_456_789,
            -987_654_321,
        ]);
        for _ in 0..4_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            a.push(x as i32);
        }
        for chunk in a.chunks(16) {
            let mut lanes = [0i32; 16];
            lanes[..chunk.len()].copy_from_slice(chunk);
            // SAFETY: AVX-512 F detected above; the functions compute on values only.
            let got = unsafe { store(one_over_one_plus_x16(load(lanes))) };
            for (l, &v) in lanes.iter().enumerate() {
                let want = crate::fixed_math::one_over_one_plus_x_for_x_in_0_1(v);
                assert_eq!(got[l], want, "a {v}");
            }
        }
    }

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
                        store(probability_lanes(load(es), scale, r as i32)),
                        store(positive_probability_lanes(load(es), scale_lanes, nudge, r)),
                    )
                };
                assert_eq!(a, b, "scale {scale}, exponent {r}");
            }
        }
    }
}
