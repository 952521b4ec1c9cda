//! `wide` fast path, bit-identical to [`super::reference`]: per cell, the points with a non-zero
//! depth weight are gathered once (the softmax leaves most bins at 0), then the channel sums are
//! kept in i32 lanes, 32 channels at a time, each context chunk multiplied by its depth weight
//! (`i16 × i16 → i32`, exact), and the context zero point taken out once per cell:
//! `Σ p·(x − z_c) = Σ p·x − z_c·Σ p`. Both partial sums are below `33 025 · 32 640 < 2^31`, so
//! for intervals up to [`MAX_I32_INTERVAL`] every i32 value equals the reference's i64 sum;
//! longer intervals take the reference's scalar i64 loop.
//!
//! x86-64 builds gather the depth weights and sum the channels two points at a time in
//! `core::arch` forms of these loops: `vnni.rs` with AVX-512 VNNI, `avx2.rs` with AVX2.

use super::{VoxelPoolPlan, MAX_I32_INTERVAL};
use crate::error::{Error, Result};
use crate::kernels::simd_util::{
    mbqm_x8, narrow_i8x8, part, part_mut, take_scratch, widen_i8x8_at,
};
use crate::kernels::voxel_pool::geometry::GeometryTable;
use crate::tensor::check_scratch;
use wide::i32x8;

#[cfg(all(target_arch = "x86_64", target_feature = "avx2", not(vnni512)))]
use super::avx2 as lanes;
/// The build's `core::arch` forms of the two passes over a cell (`gather_weights`, `sums32`,
/// `sums16`), where it has them.
#[cfg(vnni512)]
use super::vnni as lanes;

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
        // The table was validated against the plan (`GeometryTable::new`), so these runs are
        // in bounds; `part` turns a bad one into an empty run instead of a panic.
        let points = part(entries, iv.start as usize, iv.len as usize);
        let out = part_mut(output, iv.cell as usize * ch, ch);
        if points.len() > MAX_I32_INTERVAL {
            long_interval(plan, points, depth, context, wide_acc, out);
        } else {
            let (n, weight_sum) = gather_cell(plan, points, depth, rows, weights);
            let (r, w) = (part(rows, 0, n), part(weights, 0, n));
            sum_cell(plan, r, w, weight_sum, context, out);
        }
    }
    Ok(())
}

/// Requantizes `N` (a multiple of 16) cell sums into `out`: sixteen lanes at a time on AVX-512
/// (double rounding), eight with `single-rounding` and on AVX2.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(always)]
fn finish<const N: usize>(
    plan: &VoxelPoolPlan,
    sums: &[i32; N],
    correction: i32,
    out: &mut [i8; N],
) {
    #[cfg(all(vnni512, not(feature = "single-rounding")))]
    {
        let q = plan.multiplier;
        let zp = plan.params.output.zero_point;
        super::vnni::requantize_into(sums, correction, q.multiplier, q.shift, zp, out);
    }
    #[cfg(any(not(vnni512), feature = "single-rounding"))]
    for (o, s) in out
        .as_chunks_mut::<8>()
        .0
        .iter_mut()
        .zip(sums.as_chunks::<8>().0)
    {
        *o = requant8(plan, i32x8::from(*s), correction);
    }
}

/// Requantizes eight cell sums (zero-point correction applied).
#[inline(always)]
fn requant8(plan: &VoxelPoolPlan, acc: i32x8, correction: i32) -> [i8; 8] {
    let q = plan.multiplier;
    let v = mbqm_x8(acc - i32x8::splat(correction), q.multiplier, q.shift)
        + i32x8::splat(plan.params.output.zero_point);
    narrow_i8x8(v.max(i32x8::splat(-128)).min(i32x8::splat(127)))
}

/// The first pass over a cell of at most [`MAX_I32_INTERVAL`] points: the points with a non-zero
/// depth weight are listed (context row offset, weight as i16 — |p| ≤ 255) at the front of
/// `rows` and `weights`, which hold at least `points.len()` entries, so the depth is read once
/// per point. Returns (points listed, Σ p).
fn gather_cell(
    plan: &VoxelPoolPlan,
    points: &[u32],
    depth: &[u8],
    rows: &mut [u32],
    weights: &mut [i16],
) -> (usize, i32) {
    let ch = plan.params.channels;
    let d_bins = plan.shape.depth_bins;
    let zd = plan.params.depth.zero_point;
    let bits = plan.shape.depth_bits();
    let mask = (1u32 << bits) - 1;
    // AVX-512 and AVX2 builds decode and gather sixteen or eight points at a time first.
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    let (points, mut n, mut weight_sum) = match Decode::for_gather(plan, depth.len()) {
        Some(decode) => {
            let (used, n, sum) = lanes::gather_weights(points, depth, decode, rows, weights);
            (points.get(used..).unwrap_or(&[]), n, sum)
        }
        None => (points, 0, 0),
    };
    #[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
    let (mut n, mut weight_sum) = (0, 0i32);
    // Branch-free: every point is written at `n`, which advances only past a non-zero weight
    // (about one bin in five of a peaked softmax, so a branch would mispredict often). The
    // slot at `n` always exists: `n` < points ≤ the list length while a point is pending (the
    // `if let` is never false; it keeps the store free of a panic path).
    for &e in points {
        let pixel = (e >> bits) as usize;
        let p = depth
            .get(pixel * d_bins + (e & mask) as usize)
            .map_or(0, |&d| d as i32 - zd);
        if let (Some(r), Some(w)) = (rows.get_mut(n), weights.get_mut(n)) {
            *r = (pixel * ch) as u32;
            *w = p as i16;
        }
        weight_sum += p;
        n += (p != 0) as usize;
    }
    (n.min(rows.len()).min(weights.len()), weight_sum)
}

/// The second pass over a cell: its listed points' channel sums, 32 channels at a time (four
/// i32x8 sums stay in registers across all points), the context zero point taken out once
/// (`Σ p·(x − z_c) = Σ p·x − z_c·Σ p`), requantized into `out`.
fn sum_cell(
    plan: &VoxelPoolPlan,
    rows: &[u32],
    weights: &[i16],
    weight_sum: i32,
    context: &[i8],
    out: &mut [i8],
) {
    let correction = plan.params.context.zero_point * weight_sum;
    let (o32, tail32) = out.as_chunks_mut::<32>();
    for (q, o) in o32.iter_mut().enumerate() {
        let c0 = 32 * q;
        #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
        finish(
            plan,
            &lanes::sums32(context, rows, weights, c0),
            correction,
            o,
        );
        #[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
        {
            let acc = sums32(context, rows, weights, c0);
            let parts: &mut [[i8; 8]; 4] = bytemuck::cast_mut(o);
            for (part, a) in parts.iter_mut().zip(acc) {
                *part = requant8(plan, a, correction);
            }
        }
    }
    let c32 = 32 * o32.len();
    // AVX-512 and AVX2 builds take a 16-channel chunk next (80 = 32 + 32 + 16 channels in
    // BEVFusion).
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    let (tail32, c32) = match tail32.split_first_chunk_mut::<16>() {
        Some((o, rest)) => {
            finish(
                plan,
                &lanes::sums16(context, rows, weights, c32),
                correction,
                o,
            );
            (rest, c32 + 16)
        }
        None => (tail32, c32),
    };
    let (o8, tail8) = tail32.as_chunks_mut::<8>();
    for (q, o) in o8.iter_mut().enumerate() {
        let c0 = c32 + 8 * q;
        let mut acc = i32x8::ZERO;
        for (&r, &w) in rows.iter().zip(weights) {
            acc += widen_i8x8_at(context, r as usize + c0) * i32x8::splat(w as i32);
        }
        *o = requant8(plan, acc, correction);
    }
    let c8 = c32 + 8 * o8.len();
    for (i, o) in tail8.iter_mut().enumerate() {
        let mut acc = 0i32;
        for (&r, &w) in rows.iter().zip(weights) {
            acc += w as i32 * context.get(r as usize + c8 + i).map_or(0, |&x| x as i32);
        }
        *o = plan.requantize((acc - correction) as i64);
    }
}

/// The portable form of `lanes::sums32`: `Σ_j weights[j] · context[rows[j] + c0 + c]` for `c`
/// in `0..32`, four i32x8 sums kept in registers across all points.
#[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
#[inline(always)]
fn sums32(context: &[i8], rows: &[u32], weights: &[i16], c0: usize) -> [i32x8; 4] {
    use crate::kernels::simd_util::{chunk_at, widen_i8x16};
    use wide::i16x8;
    // Sign-extends 16 int8 values to two i16x8 halves.
    let widen16 = |chunk: &[i8; 16]| -> [i16x8; 2] { bytemuck::cast(widen_i8x16(chunk)) };
    let mut acc = [i32x8::ZERO; 4];
    for (&r, &w) in rows.iter().zip(weights) {
        let Some(row) = chunk_at::<32, i8>(context, r as usize + c0) else {
            continue;
        };
        let [lo, hi]: &[[i8; 16]; 2] = bytemuck::cast_ref(row);
        let pv = i16x8::splat(w);
        let [a, b] = widen16(lo);
        let [c, d] = widen16(hi);
        acc[0] += a.mul_widen(pv);
        acc[1] += b.mul_widen(pv);
        acc[2] += c.mul_widen(pv);
        acc[3] += d.mul_widen(pv);
    }
    acc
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
        let p = depth.get(pixel * d_bins + d).map_or(0, |&x| x as i64 - zd);
        for (a, &x) in acc.iter_mut().zip(part(context, pixel * ch, ch)) {
            *a += p * (x as i64 - zc);
        }
    }
    for (o, &a) in out.iter_mut().zip(acc.iter()) {
        *o = plan.requantize(a);
    }
}

/// The points two at a time (row offsets, weights); an odd last point is paired with itself at
/// weight 0, which adds nothing.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(always)]
pub(super) fn pairs<'a>(
    rows: &'a [u32],
    weights: &'a [i16],
) -> impl Iterator<Item = ([u32; 2], [i16; 2])> + 'a {
    let (rp, r_odd) = rows.as_chunks::<2>();
    let (wp, w_odd) = weights.as_chunks::<2>();
    let last = match (r_odd.first(), w_odd.first()) {
        (Some(&r), Some(&w)) if rp.len() == wp.len() => Some(([r, r], [w, 0])),
        _ => None,
    };
    rp.iter().copied().zip(wp.iter().copied()).chain(last)
}

/// How a cell's table entries decode: `entry >> bits` is the pixel, the low `bits` the depth
/// bin; the depth weight is `depth[pixel · depth_bins + bin] − depth_zero_point`, the context
/// row starts at `pixel · channels`.
///
/// Made by [`Decode::for_gather`], which also checks once what the lanes' gathers need.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[derive(Debug, Clone, Copy)]
pub(super) struct Decode {
    pub bits: u32,
    pub depth_bins: usize,
    pub channels: usize,
    pub depth_zero_point: i32,
    /// The last byte index whose dword `idx..idx + 4` lies inside the depth tensor: a lane
    /// gathers only at `idx ≤ last_dword` (below `i32::MAX`, so `last_dword + 1` is an i32 too).
    pub last_dword: i32,
}

#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
impl Decode {
    /// The decode of `plan`'s table entries for gathering from a depth tensor of `depth_len`
    /// bytes, or `None` where the lanes' arithmetic would not be exact (the caller then runs
    /// the scalar loop on every point): the gathers index bytes as signed i32 dwords, so the
    /// tensor must hold a dword and end below 2^31 bytes, and the bins and channels must fit
    /// the i32 and u32 lane multiplies (`pixel · bins`, and `pixel · channels` wrapping as the
    /// scalar `as u32`).
    pub(super) fn for_gather(plan: &VoxelPoolPlan, depth_len: usize) -> Option<Self> {
        let (depth_bins, channels) = (plan.shape.depth_bins, plan.params.channels);
        let last = depth_len.checked_sub(4)?;
        if last >= i32::MAX as usize
            || depth_bins > i32::MAX as usize
            || channels > u32::MAX as usize
        {
            return None;
        }
        Some(Decode {
            bits: plan.shape.depth_bits(),
            depth_bins,
            channels,
            depth_zero_point: plan.params.depth.zero_point,
            last_dword: last as i32,
        })
    }
}
