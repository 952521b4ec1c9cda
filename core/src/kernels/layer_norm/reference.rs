//! The specification: per row the exact sum, the exact `V = Σ (C·a_i − S)²`, the inverse
//! standard deviation, every output.

use super::LayerNormPlan;
use crate::error::Result;
use crate::tensor::check_len;

/// Reference LayerNorm.
pub fn eval(plan: &LayerNormPlan<'_>, input: &[i8], output: &mut [i8]) -> Result<()> {
    let (r, c) = (plan.rows, plan.channels);
    check_len(input.len(), r * c)?;
    check_len(output.len(), r * c)?;
    let zp = plan.input_zero_point;
    for (x, y) in input.chunks_exact(c).zip(output.chunks_exact_mut(c)) {
        let s: i64 = x.iter().map(|&v| (v as i32 - zp) as i64).sum();
        let v: i64 = x
            .iter()
            .map(|&e| {
                let d = c as i64 * (e as i32 - zp) as i64 - s;
                d * d
            })
            .sum();
        let inv = plan.inverse_std(v);
        for (ch, (&e, o)) in x.iter().zip(y.iter_mut()).enumerate() {
            *o = plan.output(e as i32 - zp, s, inv, ch);
        }
    }
    Ok(())
}
