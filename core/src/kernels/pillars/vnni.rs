//! AVX-512 VNNI form of the point net's max over a pillar's points (compiled only under
//! `cfg(vnni512)`): sixteen channels per vector, `acc = bias + Σ_p (q[2p], q[2p+1])·(w[2p],
//! w[2p+1])` as five `vpdpwssd` (the same i16 pair products summed in i32 as the portable
//! path's `pmaddwd` + add: exact, a pair sum is at most 2·128·128), up to two 16-channel blocks
//! per pass over the points so that each point's five broadcast pairs serve both. The
//! channels past the last whole block are left to the portable path.
//!
//! Every intrinsic is a value operation; the `unsafe` block is the call into the
//! `#[target_feature]` function from code compiled without the attribute.

use super::{PillarJob, DECORATED_FEATURES, WEIGHT_PAIRS};
use crate::kernels::avx512_util::requantize_channels;
use crate::kernels::simd_util::chunk_at;
use core::arch::x86_64::*;

/// Channels `0 .. 16·⌊C/16⌋` of `dst` (`C = dst.len()`): the requantized max over the job's
/// `points` feature rows (`feats`) of each channel's accumulator, the padding row entering as
/// the bias; returns how many channels it wrote.
pub(super) fn max_blocks(
    job: &PillarJob<'_, '_>,
    feats: &[[i8; DECORATED_FEATURES]],
    dst: &mut [i8],
) -> usize {
    // SAFETY: `cfg(vnni512)` holds only when the whole build enables avx512f, avx512bw and
    // avx512vnni (core/build.rs): the target CPU has them. The function reads no pointer.
    unsafe { max_blocks_lanes(job, feats, dst) }
}

/// A point's five feature pairs as dword lanes 0..5 (`(q[2p] as i16, q[2p+1] as i16)`, the
/// tenth feature 0).
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn pairs(q: &[i8; DECORATED_FEATURES]) -> [__m512i; WEIGHT_PAIRS] {
    let mut b = [0i8; 16];
    for (d, &s) in b.iter_mut().zip(q) {
        *d = s;
    }
    // Sixteen bytes to sixteen i16: dword p is the pair (q[2p], q[2p+1]).
    let words = _mm512_castsi256_si512(_mm256_cvtepi8_epi16(bytemuck::cast(b)));
    core::array::from_fn(|p| _mm512_permutexvar_epi32(_mm512_set1_epi32(p as i32), words))
}

#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn max_blocks_lanes(
    job: &PillarJob<'_, '_>,
    feats: &[[i8; DECORATED_FEATURES]],
    dst: &mut [i8],
) -> usize {
    let c = dst.len();
    let net = &job.net;
    let bias = net.bias.unwrap_or(&[]);
    let blocks = c / 16;
    let weights = |b: usize| -> [__m512i; WEIGHT_PAIRS] {
        core::array::from_fn(|p| {
            chunk_at::<32, i16>(job.wt, (p * c + 16 * b) * 2)
                .map_or(_mm512_setzero_si512(), |a| bytemuck::cast(*a))
        })
    };
    let bias16 = |b: usize| crate::kernels::avx512_util::load16(bias, 16 * b);
    let start = |b: __m512i| {
        if job.padded {
            b
        } else {
            _mm512_set1_epi32(i32::MIN)
        }
    };
    let mut b0 = 0;
    while b0 < blocks {
        let two = b0 + 1 < blocks;
        let (w0, w1) = (weights(b0), if two { weights(b0 + 1) } else { weights(b0) });
        let (bias0, bias1) = (bias16(b0), if two { bias16(b0 + 1) } else { bias16(b0) });
        let (mut best0, mut best1) = (start(bias0), start(bias1));
        for q in feats {
            let x = pairs(q);
            let (mut a0, mut a1) = (bias0, bias1);
            for p in 0..WEIGHT_PAIRS {
                a0 = _mm512_dpwssd_epi32(a0, x[p], w0[p]);
                a1 = _mm512_dpwssd_epi32(a1, x[p], w1[p]);
            }
            best0 = _mm512_max_epi32(best0, a0);
            best1 = _mm512_max_epi32(best1, a1);
        }
        let done = if two { 2 } else { 1 };
        for (k, best) in [best0, best1].into_iter().enumerate().take(done) {
            let c0 = 16 * (b0 + k);
            if let Some(d) = dst.get_mut(c0..c0 + 16) {
                d.copy_from_slice(&requantize_channels(&net.requant, best, c0));
            }
        }
        b0 += done;
    }
    16 * blocks
}
