//! `wide` fast path: the output is walked in channel rows; where both inputs are contiguous
//! along the row (same channel count) eight lanes run the fixed-point pipeline at once with
//! [`mbqm_x8`]; a side broadcast along channels is splatted; the row tail runs the scalar element.

use super::{BinaryOp, BinaryPlan};
use crate::error::Result;
use crate::kernels::simd_util::{mbqm_x8, part, part_mut, widen_i8x8_at};
use wide::i32x8;

/// Fast-path binary op.
pub fn eval(plan: &BinaryPlan, a: &[i8], b: &[i8], output: &mut [i8]) -> Result<()> {
    plan.check_io(a, b, output)?;
    let (sa, sb, so) = (plan.a, plan.b, plan.output);
    let pick = |d: usize, i: usize| if d == 1 { 0 } else { i };
    let c = so.c;
    let full = c / 8;
    for n in 0..so.n {
        for y in 0..so.h {
            for x in 0..so.w {
                let ia = sa.offset(pick(sa.n, n), pick(sa.h, y), pick(sa.w, x), 0);
                let ib = sb.offset(pick(sb.n, n), pick(sb.h, y), pick(sb.w, x), 0);
                let ob = so.offset(n, y, x, 0);
                let ra = part(a, ia, sa.c);
                let rb = part(b, ib, sb.c);
                let lanes = |r: &[i8], j: usize| -> i32x8 {
                    match r {
                        [x] => i32x8::splat(*x as i32),
                        _ => widen_i8x8_at(r, j * 8),
                    }
                };
                let (o8, o_tail) = part_mut(output, ob, c).as_chunks_mut::<8>();
                for (j, o) in o8.iter_mut().enumerate() {
                    *o = lanes_op(plan, lanes(ra, j), lanes(rb, j))
                        .to_array()
                        .map(|s| s as i8);
                }
                // A side of length 1 is broadcast along the row; `get` keeps the tail in bounds.
                let at = |r: &[i8], k: usize| r.get(pick(r.len(), k)).copied().unwrap_or(0);
                for (i, o) in o_tail.iter_mut().enumerate() {
                    let k = full * 8 + i;
                    *o = plan.element(at(ra, k), at(rb, k));
                }
            }
        }
    }
    Ok(())
}

#[inline(always)]
fn lanes_op(plan: &BinaryPlan, x1: i32x8, x2: i32x8) -> i32x8 {
    let raw = match plan.op {
        BinaryOp::Add(p) => {
            let a = (x1 + i32x8::splat(p.input1_offset)) << p.left_shift;
            let b = (x2 + i32x8::splat(p.input2_offset)) << p.left_shift;
            let a = mbqm_x8(a, p.input1_multiplier, p.input1_shift);
            let b = mbqm_x8(b, p.input2_multiplier, p.input2_shift);
            mbqm_x8(a + b, p.output_multiplier, p.output_shift) + i32x8::splat(p.output_offset)
        }
        BinaryOp::Mul(p) => {
            let prod = (x1 + i32x8::splat(p.input1_offset)) * (x2 + i32x8::splat(p.input2_offset));
            mbqm_x8(prod, p.output_multiplier, p.output_shift) + i32x8::splat(p.output_offset)
        }
    };
    raw.max(i32x8::splat(plan.act_min))
        .min(i32x8::splat(plan.act_max))
}
