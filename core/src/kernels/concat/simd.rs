//! Fast path: contiguous block copies (`copy_from_slice`, which the compiler turns into
//! vector moves) or one table lookup per byte. A `wide` version of a 256-entry lookup needs 16
//! byte shuffles and 16 blends per 16 bytes, slower than the scalar lookup it would replace, so
//! this path stays plain. Bit-identical to the reference.

use super::ConcatPlan;
use crate::error::Result;

/// Fast-path concat.
pub fn eval(plan: &ConcatPlan, inputs: &[&[i8]], output: &mut [i8]) -> Result<()> {
    plan.check_io(inputs, output)?;
    let (outer, _) = plan.blocks(0);
    let row: usize = (0..plan.count).map(|i| plan.blocks(i).1).sum();
    let mut col = 0;
    for (i, x) in inputs.iter().enumerate() {
        let (_, inner) = plan.blocks(i);
        for o in 0..outer {
            let dst = &mut output[o * row + col..o * row + col + inner];
            let src = &x[o * inner..(o + 1) * inner];
            match &plan.tables[i] {
                Some(t) => {
                    for (d, &s) in dst.iter_mut().zip(src) {
                        *d = t[s as u8 as usize];
                    }
                }
                None => dst.copy_from_slice(src),
            }
        }
        col += inner;
    }
    Ok(())
}
