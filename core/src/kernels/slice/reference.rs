//! The slice's specification, one element at a time.

use super::SlicePlan;
use crate::error::{Error, Result};
use crate::tensor::check_len;

/// `y[n, h, w, c] = x[n + b_n, h + b_h, w + b_w, c + b_c]`.
pub fn eval(plan: &SlicePlan, x: &[i8], y: &mut [i8]) -> Result<()> {
    check_len(x.len(), plan.input.elements()?)?;
    check_len(y.len(), plan.output.elements()?)?;
    let (i, o, b) = (plan.input, plan.output, plan.begin);
    let mut k = 0;
    for n in 0..o.n {
        for h in 0..o.h {
            for w in 0..o.w {
                for c in 0..o.c {
                    let at = (((n + b[0]) * i.h + h + b[1]) * i.w + w + b[2]) * i.c + c + b[3];
                    *y.get_mut(k).ok_or(Error::ShapeMismatch)? =
                        *x.get(at).ok_or(Error::ShapeMismatch)?;
                    k += 1;
                }
            }
        }
    }
    Ok(())
}
