//! AVX-512 F lanes for add and mul where neither input broadcasts (compiled only when the whole
//! build enables `avx512f` and double rounding is selected): the scalar element's whole
//! fixed-point pipeline on sixteen lanes, bit-identical to [`super::reference`].
//!
//! Why: on eight-lane `wide` vectors each `MBQM` is an emulated pair of `vpmuldq` per half, so
//! add ran from 256-entry addend tables instead, and their scalar look-ups (two loads and two
//! lane inserts per value) were the cost: 1.1 ns per value on the model's 100×100×48 skip add.
//! Here the three `MBQM`s of an add are each two `vpmuldq` on sixteen lanes, in one rounding
//! where the shift is a right shift (`avx512_util::mbqm_uniform`), inputs widen with one
//! `vpmovsxbd` and outputs narrow with one `vpmovsdb`.
//!
//! Every intrinsic is a value operation (vectors come from and go to arrays by `bytemuck`
//! casts; no pointer is read), safe inside `#[target_feature(enable = "avx512f")]` functions.
//! The one `unsafe` is the call into them from [`run_full`], compiled without the attribute.

use super::{BinaryOp, BinaryPlan};
use crate::kernels::avx512_util::{mbqm_uniform, splat, Lanes};
use core::arch::x86_64::*;

/// The op on sixteen values of each input, clamped, as int8.
#[inline]
#[target_feature(enable = "avx512f")]
fn chunk(plan: &BinaryPlan, a: [i8; 16], b: [i8; 16]) -> [i8; 16] {
    let x1 = _mm512_cvtepi8_epi32(bytemuck::cast(a));
    let x2 = _mm512_cvtepi8_epi32(bytemuck::cast(b));
    let raw = match plan.op {
        BinaryOp::Add(p) => {
            // |x − zp| ≤ 255 and left_shift ≤ 20 (plan): the shift cannot overflow.
            let a = _mm512_add_epi32(x1, splat(p.input1_offset));
            let b = _mm512_add_epi32(x2, splat(p.input2_offset));
            let ls = _mm_cvtsi32_si128(p.left_shift);
            let (a, b) = (_mm512_sll_epi32(a, ls), _mm512_sll_epi32(b, ls));
            let a = mbqm_uniform(a, p.input1_multiplier, p.input1_shift);
            let b = mbqm_uniform(b, p.input2_multiplier, p.input2_shift);
            let sum = _mm512_add_epi32(a, b);
            let out = mbqm_uniform(sum, p.output_multiplier, p.output_shift);
            _mm512_add_epi32(out, splat(p.output_offset))
        }
        BinaryOp::Mul(p) => {
            let a = _mm512_add_epi32(x1, splat(p.input1_offset));
            let b = _mm512_add_epi32(x2, splat(p.input2_offset));
            let prod = _mm512_mullo_epi32(a, b);
            let out = mbqm_uniform(prod, p.output_multiplier, p.output_shift);
            _mm512_add_epi32(out, splat(p.output_offset))
        }
    };
    let v: Lanes = _mm512_min_epi32(
        _mm512_max_epi32(raw, splat(plan.act_min)),
        splat(plan.act_max),
    );
    // Saturating narrow; the lanes are already in [−128, 127].
    bytemuck::cast(_mm512_cvtsepi32_epi8(v))
}

/// Sixteen values at a time over inputs as long as the output; the rest by the scalar element.
#[target_feature(enable = "avx512f")]
fn run_lanes(plan: &BinaryPlan, a: &[i8], b: &[i8], out: &mut [i8]) {
    let (a16, _) = a.as_chunks::<16>();
    let (b16, _) = b.as_chunks::<16>();
    let (o16, o_tail) = out.as_chunks_mut::<16>();
    for ((o, &x), &y) in o16.iter_mut().zip(a16).zip(b16) {
        *o = chunk(plan, x, y);
    }
    let done = 16 * o16.len();
    let (ta, tb) = (a.get(done..).unwrap_or(&[]), b.get(done..).unwrap_or(&[]));
    for ((o, &x), &y) in o_tail.iter_mut().zip(ta).zip(tb) {
        *o = plan.element(x, y);
    }
}

/// The op over a run where both inputs are as long as the output ([`run_lanes`]).
pub(super) fn run_full(plan: &BinaryPlan, a: &[i8], b: &[i8], out: &mut [i8]) {
    // SAFETY: this module is compiled only when the build enables `avx512f`
    // (`cfg(target_feature = "avx512f")` in `elementwise/mod.rs`), so the CPU running it has
    // the feature; `run_lanes` reads its slices through safe indexing only.
    unsafe { run_lanes(plan, a, b, out) }
}
