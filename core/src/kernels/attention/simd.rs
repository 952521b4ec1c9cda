//! `wide` fast path, bit-identical to [`super::reference`]: scores are the conv kernel's i16
//! `pmaddwd` dot products (`dot4`: the query row as a patch against four key rows, both offset
//! by their zero points, so |·| ≤ 255),
//! the softmax row is the softmax kernel's fast path, and `P·V` accumulates eight output
//! dimensions per i32 lane vector. Integer sums are exact: only the order of additions differs.

use super::AttentionPlan;
use crate::error::{Error, Result};
use crate::kernels::simd_util::{dot1, dot4, load_i32x8, take_scratch, widen_i8x8_to_i32};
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
    let (probs, rest) = take_scratch::<u16>(rest, n).ok_or_else(err)?;
    let (patch, _) = take_scratch::<i16>(rest, dh.div_ceil(16) * 16).ok_or_else(err)?;
    patch.fill(0);
    let (zq, zk, zv) = (plan.q.zero_point, plan.k.zero_point, plan.v.zero_point);
    let zv8 = i32x8::splat(zv);
    let full = dh / 8 * 8;
    for h in 0..plan.heads {
        for i in 0..n {
            // The query row minus its zero point as an i16 patch; four keys per `pmaddwd` pass
            // (each key row offset by its zero point inside `dot4`).
            let qi = &q[i * width + h * dh..][..dh];
            for (p, &x) in patch.iter_mut().zip(qi) {
                *p = (x as i32 - zq) as i16;
            }
            let key = |j: usize| &k[j * width + h * dh..][..dh];
            let mut j = 0;
            while j + 4 <= n {
                let r = dot4(patch, zk, [key(j), key(j + 1), key(j + 2), key(j + 3)]);
                scores[j..j + 4].copy_from_slice(&r);
                j += 4;
            }
            while j < n {
                scores[j] = dot1(patch, zk, key(j));
                j += 1;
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
                    let upd = load_i32x8(&acc[d..]) + w8 * (widen_i8x8_to_i32(&vj[d..]) - zv8);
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
