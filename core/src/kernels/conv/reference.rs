//! The specification: plain loops, no cleverness, never optimized.

use super::{Conv2dPlan, ConvOut};
use crate::error::{Error, Result};

/// Reference convolution (see the module docs for the formula), int8 output.
pub fn eval(plan: &Conv2dPlan<'_>, input: &[i8], output: &mut [i8]) -> Result<()> {
    eval_generic(plan, input, output)
}

/// Reference i16-output convolution ([`super::Conv2dPlan::new_i16`]).
pub fn eval_i16(plan: &Conv2dPlan<'_>, input: &[i8], output: &mut [i16]) -> Result<()> {
    eval_generic(plan, input, output)
}

/// Reference convolution into either output type.
pub fn eval_generic<T: ConvOut>(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    output: &mut [T],
) -> Result<()> {
    plan.check_io(input, output)?;
    let (is, fs, os, p) = (plan.input, plan.filter, plan.output, plan.params);
    // Every index below is inside the buffers `check_io` and the plan checked; the look-ups are
    // fallible anyway so that this path, which i16 outputs run, links without a panic.
    let out_per_group = fs.n.checked_div(p.groups).ok_or(Error::InvalidGroups)?;
    let bad = Error::ShapeMismatch;
    for b in 0..os.n {
        for oy in 0..os.h {
            for ox in 0..os.w {
                for co in 0..os.c {
                    let g = co.checked_div(out_per_group).ok_or(bad)?;
                    let mut acc: i32 = 0;
                    for ky in 0..fs.h {
                        let iy =
                            (oy * p.stride_h + ky * p.dilation_h) as isize - p.padding.top as isize;
                        if iy < 0 || iy >= is.h as isize {
                            continue;
                        }
                        for kx in 0..fs.w {
                            let ix = (ox * p.stride_w + kx * p.dilation_w) as isize
                                - p.padding.left as isize;
                            if ix < 0 || ix >= is.w as isize {
                                continue;
                            }
                            for ci in 0..fs.c {
                                let x = *input
                                    .get(is.offset(b, iy as usize, ix as usize, g * fs.c + ci))
                                    .ok_or(bad)? as i32;
                                let w =
                                    *plan.weights.get(fs.offset(co, ky, kx, ci)).ok_or(bad)? as i32;
                                acc += (x - plan.input_zero_point) * w;
                            }
                        }
                    }
                    *output.get_mut(os.offset(b, oy, ox, co)).ok_or(bad)? =
                        T::finish(plan, acc, co);
                }
            }
        }
    }
    Ok(())
}
