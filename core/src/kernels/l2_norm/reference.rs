//! The specification: per column, the exact sum of squares, then every output.

use super::L2NormPlan;
use crate::error::Result;
use crate::tensor::check_len;

/// Reference L2 normalization.
pub fn eval(plan: &L2NormPlan, input: &[i8], output: &mut [i8]) -> Result<()> {
    check_len(input.len(), plan.elements())?;
    check_len(output.len(), plan.elements())?;
    let (len, inner, zp) = (plan.len, plan.inner, plan.input_zero_point);
    for o in 0..plan.outer {
        for i in 0..inner {
            let at = |k: usize| (o * len + k) * inner + i;
            let p: i64 = (0..len)
                .map(|k| {
                    let a = (input[at(k)] as i32 - zp) as i64;
                    a * a
                })
                .sum();
            let inv = L2NormPlan::inverse_norm(p);
            for k in 0..len {
                output[at(k)] = L2NormPlan::output(input[at(k)] as i32 - zp, inv);
            }
        }
    }
    Ok(())
}
