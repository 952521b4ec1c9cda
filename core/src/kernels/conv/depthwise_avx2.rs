//! AVX2 form of the depthwise convolution with channel multiplier 1 (`simd::depthwise_m1`'s
//! shape: `groups = in = out` channels, int8 out), compiled with the AVX2 conv tile
//! (`cfg(avx2_conv)`). Bit-identical to [`super::reference`].
//!
//! Eight channels per vector of i32 lanes, all of a pixel's in-bounds taps accumulated in one
//! register, four registers (32 channels) at a time for independent chains: `x − zp`
//! (sign-extended bytes, |x − zp| ≤ 255, so its lane's upper i16 half is its sign) against the
//! weight as an i32 lane whose upper half is zero, so one `vpmaddwd` gives `(x − zp)·w + sign·0`,
//! the exact product, per lane and tap. At most 64 taps of 255·128 (`MAX_DW_TAPS`), so the sum
//! plus the bias is the reference's wrapping accumulator exactly. The epilogue is the AVX2
//! tile's (`avx2::finish`, its per-call channel tables). The last `c mod 8` channels take the
//! portable path's per-channel arithmetic.
//!
//! Why: the portable path ran the 3×3 256-channel bench layer at 128×128 in 15.2 ms on an AMD
//! EPYC Zen 3, 0.40× ONNX Runtime's u8 × s8 (per-lane channel look-ups in its requantization,
//! i16 products widened per tap).

use super::avx2::{finish, EpilogueTables, MAX_CHANNELS};
use super::Conv2dPlan;
use core::arch::x86_64::*;

/// The whole call (`true`), or `false` (nothing written) where this path does not take the plan:
/// more than [`MAX_CHANNELS`] channels or [`super::simd::MAX_DW_TAPS`] taps, or a scratch too small for the
/// `[tap][channel]` i32 weights (the plan's `scratch_bytes` holds them).
pub(super) fn eval(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> bool {
    let Some(wt) = super::simd::depthwise_weights_i32(plan, MAX_CHANNELS, scratch) else {
        return false;
    };
    let tables = EpilogueTables::new(plan);
    // SAFETY: this module is compiled only under `cfg(avx2_conv)`, which core/build.rs sets only
    // when the whole build enables avx2: the CPU has it. `pixels` reads and writes through
    // bounds-checked slices only.
    unsafe { pixels(plan, input, output, wt, &tables) };
    true
}

/// Every output pixel ([`super::simd::depthwise_walk`]): eight channels at a time
/// ([`blocks_of`]), four blocks at a time for independent chains, then the last `c mod 8`.
#[target_feature(enable = "avx2")]
fn pixels(plan: &Conv2dPlan<'_>, input: &[i8], output: &mut [i8], wt: &[i32], t: &EpilogueTables) {
    let blocks = plan.filter.n / 8;
    super::simd::depthwise_walk(plan, output, |taps, origin, out| {
        let (whole, tail) = out.split_at_mut((8 * blocks).min(out.len()));
        let mut quads = whole.chunks_exact_mut(32);
        let mut co = 0;
        for o in quads.by_ref() {
            let sums = blocks_of::<4>(plan, input, wt, (taps, origin), co);
            finish(plan, t, co, &sums, o);
            co += 32;
        }
        for o in quads.into_remainder().chunks_exact_mut(8) {
            let sums = blocks_of::<1>(plan, input, wt, (taps, origin), co);
            finish(plan, t, co, &sums, o);
            co += 8;
        }
        super::simd::depthwise_tail(plan, input, wt, (taps, origin), 8 * blocks, tail);
    });
}

/// The sums (bias not added) of channels `co .. co + 8·B` of one pixel from its in-bounds taps
/// (`(tap, input offset from origin)`): `B` accumulators, each tap's `B` input and weight
/// vectors.
#[inline]
#[target_feature(enable = "avx2")]
fn blocks_of<const B: usize>(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    wt: &[i32],
    (taps, origin): (&[(usize, usize)], usize),
    co: usize,
) -> [__m256i; B] {
    let c = plan.filter.n;
    let zp = _mm256_set1_epi32(plan.input_zero_point);
    let mut acc = [_mm256_setzero_si256(); B];
    for &(tap, rel) in taps {
        let base = origin + rel;
        // The pixel's `8·B` channels and the tap's weights, checked once per tap.
        let (Some(x), Some(w)) = (
            input.get(base + co..base + co + 8 * B),
            wt.get(tap * c + co..tap * c + co + 8 * B),
        ) else {
            continue;
        };
        let (x, _) = x.as_chunks::<8>();
        let (w, _) = w.as_chunks::<8>();
        for ((a, x), w) in acc.iter_mut().zip(x).zip(w) {
            let bytes = _mm_cvtsi64_si128(i64::from_le_bytes(bytemuck::cast(*x)));
            let x = _mm256_sub_epi32(_mm256_cvtepi8_epi32(bytes), zp);
            *a = _mm256_add_epi32(*a, _mm256_madd_epi16(x, bytemuck::cast(*w)));
        }
    }
    acc
}
