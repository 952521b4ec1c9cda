//! `wide` fast path, bit-identical to [`super::reference`]: one pass over a cell's points with
//! all `C` channel sums in i32 lanes, each point's context row widened once and multiplied by
//! its depth weight (`i16 × i16 → i32`, exact), zero depth weights skipped (the softmax leaves
//! most bins at 0), and the context zero point taken out once per cell:
//! `Σ p·(x − z_c) = Σ p·x − z_c·Σ p`. Both partial sums are below `33 025 · 32 640 < 2^31`, so
//! for intervals up to [`MAX_I32_INTERVAL`] every i32 value equals the reference's i64 sum;
//! longer intervals take the reference's scalar i64 loop.

use super::{VoxelPoolPlan, MAX_I32_INTERVAL};
use crate::error::{Error, Result};
use crate::kernels::simd_util::{mbqm_x8, take_scratch};
use crate::kernels::voxel_pool::geometry::GeometryTable;
use crate::tensor::check_scratch;
use wide::{i16x8, i32x8};

/// Fast-path voxel pooling.
pub fn eval(
    plan: &VoxelPoolPlan,
    table: &GeometryTable<'_>,
    depth: &[u8],
    context: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    plan.check_io(table, depth, context, output)?;
    check_scratch(scratch.len(), plan.scratch_bytes)?;
    let ch = plan.params.channels;
    let have = scratch.len();
    let too_small = Error::ScratchTooSmall {
        needed: plan.scratch_bytes,
        actual: have,
    };
    let (acc, rest) = take_scratch::<i32>(scratch, ch).ok_or(too_small)?;
    let (wide_acc, _) = take_scratch::<i64>(rest, ch).ok_or(too_small)?;
    output.fill(plan.params.output.zero_point as i8);
    let entries = table.entries();
    for iv in table.intervals() {
        let points = &entries[iv.start as usize..(iv.start + iv.len) as usize];
        let out = &mut output[iv.cell as usize * ch..(iv.cell as usize + 1) * ch];
        if points.len() > MAX_I32_INTERVAL {
            long_interval(plan, points, depth, context, wide_acc, out);
        } else {
            short_interval(plan, points, depth, context, acc, out);
        }
    }
    Ok(())
}

/// A cell of at most [`MAX_I32_INTERVAL`] points, in i32 lanes.
fn short_interval(
    plan: &VoxelPoolPlan,
    points: &[u32],
    depth: &[u8],
    context: &[i8],
    acc: &mut [i32],
    out: &mut [i8],
) {
    let ch = plan.params.channels;
    let d_bins = plan.shape.depth_bins;
    let zd = plan.params.depth.zero_point;
    acc.fill(0);
    let mut weight_sum = 0i32;
    let full = ch / 8 * 8;
    for &e in points {
        let (pixel, d) = plan.shape.decode(e);
        let p = depth[pixel * d_bins + d] as i32 - zd;
        if p == 0 {
            continue;
        }
        weight_sum += p;
        let row = &context[pixel * ch..(pixel + 1) * ch];
        let pv = i16x8::splat(p as i16);
        for (a, x) in acc[..full].chunks_exact_mut(8).zip(row.chunks_exact(8)) {
            let mut xi = [0i16; 8];
            for (w, &v) in xi.iter_mut().zip(x) {
                *w = v as i16;
            }
            let prod = i16x8::from(xi).mul_widen(pv);
            let sum = i32x8::from(<[i32; 8]>::try_from(&a[..]).unwrap_or([0; 8])) + prod;
            a.copy_from_slice(&sum.to_array());
        }
        for (a, &x) in acc[full..].iter_mut().zip(&row[full..]) {
            *a += p * x as i32;
        }
    }
    let correction = plan.params.context.zero_point * weight_sum;
    let q = plan.multiplier;
    let zo = i32x8::splat(plan.params.output.zero_point);
    for (o, a) in out[..full]
        .chunks_exact_mut(8)
        .zip(acc[..full].chunks_exact(8))
    {
        let a = i32x8::from(<[i32; 8]>::try_from(a).unwrap_or([0; 8])) - i32x8::splat(correction);
        let v = (mbqm_x8(a, q.multiplier, q.shift) + zo)
            .max(i32x8::splat(-128))
            .min(i32x8::splat(127))
            .to_array();
        for (d, &s) in o.iter_mut().zip(&v) {
            *d = s as i8;
        }
    }
    for (o, &a) in out[full..].iter_mut().zip(&acc[full..]) {
        *o = plan.requantize((a - correction) as i64);
    }
}

/// A cell with more points than i32 sums exactly: the reference's i64 arithmetic.
fn long_interval(
    plan: &VoxelPoolPlan,
    points: &[u32],
    depth: &[u8],
    context: &[i8],
    acc: &mut [i64],
    out: &mut [i8],
) {
    let ch = plan.params.channels;
    let d_bins = plan.shape.depth_bins;
    let zd = plan.params.depth.zero_point as i64;
    let zc = plan.params.context.zero_point as i64;
    acc.fill(0);
    for &e in points {
        let (pixel, d) = plan.shape.decode(e);
        let p = depth[pixel * d_bins + d] as i64 - zd;
        let row = &context[pixel * ch..(pixel + 1) * ch];
        for (a, &x) in acc.iter_mut().zip(row) {
            *a += p * (x as i64 - zc);
        }
    }
    for (o, &a) in out.iter_mut().zip(acc.iter()) {
        *o = plan.requantize(a);
    }
}
