//! The specification: per head and query row, every score, the softmax row, every weighted sum.

use super::AttentionPlan;
use crate::error::{Error, Result};
use crate::kernels::simd_util::take_scratch;
use crate::kernels::softmax;

/// Reference attention. `scratch` holds one score row, one probability row and `dh`
/// accumulators ([`AttentionPlan::min_scratch_bytes`]).
pub fn eval(
    plan: &AttentionPlan<'_>,
    q: &[i8],
    k: &[i8],
    v: &[i8],
    out: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    plan.check_io(q, k, v, out)?;
    let have = scratch.len();
    let err = || Error::ScratchTooSmall {
        needed: plan.min_scratch_bytes,
        actual: have,
    };
    let (n, dh) = (plan.tokens, plan.head_dim);
    let width = plan.heads * dh;
    // The same layout as the fast path (scores, then `dh` accumulators), so one scratch
    // contract holds for both.
    let (scores, rest) = take_scratch::<i32>(scratch, n + dh).ok_or_else(err)?;
    let (scores, _) = scores.split_at_mut(n);
    let (probs, rest) = take_scratch::<u16>(rest, n).ok_or_else(err)?;
    // (The fast path's query patch: taken too, so both paths need exactly the stated scratch.)
    take_scratch::<i16>(rest, dh.div_ceil(16) * 16).ok_or_else(err)?;
    let (zq, zk, zv) = (plan.q.zero_point, plan.k.zero_point, plan.v.zero_point);
    for h in 0..plan.heads {
        for i in 0..n {
            for (j, s) in scores.iter_mut().enumerate() {
                let mut acc: i32 = 0;
                for d in 0..dh {
                    let a = q[i * width + h * dh + d] as i32 - zq;
                    let b = k[j * width + h * dh + d] as i32 - zk;
                    acc += a * b;
                }
                *s = acc;
            }
            softmax::reference::eval_scores(&plan.softmax, scores, probs)?;
            for d in 0..dh {
                let mut acc: i32 = 0;
                for j in 0..n {
                    acc += probs[j] as i32 * (v[j * width + h * dh + d] as i32 - zv);
                }
                out[i * width + h * dh + d] = plan.requant.apply(acc, 0);
            }
        }
    }
    Ok(())
}
