//! `wide` fast path, bit-identical to [`super::reference`]: each score is an i16 `pmaddwd` dot
//! product over the head's dimensions (both operands offset by their zero points, so |·| ≤ 255),
//! the softmax row is the softmax kernel's fast path, and `P·V` accumulates eight output
//! dimensions per i32 lane vector. Integer sums are exact: only the order of additions differs.

use super::AttentionPlan;
use crate::error::{Error, Result};
use crate::kernels::simd_util::{take_scratch, widen_i8x8_to_i32};
use crate::kernels::softmax;
use wide::i32x8;

/// Fast-path attention (same scratch contract as the reference).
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
        needed: plan.scratch_bytes,
        actual: have,
    };
    let (n, dh) = (plan.tokens, plan.head_dim);
    let width = plan.heads * dh;
    let (scores, rest) = take_scratch::<i32>(scratch, n + dh).ok_or_else(err)?;
    let (scores, acc) = scores.split_at_mut(n);
    let (probs, _) = take_scratch::<u16>(rest, n).ok_or_else(err)?;
    let (zq, zk, zv) = (plan.q.zero_point, plan.k.zero_point, plan.v.zero_point);
    let (zq8, zk8, zv8) = (i32x8::splat(zq), i32x8::splat(zk), i32x8::splat(zv));
    let full = dh / 8 * 8;
    for h in 0..plan.heads {
        for i in 0..n {
            let qi = &q[i * width + h * dh..][..dh];
            for (j, s) in scores.iter_mut().enumerate() {
                let kj = &k[j * width + h * dh..][..dh];
                let mut a = i32x8::ZERO;
                let mut d = 0;
                while d < full {
                    a += (widen_i8x8_to_i32(&qi[d..]) - zq8) * (widen_i8x8_to_i32(&kj[d..]) - zk8);
                    d += 8;
                }
                let mut t = a.reduce_add();
                for d in full..dh {
                    t += (qi[d] as i32 - zq) * (kj[d] as i32 - zk);
                }
                *s = t;
            }
            softmax::simd::eval_scores(&plan.softmax, scores, probs)?;
            acc.fill(0);
            for (j, &p) in probs.iter().enumerate() {
                let w = p as i32;
                if w == 0 {
                    continue;
                }
                let vj = &v[j * width + h * dh..][..dh];
                let w8 = i32x8::splat(w);
                let mut d = 0;
                while d < full {
                    let cur = i32x8::from(<[i32; 8]>::try_from(&acc[d..d + 8]).unwrap_or([0; 8]));
                    let upd = cur + w8 * (widen_i8x8_to_i32(&vj[d..]) - zv8);
                    acc[d..d + 8].copy_from_slice(&upd.to_array());
                    d += 8;
                }
                for d in full..dh {
                    acc[d] += w * (vj[d] as i32 - zv);
                }
            }
            let o = &mut out[i * width + h * dh..][..dh];
            for (dst, &a) in o.iter_mut().zip(acc.iter()) {
                *dst = plan.requant.apply(a, 0);
            }
        }
    }
    Ok(())
}
