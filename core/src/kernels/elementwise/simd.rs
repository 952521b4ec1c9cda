//! `wide` fast path: the output is walked in channel rows; where both inputs are contiguous
//! along the row (same channel count) eight lanes run the fixed-point pipeline at once with
//! [`mbqm_x8`]; a side broadcast along channels is splatted; the row tail runs the scalar element.
//!
//! Add: each input's rescaled addend `MBQM((x − zp)·2^20, M_i)` depends on one int8 value, so
//! the 256 of each side are computed once per call by the scalar element's own functions and
//! looked up; only the output `MBQM` runs per element (one multiply of three).

use super::{AddParams, BinaryOp, BinaryPlan};
use crate::error::Result;
use crate::kernels::simd_util::{mbqm_x8, part, part_mut, widen_i8x8_at};
use wide::i32x8;

/// An add's rescaled addends of every int8 value, per input (index `x + 128`).
struct Addends {
    a: [i32; 256],
    b: [i32; 256],
}

impl Addends {
    fn new(p: &AddParams) -> Self {
        use crate::fixed::multiply_by_quantized_multiplier_smaller_than_one as mbqm1;
        let mut t = Addends {
            a: [0; 256],
            b: [0; 256],
        };
        for (i, (a, b)) in t.a.iter_mut().zip(t.b.iter_mut()).enumerate() {
            let x = i as i32 - 128;
            // As `BinaryPlan::element`: |x − zp| ≤ 255, so the shift by 20 cannot overflow.
            *a = mbqm1(
                (p.input1_offset + x) * (1 << p.left_shift),
                p.input1_multiplier,
                p.input1_shift,
            );
            *b = mbqm1(
                (p.input2_offset + x) * (1 << p.left_shift),
                p.input2_multiplier,
                p.input2_shift,
            );
        }
        t
    }
}

/// Eight looked-up addends of `r` from lane `8j` (or its one value splatted).
#[inline(always)]
fn addend_lanes(table: &[i32; 256], r: &[i8], j: usize) -> i32x8 {
    let at = |x: i8| table[(x as i32 + 128) as usize & 255];
    match r {
        [x] => i32x8::splat(at(*x)),
        _ => {
            let mut v = [0i32; 8];
            if let Some(c) = r.get(8 * j..8 * j + 8) {
                for (d, &x) in v.iter_mut().zip(c) {
                    *d = at(x);
                }
            }
            i32x8::from(v)
        }
    }
}

/// Fast-path binary op.
pub fn eval(plan: &BinaryPlan, a: &[i8], b: &[i8], output: &mut [i8]) -> Result<()> {
    plan.check_io(a, b, output)?;
    let addends = match plan.op {
        BinaryOp::Add(p) => Some(Addends::new(&p)),
        BinaryOp::Mul(_) => None,
    };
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
                    let v = match (&addends, plan.op) {
                        (Some(t), BinaryOp::Add(p)) => {
                            let sum = addend_lanes(&t.a, ra, j) + addend_lanes(&t.b, rb, j);
                            let raw = mbqm_x8(sum, p.output_multiplier, p.output_shift)
                                + i32x8::splat(p.output_offset);
                            raw.max(i32x8::splat(plan.act_min))
                                .min(i32x8::splat(plan.act_max))
                        }
                        _ => lanes_op(plan, lanes(ra, j), lanes(rb, j)),
                    };
                    *o = v.to_array().map(|s| s as i8);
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
