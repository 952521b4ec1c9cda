//! AVX-512 form of the depthwise convolution with channel multiplier 1 (`simd::depthwise_m1`'s
//! shape: `groups = in = out` channels, int8 out), compiled where the build has the VNNI tile
//! (`cfg(vnni512)`) and the double-rounding requantization. Bit-identical to
//! [`super::reference`].
//!
//! Sixteen channels per vector of i32 lanes, all of a pixel's in-bounds taps accumulated in one
//! register: `x − zp` (sign-extended bytes, |x − zp| ≤ 255) and the weight as an i32 lane whose
//! upper half is zero, so one `vpdpwssd` adds `(x − zp)·w + sign·0` — the exact product — per
//! lane and tap. At most 64 taps of 255·128, so the sum plus the bias is the reference's
//! wrapping accumulator exactly. The epilogue is the sixteen-lane double-rounding requantization
//! (`avx512_util::requantize`) from per-call channel tables. The last `c mod 16` channels take
//! the portable path's per-channel arithmetic.
//!
//! Why: the portable path's eight i32 lanes of `i16 × i16` products and its per-lane
//! requantization ran the 3×3 256-channel layer at 128×128 in 11.6 ms, half ONNX Runtime's
//! int8 speed.

use super::Conv2dPlan;
use crate::kernels::avx512_util::{requantize, splat};
use core::arch::x86_64::*;

/// Most channels the per-call tables (on the stack) hold.
const MAX_CHANNELS: usize = 1024;

/// The channel tables of one call: bias, multiplier and shift, as vectors of sixteen channels.
/// (As i32 arrays read through `bytemuck::cast` of a copied chunk, every read went through two
/// 32-byte stack stores and a 64-byte load, a store-forwarding stall: a fifth of the samples.)
struct Tables {
    bias: [__m512i; MAX_CHANNELS / 16],
    mult: [__m512i; MAX_CHANNELS / 16],
    shift: [__m512i; MAX_CHANNELS / 16],
}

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
    let c = plan.filter.n;
    let zero: __m512i = bytemuck::Zeroable::zeroed();
    let mut tables = Tables {
        bias: [zero; MAX_CHANNELS / 16],
        mult: [zero; MAX_CHANNELS / 16],
        shift: [zero; MAX_CHANNELS / 16],
    };
    for co in 0..c {
        let (m, s) = plan.requant.channel(co);
        let b = plan.bias.and_then(|b| b.get(co)).copied().unwrap_or(0);
        for (t, v) in [
            (&mut tables.bias, b),
            (&mut tables.mult, m),
            (&mut tables.shift, s),
        ] {
            if let Some(d) = bytemuck::cast_slice_mut::<__m512i, i32>(t).get_mut(co) {
                *d = v;
            }
        }
    }
    // SAFETY: this module is compiled only under `cfg(vnni512)`, which core/build.rs sets only
    // when the whole build enables avx512f, avx512bw and avx512vnni: the CPU has them.
    unsafe { pixels(plan, input, output, wt, &tables) };
    true
}

/// Every output pixel ([`super::simd::depthwise_walk`]): sixteen channels at a time
/// ([`blocks_of`]), then the last `c mod 16`.
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn pixels(plan: &Conv2dPlan<'_>, input: &[i8], output: &mut [i8], wt: &[i32], t: &Tables) {
    let blocks = plan.filter.n / 16;
    super::simd::depthwise_walk(plan, output, |taps_here, origin, out| {
        let (o16, tail) = out.as_chunks_mut::<16>();
        // Four blocks at a time (four independent `vpdpwssd` chains: one chain per block left
        // the loop waiting on the instruction's latency, 11.5 ms for 3×3 256 at 128×128), then
        // one at a time.
        let mut quads = o16.chunks_exact_mut(4);
        let mut j = 0;
        for o in quads.by_ref() {
            if let Ok(o) = <&mut [[i8; 16]; 4]>::try_from(o) {
                *o = blocks_of::<4>(plan, input, wt, t, (taps_here, origin), 16 * j);
            }
            j += 4;
        }
        for o in quads.into_remainder() {
            let [y] = blocks_of::<1>(plan, input, wt, t, (taps_here, origin), 16 * j);
            *o = y;
            j += 1;
        }
        // The last c mod 16 channels one by one (the reference's arithmetic).
        super::simd::depthwise_tail(plan, input, wt, (taps_here, origin), 16 * blocks, tail);
    });
}

/// Channels `co .. co + 16·B` of one pixel from its in-bounds taps (`(tap, input offset from
/// origin)`): `B` accumulators, each tap's `B` input and weight vectors, then the epilogue.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn blocks_of<const B: usize>(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    wt: &[i32],
    t: &Tables,
    (taps, origin): (&[(usize, usize)], usize),
    co: usize,
) -> [[i8; 16]; B] {
    let c = plan.filter.n;
    let zp = splat(plan.input_zero_point);
    let rq = &plan.requant;
    let zero: __m512i = bytemuck::Zeroable::zeroed();
    let table =
        |tab: &[__m512i], b: usize| -> __m512i { tab.get(co / 16 + b).copied().unwrap_or(zero) };
    let mut acc: [__m512i; B] = core::array::from_fn(|b| table(&t.bias, b));
    for &(tap, rel) in taps {
        let base = origin + rel;
        // The pixel's `16·B` channels and the tap's weights, checked once per tap.
        let (Some(x), Some(w)) = (
            input.get(base + co..base + co + 16 * B),
            wt.get(tap * c + co..tap * c + co + 16 * B),
        ) else {
            continue;
        };
        let (x, _) = x.as_chunks::<16>();
        let (w, _) = w.as_chunks::<16>();
        for ((a, x), w) in acc.iter_mut().zip(x).zip(w) {
            let x = _mm512_sub_epi32(_mm512_cvtepi8_epi32(bytemuck::cast(*x)), zp);
            *a = _mm512_dpwssd_epi32(*a, x, bytemuck::cast(*w));
        }
    }
    core::array::from_fn(|b| {
        let y = requantize(
            acc[b],
            table(&t.mult, b),
            table(&t.shift, b),
            rq.output_zero_point,
            rq.act_min,
            rq.act_max,
        );
        bytemuck::cast(_mm512_cvtepi32_epi8(y))
    })
}
