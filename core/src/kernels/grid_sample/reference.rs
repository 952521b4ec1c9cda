//! The specification: plain loops over the tap table.

use super::{GridSamplePlan, GridTap};
use crate::error::Result;

/// Reference grid sample.
pub fn eval(plan: &GridSamplePlan<'_>, input: &[i8], output: &mut [i8]) -> Result<()> {
    plan.check_io(input, output)?;
    let (is, os) = (plan.input, plan.output);
    let plane = is.h * is.w;
    for b in 0..os.n {
        for (p, tap) in plan.taps.iter().enumerate() {
            for c in 0..os.c {
                let mut acc: i32 = 0;
                for k in 0..4 {
                    if tap.index[k] == GridTap::OUTSIDE {
                        continue;
                    }
                    let x = input[(b * plane + tap.index[k] as usize) * is.c + c] as i32;
                    acc += tap.weight[k] as i32 * (x - plan.input_zero_point);
                }
                output[(b * os.h * os.w + p) * os.c + c] = plan.finish(acc);
            }
        }
    }
    Ok(())
}
