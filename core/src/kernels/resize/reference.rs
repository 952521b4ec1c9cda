//! The specification: plain loops.

use super::{ResizeMethod, ResizePlan};
use crate::error::Result;

/// Reference resize.
pub fn eval(plan: &ResizePlan, input: &[i8], output: &mut [i8]) -> Result<()> {
    plan.check_io(input, output)?;
    let (is, os) = (plan.input, plan.output);
    for b in 0..os.n {
        for y in 0..os.h {
            for x in 0..os.w {
                for c in 0..os.c {
                    let v = match plan.method {
                        ResizeMethod::Nearest => {
                            let iy = plan.nearest(y, is.h, os.h);
                            let ix = plan.nearest(x, is.w, os.w);
                            input[is.offset(b, iy, ix, c)]
                        }
                        ResizeMethod::Bilinear => {
                            let ly = plan.lerp_y(y);
                            let lx = plan.lerp_x(x);
                            ResizePlan::bilinear_value(
                                input[is.offset(b, ly.lo, lx.lo, c)],
                                input[is.offset(b, ly.hi, lx.lo, c)],
                                input[is.offset(b, ly.lo, lx.hi, c)],
                                input[is.offset(b, ly.hi, lx.hi, c)],
                                ly,
                                lx,
                            )
                        }
                    };
                    output[os.offset(b, y, x, c)] = v;
                }
            }
        }
    }
    Ok(())
}
