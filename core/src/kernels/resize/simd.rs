//! `wide` fast path: coordinates once per row / column, channels in eight i32 lanes for the
//! bilinear weights, row copies for nearest. Bit-identical to the reference.

use super::{round_20, ResizeMethod, ResizePlan};
use crate::error::Result;
use crate::kernels::simd_util::{part, part_mut, widen_i8x8_at};
use wide::i32x8;

/// Fast-path resize.
pub fn eval(plan: &ResizePlan, input: &[i8], output: &mut [i8]) -> Result<()> {
    plan.check_io(input, output)?;
    let (is, os) = (plan.input, plan.output);
    let c = os.c;
    for b in 0..os.n {
        for y in 0..os.h {
            for x in 0..os.w {
                let out = part_mut(output, os.offset(b, y, x, 0), c);
                match plan.method {
                    ResizeMethod::Nearest => {
                        let iy = plan.nearest(y, is.h, os.h);
                        let ix = plan.nearest(x, is.w, os.w);
                        let src = part(input, is.offset(b, iy, ix, 0), c);
                        for (d, &s) in out.iter_mut().zip(src) {
                            *d = s;
                        }
                    }
                    ResizeMethod::Bilinear => {
                        let ly = plan.lerp_y(y);
                        let lx = plan.lerp_x(x);
                        let dy = ly.pos - (1 << 10) * ly.lo as i32;
                        let dx = lx.pos - (1 << 10) * lx.lo as i32;
                        let w = [
                            ((1 << 10) - dy) * ((1 << 10) - dx),
                            dy * ((1 << 10) - dx),
                            ((1 << 10) - dy) * dx,
                            dy * dx,
                        ];
                        // The four corners' channel runs (in bounds by the plan's coordinates;
                        // `run` makes a wrong one empty instead of a panic).
                        let corners = [
                            part(input, is.offset(b, ly.lo, lx.lo, 0), c),
                            part(input, is.offset(b, ly.hi, lx.lo, 0), c),
                            part(input, is.offset(b, ly.lo, lx.hi, 0), c),
                            part(input, is.offset(b, ly.hi, lx.hi, 0), c),
                        ];
                        let (o8, o_tail) = out.as_chunks_mut::<8>();
                        for (j, o) in o8.iter_mut().enumerate() {
                            let mut s = i32x8::ZERO;
                            for (corner, &wk) in corners.iter().zip(&w) {
                                s += widen_i8x8_at(corner, j * 8) * i32x8::splat(wk);
                            }
                            *o = s.to_array().map(round_20);
                        }
                        for (i, o) in o_tail.iter_mut().enumerate() {
                            let ch = 8 * o8.len() + i;
                            let mut s = 0i32;
                            for (corner, &wk) in corners.iter().zip(&w) {
                                s += corner.get(ch).map_or(0, |&x| x as i32) * wk;
                            }
                            *o = round_20(s);
                        }
                    }
                }
            }
        }
    }
    Ok(())
}
