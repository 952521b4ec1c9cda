//! The specification: plain loops over output, tap and channel, every sample recomputed where
//! it is used. Never optimized.

use super::DeformPlan;
use crate::error::{Error, Result};

/// Reference deformable convolution (see the module docs for the arithmetic).
pub fn eval(
    plan: &DeformPlan<'_>,
    input: &[i8],
    offsets: &[i16],
    mask: Option<&[u8]>,
    output: &mut [i8],
) -> Result<()> {
    plan.check_io(input, offsets, mask, output)?;
    let (is, fs, os, p) = (plan.input, plan.filter, plan.output, plan.params);
    let bad = Error::ShapeMismatch;
    let out_per_group = fs.n.checked_div(p.groups).ok_or(Error::InvalidGroups)?;
    let ch_per_offset_group =
        is.c.checked_div(p.offset_groups)
            .ok_or(Error::InvalidGroups)?;
    for b in 0..os.n {
        for oy in 0..os.h {
            for ox in 0..os.w {
                for co in 0..os.c {
                    let g = co.checked_div(out_per_group).ok_or(bad)?;
                    let mut acc: i32 = 0;
                    for i in 0..fs.h {
                        for j in 0..fs.w {
                            for ci in 0..fs.c {
                                let c = g * fs.c + ci;
                                let og = c.checked_div(ch_per_offset_group).ok_or(bad)?;
                                let tap = plan.tap(offsets, mask, b, oy, ox, og, i, j);
                                let v = plan.sample(input, b, &tap, c);
                                let w =
                                    *plan.weights.get(fs.offset(co, i, j, ci)).ok_or(bad)? as i32;
                                acc += v * w;
                            }
                        }
                    }
                    *output.get_mut(os.offset(b, oy, ox, co)).ok_or(bad)? = plan.finish(acc, co);
                }
            }
        }
    }
    Ok(())
}
