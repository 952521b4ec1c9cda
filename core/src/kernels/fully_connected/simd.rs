//! `wide` fast path: each left-hand row, offset by its zero point, is widened once to an i16 row
//! padded to 16, then dotted (`pmaddwd`) with four right-hand rows at a time. Bit-identical to
//! the reference: exact integer sums in another order.

use super::MatMulPlan;
use crate::error::{Error, Result};
use crate::kernels::conv::{self, Conv2dParams, Conv2dPlan};
use crate::kernels::simd_util::{dot_rows, part, part_mut, take_scratch};
use crate::tensor::check_scratch;
use crate::tensor::Shape4;

/// The fully connected layer as the 1×1 convolution it is (`[rows, depth]` as one row of
/// `rows` pixels, the weights `[units, 1, 1, depth]`), when the build has a VNNI or AVX2 conv
/// tile, the weights are symmetric and there are at least four rows (the tile's pixel quad):
/// the same sum, bias and requantization, bit-identical (tested against the reference).
pub(crate) fn as_conv<'a>(plan: &MatMulPlan<'a>) -> Option<Conv2dPlan<'a>> {
    let s = plan.shape;
    if !cfg!(any(vnni_conv, avx2_conv)) || s.batches != 1 || s.rows < 4 || plan.rhs_zero_point != 0
    {
        return None;
    }
    Conv2dPlan::new(
        Conv2dParams::default(),
        Shape4::new(1, 1, s.rows, s.depth),
        plan.lhs_zero_point,
        Shape4::new(s.units, 1, 1, s.depth),
        plan.weights?,
        plan.bias,
        plan.requant,
    )
    .ok()
}

/// Fast-path fully connected layer: [`as_conv`]'s route where it applies, else
/// [`eval_matmul`].
pub fn eval_fc(
    plan: &MatMulPlan<'_>,
    input: &[i8],
    weights: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    if let Some(c) = as_conv(plan) {
        if scratch.len() >= c.scratch_bytes {
            return conv::simd::eval(&c, input, output, scratch);
        }
    }
    eval_matmul(plan, input, weights, output, scratch)
}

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
