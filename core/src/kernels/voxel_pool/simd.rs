//! `wide` fast path, bit-identical to [`super::reference`]: per cell, the points with a non-zero
//! depth weight are gathered once (the softmax leaves most bins at 0), then the channel sums are
//! kept in i32 lanes, 32 channels at a time, each context chunk multiplied by its depth weight
//! (`i16 × i16 → i32`, exact), and the context zero point taken out once per cell:
//! `Σ p·(x − z_c) = Σ p·x − z_c·Σ p`. Both partial sums are below `33 025 · 32 640 < 2^31`, so
//! for intervals up to [`MAX_I32_INTERVAL`] every i32 value equals the reference's i64 sum;
//! longer intervals take the reference's scalar i64 loop.

use super::{VoxelPoolPlan, MAX_I32_INTERVAL};
use crate::error::{Error, Result};
use crate::kernels::simd_util::{mbqm_x8, take_scratch, widen_i8x16, widen_i8x8_to_i32};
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
    let list_len = plan.max_interval.min(MAX_I32_INTERVAL);
    let (rows, rest) = take_scratch::<u32>(scratch, list_len).ok_or(too_small)?;
    let (weights, rest) = take_scratch::<i16>(rest, list_len).ok_or(too_small)?;
    let (wide_acc, _) = take_scratch::<i64>(rest, ch).ok_or(too_small)?;
    output.fill(plan.params.output.zero_point as i8);
    let entries = table.entries();
    for iv in table.intervals() {
        let points = &entries[iv.start as usize..(iv.start + iv.len) as usize];
        let out = &mut output[iv.cell as usize * ch..(iv.cell as usize + 1) * ch];
        if points.len() > MAX_I32_INTERVAL {
            long_interval(plan, points, depth, context, wide_acc, out);
        } else {
            short_interval(plan, points, depth, context, rows, weights, out);
        }
    }
    Ok(())
}

/// Sign-extends 16 int8 values to two i16x8 halves.
#[inline(always)]
fn widen16(chunk: &[i8]) -> [i16x8; 2] {
    bytemuck::cast(widen_i8x16(chunk))
}

/// Requantizes eight cell sums (zero-point correction applied) and stores them.
#[inline(always)]
fn store8(plan: &VoxelPoolPlan, acc: i32x8, correction: i32, out: &mut [i8]) {
    let q = plan.multiplier;
    let v = (mbqm_x8(acc - i32x8::splat(correction), q.multiplier, q.shift)
        + i32x8::splat(plan.params.output.zero_point))
    .max(i32x8::splat(-128))
    .min(i32x8::splat(127))
    .to_array();
    for (d, &s) in out.iter_mut().zip(&v) {
        *d = s as i8;
    }
}

/// A cell of at most [`MAX_I32_INTERVAL`] points. First the points with a non-zero depth weight
/// are gathered (context row offset, weight as i16 — |p| ≤ 255), so the depth is read once per
/// point; then 32 channels at a time, four i32x8 sums stay in registers across all points.
fn short_interval(
    plan: &VoxelPoolPlan,
    points: &[u32],
    depth: &[u8],
    context: &[i8],
    rows: &mut [u32],
    weights: &mut [i16],
    out: &mut [i8],
) {
    let ch = plan.params.channels;
    let d_bins = plan.shape.depth_bins;
    let zd = plan.params.depth.zero_point;
    let bits = plan.shape.depth_bits();
    let mask = (1u32 << bits) - 1;
    let mut n = 0;
    let mut weight_sum = 0i32;
    // Branch-free: every point is written at `n`, which advances only past a non-zero weight
    // (about one bin in five of a peaked softmax, so a branch would mispredict often). The
    // slot at `n` always exists: `n` < points ≤ the list length while a point is pending.
    for &e in points {
        let pixel = (e >> bits) as usize;
        let p = depth[pixel * d_bins + (e & mask) as usize] as i32 - zd;
        rows[n] = (pixel * ch) as u32;
        weights[n] = p as i16;
        weight_sum += p;
        n += (p != 0) as usize;
    }
    let (rows, weights) = (&rows[..n], &weights[..n]);
    let correction = plan.params.context.zero_point * weight_sum;
    let mut c0 = 0;
    while c0 + 32 <= ch {
        let mut acc = [i32x8::ZERO; 4];
        for (&r, &w) in rows.iter().zip(weights) {
            let row = &context[r as usize + c0..r as usize + c0 + 32];
            let pv = i16x8::splat(w);
            let [a, b] = widen16(&row[..16]);
            let [c, d] = widen16(&row[16..]);
            acc[0] += a.mul_widen(pv);
            acc[1] += b.mul_widen(pv);
            acc[2] += c.mul_widen(pv);
            acc[3] += d.mul_widen(pv);
        }
        for (k, a) in acc.iter().enumerate() {
            store8(plan, *a, correction, &mut out[c0 + 8 * k..c0 + 8 * k + 8]);
        }
        c0 += 32;
    }
    while c0 + 8 <= ch {
        let mut acc = i32x8::ZERO;
        for (&r, &w) in rows.iter().zip(weights) {
            let x = widen_i8x8_to_i32(&context[r as usize + c0..r as usize + c0 + 8]);
            acc += x * i32x8::splat(w as i32);
        }
        store8(plan, acc, correction, &mut out[c0..c0 + 8]);
        c0 += 8;
    }
    for (c, o) in out.iter_mut().enumerate().skip(c0) {
        let mut acc = 0i32;
        for (&r, &w) in rows.iter().zip(weights) {
            acc += w as i32 * context[r as usize + c] as i32;
        }
        *o = plan.requantize((acc - correction) as i64);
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
