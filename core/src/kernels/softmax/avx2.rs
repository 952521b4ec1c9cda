//! The softmax's exponential-table look-up on eight AVX2 lanes (x86-64 builds with AVX2 and
//! without AVX-512 F, which run `avx512.rs` instead): each score `threshold ≤ s ≤ max` replaced
//! by `table[max − s]` with one masked `vpgatherdd`, the rest by 0. Bit-identical to
//! `simd::exponentials_from_table` (the same entries, the same exact sum).
//!
//! Why: the attention's table of up to 209 842 entries (820 KiB) does not fit this machine's
//! 1 MiB L2 beside the scores, and the scalar loop waited on one miss at a time: 70 % of the
//! 625-token bench on the AMD EPYC. The gather keeps eight misses in flight.

use core::arch::x86_64::*;

/// [`super::simd`]'s table look-up of a row's exponentials, eight lanes at a time, and their
/// exact sum. `None` (nothing written) unless `max − threshold < table.len()`, which bounds every
/// gathered index, and the table is short enough for i32 byte offsets.
pub fn exponentials_from_table(
    x: &mut [i32],
    max: i32,
    threshold: i32,
    table: &[i32],
) -> Option<i64> {
    if !super::gather_reaches(max, threshold, table) {
        return None;
    }
    // SAFETY: AVX2 is enabled for the whole build (this module's cfg); `look_up8` bounds its
    // own gathers.
    Some(unsafe { table_lanes(x, max, threshold, table) })
}

/// Eight look-ups: `table[max − s]` where `threshold ≤ s ≤ max` and the lane is `live`, else 0.
#[inline]
#[target_feature(enable = "avx2")]
fn look_up8(s: __m256i, live: __m256i, threshold: i32, max: i32, table: &[i32]) -> __m256i {
    // `threshold ≤ s` and `s ≤ max` as all-ones lanes (no unsigned or ≤ compare on AVX2).
    let above = _mm256_cmpgt_epi32(_mm256_set1_epi32(threshold), s);
    let below = _mm256_cmpgt_epi32(s, _mm256_set1_epi32(max));
    let keep = _mm256_andnot_si256(_mm256_or_si256(above, below), live);
    let at = _mm256_sub_epi32(_mm256_set1_epi32(max), s);
    // The bound is checked here too, so no lane can read outside the table whatever the caller
    // passed: kept lanes have `0 ≤ at`, so a signed `at < len` is the unsigned one.
    let len = super::gather_len(table) as i32;
    let inside = _mm256_and_si256(keep, _mm256_cmpgt_epi32(_mm256_set1_epi32(len), at));
    // SAFETY: only the `inside` lanes are read (the mask's sign bits); each has
    // `0 ≤ max − s < len ≤ table.len()` (`threshold ≤ s ≤ max` keeps the i32 difference exact
    // and non-negative), and `4·len ≤ i32::MAX`, so every byte offset fits the gather's signed
    // 32-bit offsets.
    unsafe { _mm256_mask_i32gather_epi32::<4>(_mm256_setzero_si256(), table.as_ptr(), at, inside) }
}

#[target_feature(enable = "avx2")]
fn table_lanes(x: &mut [i32], max: i32, threshold: i32, table: &[i32]) -> i64 {
    // Exact sums as two i32 lane sums of each exponential's low and high 16 bits: a row has at
    // most 65 535 / 8 + 1 chunks, so a lane adds at most 8 192 values below 2^16 (< 2^29).
    let (mut lo, mut hi) = (_mm256_setzero_si256(), _mm256_setzero_si256());
    let low16 = _mm256_set1_epi32(0xFFFF);
    let all = _mm256_set1_epi32(-1);
    let (x8, x_tail) = x.as_chunks_mut::<8>();
    for c in x8.iter_mut() {
        let e = look_up8(bytemuck::cast(*c), all, threshold, max, table);
        lo = _mm256_add_epi32(lo, _mm256_and_si256(e, low16));
        hi = _mm256_add_epi32(hi, _mm256_srli_epi32::<16>(e));
        *c = bytemuck::cast(e);
    }
    if !x_tail.is_empty() {
        let mut last = [0i32; 8];
        let mut live = [0i32; 8];
        for ((d, l), &s) in last.iter_mut().zip(live.iter_mut()).zip(x_tail.iter()) {
            *d = s;
            *l = -1;
        }
        let e = look_up8(
            bytemuck::cast(last),
            bytemuck::cast(live),
            threshold,
            max,
            table,
        );
        lo = _mm256_add_epi32(lo, _mm256_and_si256(e, low16));
        hi = _mm256_add_epi32(hi, _mm256_srli_epi32::<16>(e));
        let e: [i32; 8] = bytemuck::cast(e);
        for (d, &v) in x_tail.iter_mut().zip(&e) {
            *d = v;
        }
    }
    let lane_sum = |l: __m256i| -> i64 {
        bytemuck::cast::<__m256i, [i32; 8]>(l)
            .iter()
            .map(|&x| x as i64)
            .sum()
    };
    (lane_sum(hi) << 16) + lane_sum(lo)
}
