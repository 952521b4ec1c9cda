//! `wide` fast path: the output is walked in channel rows; where both inputs are contiguous
//! along the row (same channel count) eight lanes run the fixed-point pipeline at once with
//! [`mbqm_x8`]; a side broadcast along channels is splatted; the row tail runs the scalar element.

use super::{BinaryOp, BinaryPlan};
use crate::error::Result;
use crate::kernels::simd_util::{mbqm_x8, widen_i8x8_to_i32};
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
                let ra = &a[ia..ia + sa.c];
                let rb = &b[ib..ib + sb.c];
                let out = &mut output[ob..ob + c];
                let lanes = |r: &[i8], j: usize| -> i32x8 {
                    if r.len() == 1 {
                        i32x8::splat(r[0] as i32)
                    } else {
                        widen_i8x8_to_i32(&r[j * 8..j * 8 + 8])
                    }
                };
                for j in 0..full {
                    let v = lanes_op(plan, lanes(ra, j), lanes(rb, j)).to_array();
                    for (d, &s) in out[j * 8..j * 8 + 8].iter_mut().zip(&v) {
                        *d = s as i8;
                    }
                }
                for k in full * 8..c {
                    out[k] = plan.element(ra[pick(ra.len(), k)], rb[pick(rb.len(), k)]);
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
