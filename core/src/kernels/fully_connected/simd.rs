//! `wide` fast path: each left-hand row, offset by its zero point, is widened once to an i16 row
//! padded to 16, then dotted (`pmaddwd`) with four right-hand rows at a time. Bit-identical to
//! the reference: exact integer sums in another order.

use super::MatMulPlan;
use crate::error::{Error, Result};
use crate::kernels::simd_util::{dot_rows, part, part_mut, take_scratch};
use crate::tensor::check_scratch;

/// Fast-path batched matmul.
pub fn eval_matmul(
    plan: &MatMulPlan<'_>,
    lhs: &[i8],
    rhs: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    plan.check_io(lhs, rhs, output)?;
    check_scratch(scratch.len(), plan.scratch_bytes)?;
    let s = plan.shape;
    let d = s.depth;
    let d_pad = d.div_ceil(16) * 16;
    let have = scratch.len();
    let (row, _) = take_scratch::<i16>(scratch, d_pad).ok_or(Error::ScratchTooSmall {
        needed: plan.scratch_bytes,
        actual: have,
    })?;
    row.fill(0);
    let finish = |d: &mut i8, acc: i32, u: usize| *d = plan.requant.apply_biased(acc, plan.bias, u);
    let (units, rows) = (s.units, s.rows);
    for b in 0..s.batches {
        // Every run is in bounds by `check_io`; `run` keeps the accesses panic-free.
        let rb = part(rhs, b * units * d, units * d);
        for r in 0..rows {
            let at = b * rows + r;
            for (dst, &x) in row.iter_mut().zip(part(lhs, at * d, d)) {
                *dst = (x as i32 - plan.lhs_zero_point) as i16;
            }
            let out = part_mut(output, at * units, units);
            dot_rows(
                row,
                plan.rhs_zero_point,
                rb.chunks_exact(d.max(1)),
                out,
                finish,
            );
        }
    }
    Ok(())
}
