//! The pad's specification, one output element at a time.

use super::PadPlan;
use crate::error::{Error, Result};
use crate::tensor::check_len;

/// `y[n, h, w, c] = x[n − b_n, h − b_h, w − b_w, c − b_c]` inside `x`, else the fill.
pub fn eval(plan: &PadPlan, x: &[i8], y: &mut [i8]) -> Result<()> {
    check_len(x.len(), plan.input.elements()?)?;
    check_len(y.len(), plan.output.elements()?)?;
    let (i, o, b) = (plan.input, plan.output, plan.before);
    let inside = |v: usize, b: usize, len: usize| v.checked_sub(b).filter(|&u| u < len);
    let mut k = 0;
    for n in 0..o.n {
        for h in 0..o.h {
            for w in 0..o.w {
                for c in 0..o.c {
                    let src = match (
                        inside(n, b[0], i.n),
                        inside(h, b[1], i.h),
                        inside(w, b[2], i.w),
                        inside(c, b[3], i.c),
                    ) {
                        (Some(n), Some(h), Some(w), Some(c)) => *x
                            .get(((n * i.h + h) * i.w + w) * i.c + c)
                            .ok_or(Error::ShapeMismatch)?,
                        _ => plan.fill,
                    };
                    *y.get_mut(k).ok_or(Error::ShapeMismatch)? = src;
                    k += 1;
                }
            }
        }
    }
    Ok(())
}
