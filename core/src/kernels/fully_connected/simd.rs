//! `wide` fast path: each left-hand row, offset by its zero point, is widened once to an i16 row
//! padded to 16, then dotted (`pmaddwd`) with four right-hand rows at a time. Bit-identical to
//! the reference: exact integer sums in another order.

use super::MatMulPlan;
use crate::error::{Error, Result};
use crate::kernels::simd_util::{dot1, dot4, take_scratch};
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
    let finish = |acc: i32, u: usize| plan.requant.apply_biased(acc, plan.bias, u);
    for b in 0..s.batches {
        let rb = &rhs[b * s.units * d..(b + 1) * s.units * d];
        for r in 0..s.rows {
            let src = &lhs[(b * s.rows + r) * d..(b * s.rows + r + 1) * d];
            for (dst, &x) in row.iter_mut().zip(src) {
                *dst = (x as i32 - plan.lhs_zero_point) as i16;
            }
            let out = &mut output[(b * s.rows + r) * s.units..(b * s.rows + r + 1) * s.units];
            let zr = plan.rhs_zero_point;
            let mut u = 0;
            while u + 4 <= s.units {
                let rows = [
                    &rb[u * d..(u + 1) * d],
                    &rb[(u + 1) * d..(u + 2) * d],
                    &rb[(u + 2) * d..(u + 3) * d],
                    &rb[(u + 3) * d..(u + 4) * d],
                ];
                for (j, acc) in dot4(row, zr, rows).into_iter().enumerate() {
                    out[u + j] = finish(acc, u + j);
                }
                u += 4;
            }
            while u < s.units {
                out[u] = finish(dot1(row, zr, &rb[u * d..(u + 1) * d]), u);
                u += 1;
            }
        }
    }
    Ok(())
}
