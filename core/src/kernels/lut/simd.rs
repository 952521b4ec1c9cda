//! Fast path: the lookup unrolled by 16 over exact chunks (no bounds checks survive). A `wide`
//! byte-shuffle version of a 256-entry table costs 16 shuffles and 16 blends per 16 bytes, more
//! than the scalar lookups it replaces, so none is used. Bit-identical to the reference.

use super::LutPlan;
use crate::error::Result;
use crate::tensor::check_len;

/// Fast-path table lookup.
pub fn eval(plan: &LutPlan, input: &[i8], output: &mut [i8]) -> Result<()> {
    check_len(output.len(), input.len())?;
    let t = &plan.table;
    let mut oc = output.chunks_exact_mut(16);
    let mut ic = input.chunks_exact(16);
    for (o, i) in (&mut oc).zip(&mut ic) {
        for k in 0..16 {
            o[k] = t[i[k] as u8 as usize];
        }
    }
    for (o, &i) in oc.into_remainder().iter_mut().zip(ic.remainder()) {
        *o = t[i as u8 as usize];
    }
    Ok(())
}
