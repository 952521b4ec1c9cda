//! Fast path: contiguous block copies (element loops the compiler turns into vector moves) or one table lookup per byte. A `wide` version of a 256-entry lookup needs 16
//! byte shuffles and 16 blends per 16 bytes, slower than the scalar lookup it would replace, so
//! this path stays plain. Bit-identical to the reference.

use super::ConcatPlan;
use crate::error::Result;
use crate::kernels::simd_util::{part, part_mut};

/// Fast-path concat.
pub fn eval(plan: &ConcatPlan, inputs: &[&[i8]], output: &mut [i8]) -> Result<()> {
    plan.check_io(inputs, output)?;
    let (outer, _) = plan.blocks(0);
    let row: usize = (0..plan.count).map(|i| plan.blocks(i).1).sum();
    let mut col = 0;
    for (i, x) in inputs.iter().enumerate() {
        let (_, inner) = plan.blocks(i);
        for o in 0..outer {
            // In bounds by `check_io`; `run` keeps the copies panic-free.
            let dst = part_mut(output, o * row + col, inner);
            let src = part(x, o * inner, inner);
            match plan.tables.get(i) {
                Some(Some(t)) => {
                    for (d, &s) in dst.iter_mut().zip(src) {
                        *d = t[s as u8 as usize];
                    }
                }
                _ => {
                    for (d, &s) in dst.iter_mut().zip(src) {
                        *d = s;
                    }
                }
            }
        }
        col += inner;
    }
    Ok(())
}
