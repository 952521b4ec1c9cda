//! The specification: per column, the exact sum of squares, then every output.

use super::L2NormPlan;
use crate::error::{Error, Result};
use crate::tensor::check_len;

/// Reference L2 normalization.
pub fn eval(plan: &L2NormPlan, input: &[i8], output: &mut [i8]) -> Result<()> {
    check_len(input.len(), plan.elements())?;
    check_len(output.len(), plan.elements())?;
    let (len, inner, zp) = (plan.len, plan.inner, plan.input_zero_point);
    // The plan and the length checks keep every index inside both buffers; the fallible
    // look-ups make that visible to the panic-free build.
    let get = |at: usize| {
        input
            .get(at)
            .map(|&v| v as i32 - zp)
            .ok_or(Error::ShapeMismatch)
    };
    for o in 0..plan.outer {
        for i in 0..inner {
            let at = |k: usize| (o * len + k) * inner + i;
            let mut p: i64 = 0;
            for k in 0..len {
                let a = get(at(k))? as i64;
                p += a * a;
            }
            let inv = L2NormPlan::inverse_norm(p);
            for k in 0..len {
                let a = get(at(k))?;
                *output.get_mut(at(k)).ok_or(Error::ShapeMismatch)? = L2NormPlan::output(a, inv);
            }
        }
    }
    Ok(())
}
