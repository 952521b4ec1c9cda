//! `wide` fast path: channels in lanes — 16 int8 lanes for max, 8 i32 lanes for the average's sum;
//! the per-pixel division stays scalar (one count per pixel). Bit-identical to the reference.

use super::{PoolKind, PoolPlan};
use crate::error::Result;
use crate::kernels::simd_util::{chunk_at, part_mut, widen_i8x8_at};
use wide::{i32x8, i8x16};

/// Fast-path pooling.
pub fn eval(plan: &PoolPlan, input: &[i8], output: &mut [i8]) -> Result<()> {
    plan.check_io(input, output)?;
    let (is, os) = (plan.input, plan.output);
    let c = os.c;
    for b in 0..os.n {
        for oy in 0..os.h {
            for ox in 0..os.w {
                let (y0, y1, x0, x1) = plan.window(oy, ox);
                let out = part_mut(output, os.offset(b, oy, ox, 0), c);
                // Every window pixel's channel run (input reads go through `chunk_at` / `get`,
                // in bounds by the plan's window; see simd_util).
                let window =
                    || (y0..y1).flat_map(move |y| (x0..x1).map(move |x| is.offset(b, y, x, 0)));
                match plan.params.kind {
                    PoolKind::Max => {
                        let lo = i8x16::splat(plan.act_min as i8);
                        let hi = i8x16::splat(plan.act_max as i8);
                        let (o16, o_tail) = out.as_chunks_mut::<16>();
                        for (j, o) in o16.iter_mut().enumerate() {
                            let mut m = i8x16::splat(i8::MIN);
                            for base in window() {
                                if let Some(a) = chunk_at::<16, i8>(input, base + j * 16) {
                                    m = m.max(i8x16::from(*a));
                                }
                            }
                            *o = m.max(lo).min(hi).to_array();
                        }
                        for (i, o) in o_tail.iter_mut().enumerate() {
                            let ch = 16 * o16.len() + i;
                            let mut m = i8::MIN as i32;
                            for base in window() {
                                if let Some(&x) = input.get(base + ch) {
                                    m = m.max(x as i32);
                                }
                            }
                            *o = m.max(plan.act_min).min(plan.act_max) as i8;
                        }
                    }
                    PoolKind::Average => {
                        let count = ((y1 - y0) * (x1 - x0)) as i32;
                        let (o8, o_tail) = out.as_chunks_mut::<8>();
                        for (j, o) in o8.iter_mut().enumerate() {
                            let mut acc = i32x8::ZERO;
                            for base in window() {
                                acc += widen_i8x8_at(input, base + j * 8);
                            }
                            *o = acc.to_array().map(|s| plan.average(s, count));
                        }
                        for (i, o) in o_tail.iter_mut().enumerate() {
                            let ch = 8 * o8.len() + i;
                            let acc: i32 = window()
                                .map(|base| input.get(base + ch).map_or(0, |&x| x as i32))
                                .sum();
                            *o = plan.average(acc, count);
                        }
                    }
                }
            }
        }
    }
    Ok(())
}
