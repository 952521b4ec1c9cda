//! The specification: one lookup per element.

use super::LutPlan;
use crate::error::Result;
use crate::tensor::check_len;

/// Reference table lookup.
pub fn eval(plan: &LutPlan, input: &[i8], output: &mut [i8]) -> Result<()> {
    check_len(output.len(), input.len())?;
    for i in 0..input.len() {
        output[i] = plan.table[input[i] as u8 as usize];
    }
    Ok(())
}
