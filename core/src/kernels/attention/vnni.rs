//! AVX-512 VNNI forms of the blocked path's two products (compiled only under `cfg(vnni512)`,
//! which core/build.rs sets when the whole build enables avx512f, avx512bw and avx512vnni):
//! `vpdpwssd` on the packed chunks of [`super::blocked`], one broadcast i16 pair per
//! instruction (LLVM folds the broadcast into the multiply-add), sixteen lanes per chunk. The
//! sums are the portable path's integers: the same pair products, accumulated in wrapping i32
//! (`vpdpwssd` does not saturate).
//!
//! Every intrinsic is a value operation: chunks become vectors by `bytemuck` casts, results
//! leave the same way. The `unsafe` blocks are the calls into the `#[target_feature]` functions.

use super::blocked::{Chunk, ROWS};
use crate::kernels::simd_util::part;
use core::arch::x86_64::*;

/// Scores of the block's `ROWS` query rows against every key (see `blocked::block_scores`).
#[inline(always)]
pub(super) fn block_scores(
    kt: &[Chunk],
    qw: &[u32],
    scores: &mut [[i32; 16]],
    kb: usize,
    dp: usize,
) {
    // SAFETY: `cfg(vnni512)` holds only when the whole build enables avx512f, avx512bw and
    // avx512vnni (core/build.rs): the target CPU has them. The function reads no pointer.
    unsafe { scores_vnni(kt, qw, scores, kb, dp) }
}

/// `Σ_j (p[j] − 32768)·(v[j,d] − zv)` for one 16-dim block of V (see `blocked::block_pv`).
#[inline(always)]
pub(super) fn block_pv(vb: &[Chunk], probs: &[u32], stride: usize, kp: usize) -> [[i32; 16]; ROWS] {
    // SAFETY: as in `block_scores`.
    unsafe { pv_vnni(vb, probs, stride, kp) }
}

/// `vpdpwssd` of the broadcast pair `w` and `x` into `acc`.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn madd(acc: __m512i, w: u32, x: &Chunk) -> __m512i {
    _mm512_dpwssd_epi32(acc, _mm512_set1_epi32(w as i32), bytemuck::cast(*x))
}

// Both loops keep eight independent accumulators (two per row: two key blocks, or the even
// and odd key pairs), enough to cover `vpdpwssd`'s latency; wrapping i32 sums in any order are
// the same integers.

#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn scores_vnni(kt: &[Chunk], qw: &[u32], scores: &mut [[i32; 16]], kb: usize, dp: usize) {
    let dp = dp.max(1);
    let [q0, q1, q2, q3] = [0, 1, 2, 3].map(|r| part(qw, r * dp, dp));
    let blocks = part(kt, 0, kb * dp);
    let mut at = 0;
    // Two key blocks at a time: `dp` chunks each.
    let two = blocks.chunks_exact(2 * dp);
    let tail = two.remainder();
    for both in two {
        let (k0, k1) = both.split_at(dp);
        let mut s = [[_mm512_setzero_si512(); 2]; ROWS];
        let lanes = k0.iter().zip(k1).zip(q0).zip(q1).zip(q2).zip(q3);
        for (((((a, b), &w0), &w1), &w2), &w3) in lanes {
            for (acc, w) in s.iter_mut().zip([w0, w1, w2, w3]) {
                acc[0] = madd(acc[0], w, a);
                acc[1] = madd(acc[1], w, b);
            }
        }
        for (r, s) in s.into_iter().enumerate() {
            for (h, v) in s.into_iter().enumerate() {
                if let Some(dst) = scores.get_mut(r * kb + at + h) {
                    *dst = bytemuck::cast(v);
                }
            }
        }
        at += 2;
    }
    if !tail.is_empty() {
        let mut s = [_mm512_setzero_si512(); ROWS];
        let lanes = tail.iter().zip(q0).zip(q1).zip(q2).zip(q3);
        for ((((k, &w0), &w1), &w2), &w3) in lanes {
            for (acc, w) in s.iter_mut().zip([w0, w1, w2, w3]) {
                *acc = madd(*acc, w, k);
            }
        }
        for (r, v) in s.into_iter().enumerate() {
            if let Some(dst) = scores.get_mut(r * kb + at) {
                *dst = bytemuck::cast(v);
            }
        }
    }
}

#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn pv_vnni(vb: &[Chunk], probs: &[u32], stride: usize, kp: usize) -> [[i32; 16]; ROWS] {
    let [p0, p1, p2, p3] = [0, 1, 2, 3].map(|r| part(probs, r * stride, kp));
    let vb = part(vb, 0, kp);
    let mut acc = [[_mm512_setzero_si512(); 2]; ROWS];
    let (v2, v_last) = vb.as_chunks::<2>();
    let [(w0, l0), (w1, l1), (w2, l2), (w3, l3)] = [p0, p1, p2, p3].map(|p| p.as_chunks::<2>());
    let lanes = v2.iter().zip(w0).zip(w1).zip(w2).zip(w3);
    for (((([a, b], x0), x1), x2), x3) in lanes {
        for (acc, w) in acc.iter_mut().zip([x0, x1, x2, x3]) {
            acc[0] = madd(acc[0], w[0], a);
            acc[1] = madd(acc[1], w[1], b);
        }
    }
    // An odd last key pair.
    if let Some(v) = v_last.first() {
        for (acc, l) in acc.iter_mut().zip([l0, l1, l2, l3]) {
            if let Some(&w) = l.first() {
                acc[0] = madd(acc[0], w, v);
            }
        }
    }
    acc.map(|[a, b]| bytemuck::cast(_mm512_add_epi32(a, b)))
}
