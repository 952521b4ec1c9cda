//! The specification: per head and channel row, every score, the softmax row, every weighted
//! sum over the head's channels for every token.

use super::ChannelAttentionPlan;
use crate::error::{Error, Result};
use crate::kernels::simd_util::take_scratch;
use crate::kernels::softmax;
use crate::tensor::check_len;

/// Reference channel attention; `scratch` holds [`ChannelAttentionPlan::scratch_bytes`].
pub fn eval(
    plan: &ChannelAttentionPlan<'_>,
    q: &[i8],
    k: &[i8],
    v: &[i8],
    out: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    let (n, c) = (plan.tokens, plan.channels);
    for len in [q.len(), k.len(), v.len(), out.len()] {
        check_len(len, n * c)?;
    }
    let have = scratch.len();
    let err = || Error::ScratchTooSmall {
        needed: plan.scratch_bytes,
        actual: have,
    };
    let d = plan.head_channels();
    let (scores, rest) = take_scratch::<i32>(scratch, d).ok_or_else(err)?;
    let (probs, _) = take_scratch::<u16>(rest, d).ok_or_else(err)?;
    let (zq, zk, zv) = (plan.q.zero_point, plan.k.zero_point, plan.v.zero_point);
    let bad = Error::ShapeMismatch;
    let at = |x: &[i8], t: usize, col: usize| x.get(t * c + col).map(|&b| b as i32).ok_or(bad);
    for h in 0..plan.heads {
        let sm = plan.softmax(h)?;
        let base = h * d;
        for i in 0..d {
            for (j, s) in scores.iter_mut().enumerate() {
                let mut acc: i32 = 0;
                for t in 0..n {
                    acc += (at(q, t, base + i)? - zq) * (at(k, t, base + j)? - zk);
                }
                *s = acc;
            }
            softmax::reference::eval_scores(&sm, scores, probs)?;
            for t in 0..n {
                let mut acc: i32 = 0;
                for (j, &p) in probs.iter().enumerate() {
                    acc += p as i32 * (at(v, t, base + j)? - zv);
                }
                *out.get_mut(t * c + base + i).ok_or(bad)? = plan.requant.apply(acc, 0);
            }
        }
    }
    Ok(())
}
