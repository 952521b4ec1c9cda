//! The deformable conv's sampling (step 4, module docs of `mod.rs`) on AVX2, for x86-64 builds
//! with AVX2 and without AVX-512 VNNI (which sample in `vnni.rs`), bit-identical to
//! [`super::DeformPlan::sample`]: sixteen channels a step, the four corners' rows sign-extended
//! to i16 and interleaved in pairs (`vpunpck{l,h}wd`), so one `vpmaddwd` against the broadcast
//! weight pair `(w_a, w_b)` adds two corners' products to eight channel sums. The zero point
//! comes out once per tap: `Σ w·(x − zp) = Σ w·x − zp·Σ w`. The portable sampler spent a
//! widening, a subtraction and a `vpmulld` per corner and eight channels.
//!
//! Bounds: `|x| ≤ 128` and `0 ≤ w ≤ 32 767` (the caller keeps a tap with a weight of 32 768 —
//! a whole pixel on one corner — on the portable sampler: it is no i16), so a pair sum is below
//! 2^23 and `Σ w·x`, `zp·Σ w` below 2^23 too: every i32 is exact, and the rounding shift is the
//! scalar one.

use crate::kernels::avx2_util::{pair_dword, widen16_at};
use core::arch::x86_64::*;

/// Samples of `run.len()` channels from four corner rows (`rows[i]` holds at least that many
/// channels; a corner that does not count has weight 0 and any row) with Q15 `weights` in
/// `0..=32 767`, in whole steps of sixteen channels. Returns the channels written (the caller
/// samples the rest); 0 where a row is short.
#[inline(always)]
pub(super) fn sample16(
    rows: [&[i8]; 4],
    weights: [i32; 4],
    zero_point: i32,
    run: &mut [i16],
) -> usize {
    // SAFETY: this module is compiled only for x86-64 builds that enable AVX2 (its cfg in
    // mod.rs): the target CPU has it.
    unsafe { sample16_avx2(rows, weights, zero_point, run) }
}

#[target_feature(enable = "avx2")]
fn sample16_avx2(rows: [&[i8]; 4], w: [i32; 4], zero_point: i32, run: &mut [i16]) -> usize {
    if rows.iter().any(|r| r.len() < run.len()) {
        return 0;
    }
    // The weight pairs `(w0, w1)` and `(w2, w3)` in every dword (each weight below 2^15).
    let (w01, w23) = (
        pair_dword(w[0] as i16, w[1] as i16),
        pair_dword(w[2] as i16, w[3] as i16),
    );
    // `zp·Σ w − 2^10`: subtracted, it takes the zero point out and adds the rounding half.
    let offset = _mm256_set1_epi32(zero_point * (w[0] + w[1] + w[2] + w[3]) - (1 << 10));
    let [r0, r1, r2, r3] = rows;
    let (chunks, _) = run.as_chunks_mut::<16>();
    for (i, out) in chunks.iter_mut().enumerate() {
        let at = 16 * i;
        let (a, b, c, d) = (
            widen16_at(r0, at),
            widen16_at(r1, at),
            widen16_at(r2, at),
            widen16_at(r3, at),
        );
        // Per 128-bit lane, `unpacklo` pairs channels 0..4 (8..12 in the high lane), `unpackhi`
        // channels 4..8 (12..16).
        let lo = _mm256_add_epi32(
            _mm256_madd_epi16(_mm256_unpacklo_epi16(a, b), w01),
            _mm256_madd_epi16(_mm256_unpacklo_epi16(c, d), w23),
        );
        let hi = _mm256_add_epi32(
            _mm256_madd_epi16(_mm256_unpackhi_epi16(a, b), w01),
            _mm256_madd_epi16(_mm256_unpackhi_epi16(c, d), w23),
        );
        let lo = _mm256_srai_epi32::<11>(_mm256_sub_epi32(lo, offset));
        let hi = _mm256_srai_epi32::<11>(_mm256_sub_epi32(hi, offset));
        // |v| ≤ 4 080 (module docs of `mod.rs`): the saturating pack keeps every value, and
        // per lane it puts `lo`'s four channels before `hi`'s, so the order is the channels'.
        *out = bytemuck::cast(_mm256_packs_epi32(lo, hi));
    }
    16 * chunks.len()
}
