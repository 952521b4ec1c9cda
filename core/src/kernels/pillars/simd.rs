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
use crate::kernels::simd_util::requant_x8;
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

fn load_i16x16(chunk: &[i16]) -> i16x16 {
    let mut a = [0i16; 16];
    a.copy_from_slice(&chunk[..16]);
    i16x16::from(a)
}

/// A point's features as five broadcast pairs `(q[2p], q[2p+1])` for `pmaddwd`.
#[inline(always)]
fn feature_pairs(q: &[i8]) -> [i16x16; WEIGHT_PAIRS] {
    core::array::from_fn(|p| {
        let lo = q[2 * p] as i16 as u16 as u32;
        let hi = q.get(2 * p + 1).map_or(0, |&v| v as i16 as u16 as u32);
        bytemuck::cast(i32x8::splat((lo | hi << 16) as i32))
    })
}

fn max_then_requant(job: PillarJob<'_, '_>, dst: &mut [i8]) -> Result<()> {
    let c = dst.len();
    let net = &job.net;
    let bias = net.bias.unwrap_or(&[]);
    let weights = net.weights.unwrap_or(&[]);
    let rq = &net.requant;
    // The padding row, if any, is last and all zero: its accumulator is the bias.
    let points = job.features.len() / DECORATED_FEATURES - job.padded as usize;
    let feats = &job.features[..points * DECORATED_FEATURES];
    let full = c / 8 * 8;
    for c0 in (0..full).step_by(8) {
        let w: [i16x16; WEIGHT_PAIRS] = core::array::from_fn(|p| {
            let at = (p * c + c0) * 2;
            load_i16x16(&job.wt[at..at + 16])
        });
        let mut b = [0i32; 8];
        b.copy_from_slice(&bias[c0..c0 + 8]);
        let b = i32x8::from(b);
        let mut best = if job.padded {
            b
        } else {
            i32x8::splat(i32::MIN)
        };
        for q in feats.chunks_exact(DECORATED_FEATURES) {
            let qp = feature_pairs(q);
            let mut acc = b;
            for (wp, qp) in w.iter().zip(&qp) {
                acc += wp.dot(*qp);
            }
            best = best.max(acc);
        }
        dst[c0..c0 + 8].copy_from_slice(&requant_x8(rq, best, c0));
    }
    for (k, d) in dst.iter_mut().enumerate().skip(full) {
        let row = &weights[k * DECORATED_FEATURES..(k + 1) * DECORATED_FEATURES];
        let mut best = if job.padded { bias[k] } else { i32::MIN };
        for q in feats.chunks_exact(DECORATED_FEATURES) {
            let dot: i32 = row.iter().zip(q).map(|(&w, &x)| w as i32 * x as i32).sum();
            best = best.max(bias[k] + dot);
        }
        *d = rq.apply(best, k);
    }
    Ok(())
}

fn load(chunk: &[i8]) -> i8x16 {
    let mut a = [0i8; 16];
    a.copy_from_slice(chunk);
    i8x16::from(a)
}

fn max_rows(rows: &[i8], dst: &mut [i8]) {
    let c = dst.len();
    let full = c / 16 * 16;
    dst.fill(i8::MIN);
    for r in rows.chunks_exact(c) {
        for (d, x) in dst[..full]
            .chunks_exact_mut(16)
            .zip(r[..full].chunks_exact(16))
        {
            d.copy_from_slice(&load(d).max(load(x)).to_array());
        }
        for (d, &x) in dst[full..].iter_mut().zip(&r[full..]) {
            *d = (*d).max(x);
        }
    }
}
