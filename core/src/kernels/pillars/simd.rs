//! `wide` fast path, bit-identical to [`super::reference`]. The requantization is monotone
//! (see [`PillarPlan::max_before_requant`]), so the max over a pillar's points is taken on the
//! i32 accumulators and each channel is requantized once per pillar instead of once per point:
//! eight channels at a time, `acc = bias + Σ_f w[f]·q_f` as five `pmaddwd` feature pairs with
//! the weight vectors held in registers (exact: a pair sum is at most 2·128·128), the all-zero
//! padding row entering as `bias`. A plan
//! whose requantization could wrap falls back to the fast fully connected kernel and a max over
//! its int8 rows.

use super::{run, PillarJob, PillarPlan, PillarStats, DECORATED_FEATURES, WEIGHT_PAIRS};
use crate::error::Result;
use crate::kernels::fully_connected::simd as fc;
use crate::kernels::simd_util::{chunk_at, part, requant_x8};
use wide::{i16x16, i32x8, i8x16};

/// Fast-path pillar stage.
pub fn eval(
    plan: &PillarPlan<'_>,
    sweep: &[u8],
    canvas: &mut [i8],
    scratch: &mut [u8],
) -> Result<PillarStats> {
    if plan.max_before_requant {
        run(plan, sweep, canvas, scratch, max_then_requant)
    } else {
        run(plan, sweep, canvas, scratch, |job, dst| {
            fc::eval_matmul(
                &job.net,
                job.features,
                job.net.weights.unwrap_or(&[]),
                job.out_rows,
                job.fc,
            )?;
            max_rows(job.out_rows, dst);
            Ok(())
        })
    }
}

/// A point's features as five broadcast pairs `(q[2p], q[2p+1])` for `pmaddwd` (the tenth
/// feature, past the ninth, is 0).
#[inline(always)]
fn feature_pairs(q: &[i8; DECORATED_FEATURES]) -> [i16x16; WEIGHT_PAIRS] {
    core::array::from_fn(|p| {
        let f = |i: usize| q.get(i).map_or(0, |&v| v as i16 as u16 as u32);
        bytemuck::cast(i32x8::splat((f(2 * p) | f(2 * p + 1) << 16) as i32))
    })
}

// Lengths: `features` is `rows × 9`, `wt` is `5 × C × 2`, `bias` and `dst` are `C` (the job is
// cut by `run` from the plan). Chunks, `part` and `chunk_at` keep every access panic-free.
fn max_then_requant(job: PillarJob<'_, '_>, dst: &mut [i8]) -> Result<()> {
    let c = dst.len();
    let net = &job.net;
    let bias = net.bias.unwrap_or(&[]);
    let weights = net.weights.unwrap_or(&[]);
    let rq = &net.requant;
    // The padding row, if any, is last and all zero: its accumulator is the bias.
    let points = (job.features.len() / DECORATED_FEATURES).saturating_sub(job.padded as usize);
    let (feats, _) = part(job.features, 0, points * DECORATED_FEATURES).as_chunks();
    // AVX-512 VNNI: the whole 16-channel blocks first; the rest continue below from `done`.
    #[cfg(vnni512)]
    let done = super::vnni::max_blocks(&job, feats, dst);
    #[cfg(not(vnni512))]
    let done = 0;
    let (_, dst) = dst.split_at_mut(done.min(c));
    let (d8, d_tail) = dst.as_chunks_mut::<8>();
    for (j, d) in d8.iter_mut().enumerate() {
        let c0 = done + 8 * j;
        let w: [i16x16; WEIGHT_PAIRS] = core::array::from_fn(|p| {
            chunk_at::<16, i16>(job.wt, (p * c + c0) * 2).map_or(i16x16::ZERO, |a| (*a).into())
        });
        let b = chunk_at::<8, i32>(bias, c0).map_or(i32x8::ZERO, |a| (*a).into());
        let mut best = if job.padded {
            b
        } else {
            i32x8::splat(i32::MIN)
        };
        for q in feats {
            let qp = feature_pairs(q);
            let mut acc = b;
            for (wp, qp) in w.iter().zip(&qp) {
                acc += wp.dot(*qp);
            }
            best = best.max(acc);
        }
        *d = requant_x8(rq, best, c0);
    }
    let full = done + 8 * d8.len();
    for (i, d) in d_tail.iter_mut().enumerate() {
        let k = full + i;
        let row = part(weights, k * DECORATED_FEATURES, DECORATED_FEATURES);
        let bk = bias.get(k).copied().unwrap_or(0);
        let mut best = if job.padded { bk } else { i32::MIN };
        for q in feats {
            let dot: i32 = row.iter().zip(q).map(|(&w, &x)| w as i32 * x as i32).sum();
            best = best.max(bk + dot);
        }
        *d = rq.apply(best, k);
    }
    Ok(())
}

fn max_rows(rows: &[i8], dst: &mut [i8]) {
    if dst.is_empty() {
        return;
    }
    dst.fill(i8::MIN);
    for r in rows.chunks_exact(dst.len()) {
        let (d16, d_tail) = dst.as_chunks_mut::<16>();
        let (r16, r_tail) = r.as_chunks::<16>();
        for (d, x) in d16.iter_mut().zip(r16) {
            *d = i8x16::from(*d).max(i8x16::from(*x)).to_array();
        }
        for (d, &x) in d_tail.iter_mut().zip(r_tail) {
            *d = (*d).max(x);
        }
    }
}
