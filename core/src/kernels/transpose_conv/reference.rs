//! The specification: plain loops.

use super::TransposeConvPlan;
use crate::error::Result;

/// Reference transposed convolution.
pub fn eval(plan: &TransposeConvPlan<'_>, input: &[i8], output: &mut [i8]) -> Result<()> {
    plan.check_io(input, output)?;
    let (is, fs, os, p) = (plan.input, plan.filter, plan.output, plan.params);
    for b in 0..os.n {
        for oy in 0..os.h {
            for ox in 0..os.w {
                for co in 0..os.c {
                    let mut acc: i32 = 0;
                    for ky in 0..fs.h {
                        let Some(iy) = TransposeConvPlan::source(
                            oy,
                            ky,
                            p.padding.top,
                            p.stride_h,
                            p.dilation_h,
                            is.h,
                        ) else {
                            continue;
                        };
                        for kx in 0..fs.w {
                            let Some(ix) = TransposeConvPlan::source(
                                ox,
                                kx,
                                p.padding.left,
                                p.stride_w,
                                p.dilation_w,
                                is.w,
                            ) else {
                                continue;
                            };
                            for ci in 0..fs.c {
                                let x =
                                    input[is.offset(b, iy, ix, ci)] as i32 - plan.input_zero_point;
                                acc += x * plan.weights[fs.offset(co, ky, kx, ci)] as i32;
                            }
                        }
                    }
                    output[os.offset(b, oy, ox, co)] =
                        plan.requant.apply_biased(acc, plan.bias, co);
                }
            }
        }
    }
    Ok(())
}
