//! `wide` fast path, bit-identical to [`super::reference`]: the taps are computed once per output
//! pixel and offset group instead of once per use, the modulated samples of eight channels at a
//! time (i32 lanes, the same integer formula), written into an i16 patch laid out like a weight
//! row (`[tap][channel]`), and the weighted sums are the conv kernel's `pmaddwd` dot products,
//! two output pixels by four output channels at a time, requantized eight channels at a time.
//! AVX-512 VNNI builds (`cfg(vnni512)`, `vnni.rs`) compute a pixel's taps sixteen per vector
//! (`vnni::TapLanes`), sample 32 channels per step with `pmaddwd` on corner pairs (masked
//! loads for the rest), take four output pixels per tile with `vpdpwssd` and requantize
//! sixteen channels at once. Integer sums are exact, so only the order of additions differs.

use super::DeformPlan;
#[cfg(not(vnni512))]
use super::{Tap, MAX_DEFORM_TAPS};
use crate::error::{Error, Result};
#[cfg(not(vnni512))]
use crate::kernels::simd_util::widen_i8x8_at;
use crate::kernels::simd_util::{dot1, load_i32x8, part, part_mut, requant_x8, take_scratch};
use crate::tensor::check_scratch;
#[cfg(not(vnni512))]
use wide::i16x8;
use wide::i32x8;

/// Fast-path deformable convolution.
pub fn eval(
    plan: &DeformPlan<'_>,
    input: &[i8],
    offsets: &[i16],
    mask: Option<&[u8]>,
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    plan.check_io(input, offsets, mask, output)?;
    check_scratch(scratch.len(), plan.scratch_bytes)?;
    #[cfg(all(vnni512, not(feature = "single-rounding")))]
    if super::amx::eval(plan, input, offsets, mask, output, scratch) {
        return Ok(());
    }
    let (fs, os, p) = (plan.filter, plan.output, plan.params);
    let k = plan.taps() * fs.c;
    let k_pad = k.div_ceil(16) * 16;
    let span = p.groups * k_pad;
    let have = scratch.len();
    let (patches, _) =
        take_scratch::<i16>(scratch, PIXELS * span).ok_or(Error::ScratchTooSmall {
            needed: plan.scratch_bytes,
            actual: have,
        })?;
    patches.fill(0);
    let mut chunks = patches.chunks_exact_mut(span.max(1));
    let mut tiles: [&mut [i16]; PIXELS] =
        core::array::from_fn(|_| chunks.next().unwrap_or_default());
    let mut table = TapTable::new(plan);
    let out_per_group = fs.n.checked_div(p.groups).ok_or(Error::InvalidGroups)?;
    for b in 0..os.n {
        for oy in 0..os.h {
            let mut ox = 0;
            while ox < os.w {
                // The last tile of a row may be partial: its spare patches keep stale samples
                // whose sums are computed and dropped.
                let count = PIXELS.min(os.w - ox);
                for (px, tile) in tiles.iter_mut().enumerate().take(count) {
                    build_patch(
                        plan,
                        input,
                        offsets,
                        mask,
                        (b, oy, ox + px),
                        tile,
                        &mut table,
                    );
                }
                let o0 = os.offset(b, oy, ox, 0);
                for g in 0..p.groups {
                    let pg: [&[i16]; PIXELS] =
                        core::array::from_fn(|px| part(tiles[px], g * k_pad, k_pad));
                    let row = |co: usize| part(plan.weights, co * k, k);
                    let mut co = g * out_per_group;
                    let end = co + out_per_group;
                    // AVX-512: sixteen channels at a time, four four-row dots per patch, then
                    // bias and requantization on sixteen lanes.
                    #[cfg(vnni512)]
                    while co + 16 <= end {
                        let rows = core::array::from_fn(|r| row(co + r));
                        let y = super::vnni::block16(plan, pg, rows, co);
                        for (px, y) in y.iter().enumerate().take(count) {
                            part_mut(output, o0 + px * os.c + co, 16).copy_from_slice(y);
                        }
                        co += 16;
                    }
                    // Eight channels at a time: two four-row dots per patch, then bias and
                    // requantization on eight lanes (bit-identical to `DeformPlan::finish`).
                    while co + 8 <= end {
                        let lo = dot_tile(pg, [row(co), row(co + 1), row(co + 2), row(co + 3)]);
                        let hi = dot_tile(pg, [row(co + 4), row(co + 5), row(co + 6), row(co + 7)]);
                        for px in 0..count {
                            let q = finish_x8(plan, join(lo[px], hi[px]), co);
                            let dst = part_mut(output, o0 + px * os.c + co, 8);
                            for (d, v) in dst.iter_mut().zip(q) {
                                *d = v;
                            }
                        }
                        co += 8;
                    }
                    while co + 4 <= end {
                        let accs = dot_tile(pg, [row(co), row(co + 1), row(co + 2), row(co + 3)]);
                        for (px, acc) in accs.iter().enumerate().take(count) {
                            let dst = part_mut(output, o0 + px * os.c + co, 4);
                            for (j, (d, &a)) in dst.iter_mut().zip(acc).enumerate() {
                                *d = plan.finish(a, co + j);
                            }
                        }
                        co += 4;
                    }
                    while co < end {
                        let r = row(co);
                        for (px, patch) in pg.iter().enumerate().take(count) {
                            if let Some(d) = output.get_mut(o0 + px * os.c + co) {
                                *d = plan.finish(dot1(patch, 0, r), co);
                            }
                        }
                        co += 1;
                    }
                }
                ox += count;
            }
        }
    }
    Ok(())
}

/// Output pixels per tile: four (the plan's scratch holds four patches on every build). On
/// AVX-512 VNNI builds sixteen `zmm` accumulators, every weight vector read once per four
/// pixels, which keeps the weight stream from L2 below the `vpdpwssd` rate; elsewhere two
/// passes of four pixels × two rows ([`dot2x4`](crate::kernels::simd_util::dot2x4)), each
/// widened weight chunk used four times (two pixels × four rows used it twice; on the Zen 3
/// 32→16 140 → 129 µs, 128→128 14.2 → 14.0 ms, 336→256 247 → 244 ms).
pub(super) const PIXELS: usize = 4;

/// The tile's patches against four rows (`out[p][r]`): `vpdpwssd` on AVX-512 VNNI builds, the
/// portable `pmaddwd` dots elsewhere; the same exact integer sums.
#[inline(always)]
fn dot_tile(p: [&[i16]; PIXELS], rows: [&[i8]; 4]) -> [[i32; 4]; PIXELS] {
    #[cfg(vnni512)]
    {
        super::vnni::dot_quad(p, rows)
    }
    #[cfg(not(vnni512))]
    {
        use crate::kernels::simd_util::dot2x4;
        let (lo, hi) = (dot2x4(p, [rows[0], rows[1]]), dot2x4(p, [rows[2], rows[3]]));
        let mut out = [[0i32; 4]; PIXELS];
        for ((o, l), h) in out.iter_mut().zip(lo).zip(hi) {
            *o = [l[0], l[1], h[0], h[1]];
        }
        out
    }
}

/// Two four-channel sums side by side as eight lanes.
#[inline(always)]
fn join(lo: [i32; 4], hi: [i32; 4]) -> i32x8 {
    i32x8::from([lo[0], lo[1], lo[2], lo[3], hi[0], hi[1], hi[2], hi[3]])
}

/// [`DeformPlan::finish`] for channels `co..co + 8` on eight lanes: `acc + 16·bias` (wrapping,
/// as the scalar form), then the per-channel requantization.
#[inline(always)]
pub(super) fn finish_x8(plan: &DeformPlan<'_>, acc: i32x8, co: usize) -> [i8; 8] {
    let acc = match plan.bias {
        Some(b) => {
            let bias: &[i32; 8] = part(b, co, 8).try_into().unwrap_or(&[0; 8]);
            acc + (load_i32x8(bias) << super::SAMPLE_FRAC_BITS)
        }
        None => acc,
    };
    requant_x8(&plan.requant, acc, co)
}

/// The taps of one pixel and offset group, as the build's sampler reads them: corner-major
/// lanes on AVX-512 VNNI builds (`vnni::TapLanes`), [`Tap`]s elsewhere. Made once per call
/// (not per pixel: the table is kilobytes).
#[cfg(vnni512)]
pub(super) use super::vnni::TapLanes as TapTable;

/// The portable build's tap table: one [`Tap`] per tap.
#[cfg(not(vnni512))]
pub(super) struct TapTable([Tap; MAX_DEFORM_TAPS]);

#[cfg(not(vnni512))]
impl TapTable {
    /// An empty table for `plan`'s taps.
    pub(super) fn new(_plan: &DeformPlan<'_>) -> Self {
        TapTable([Tap::default(); MAX_DEFORM_TAPS])
    }
}

/// Writes every modulated sample of one output pixel into `patch`: group `g`'s segment starts at
/// `g·k_pad`, and inside it tap `t`, channel `ci` sits at `t·Cg + ci` (the OHWI row order).
/// AVX-512 VNNI builds sample with `vnni::build_patch`.
#[allow(clippy::too_many_arguments)]
pub(super) fn build_patch(
    plan: &DeformPlan<'_>,
    input: &[i8],
    offsets: &[i16],
    mask: Option<&[u8]>,
    at: (usize, usize, usize),
    patch: &mut [i16],
    table: &mut TapTable,
) {
    #[cfg(vnni512)]
    super::vnni::build_patch(plan, input, offsets, mask, at, patch, table);
    #[cfg(not(vnni512))]
    {
        let (b, oy, ox) = at;
        let fill = |tab: &mut TapTable, og: usize| {
            let fw = plan.filter.w.max(1);
            for (k, t) in tab.0.iter_mut().enumerate().take(plan.taps()) {
                plan.tap_into(offsets, mask, b, oy, ox, og, k / fw, k % fw, t);
            }
        };
        let sample = |tab: &TapTable, t: usize, c: usize, run: &mut [i16]| {
            if let Some(tap) = tab.0.get(t) {
                sample_run(plan, input, b, tap, c, run);
            }
        };
        build_patch_with(plan, patch, table, fill, sample);
    }
}

/// The loops of [`build_patch`] around a tap table: for each offset group `fill(table, og)`
/// computes its taps (steps 1–3), then for each tap `t` and each run of channels inside one
/// conv group `sample(table, t, c, run)` writes the samples of channels `c..c + run.len()`
/// (step 4) into `run`, the patch's range for them. Inlined into each build's sampler.
#[inline(always)]
pub(super) fn build_patch_with<T>(
    plan: &DeformPlan<'_>,
    patch: &mut [i16],
    table: &mut T,
    mut fill: impl FnMut(&mut T, usize),
    mut sample: impl FnMut(&T, usize, usize, &mut [i16]),
) {
    let (is, fs, p) = (plan.input, plan.filter, plan.params);
    let taps = plan.taps();
    let cg = fs.c;
    let k_pad = (taps * cg).div_ceil(16) * 16;
    // The plan has non-zero groups and channels; a zero leaves the patch as it is.
    let Some(cpo) = is.c.checked_div(p.offset_groups) else {
        return;
    };
    if cg == 0 {
        return;
    }
    for og in 0..p.offset_groups {
        fill(table, og);
        // Channels of this offset group, split where a conv group ends.
        let mut c = og * cpo;
        let c_end = c + cpo;
        while c < c_end {
            let g = c.checked_div(cg).unwrap_or(0);
            let run_end = c_end.min((g + 1) * cg);
            for t in 0..taps {
                // This run's samples of tap `t` (the plan sized the patch, so the range exists).
                let (lo, hi) = (
                    g * k_pad + t * cg + c - g * cg,
                    g * k_pad + t * cg + run_end - g * cg,
                );
                if let Some(run) = patch.get_mut(lo..hi) {
                    sample(table, t, c, run);
                }
            }
            c = run_end;
        }
    }
}

/// The portable sampler: step 4 for channels `c..c + run.len()` of image `b`, eight channels
/// at a time on i32 lanes over the corners that count, the last `len mod 8` by
/// [`DeformPlan::sample`]. AVX2 builds take whole sixteen-channel steps first in `avx2.rs`
/// (a tap with a corner weight of 32 768, a whole pixel, stays here: no i16 holds it).
#[cfg(not(vnni512))]
#[inline(always)]
fn sample_run(plan: &DeformPlan<'_>, input: &[i8], b: usize, tap: &Tap, c: usize, run: &mut [i16]) {
    let is = plan.input;
    let plane = is.h * is.w;
    let zp = i32x8::splat(plan.input_zero_point);
    let half = i32x8::splat(1 << 10);
    // The corners that count: their pixels' channels `c..c + run.len()`, and weights.
    let mut live: [(&[i8], i32); 4] = [(&[], 0); 4];
    let mut n = 0;
    for (&pixel, &wt) in tap.pixel.iter().zip(&tap.weight) {
        if wt != 0 {
            let at = (b * plane + pixel) * is.c + c;
            live[n % 4] = (part(input, at, run.len()), wt);
            n += 1;
        }
    }
    #[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
    let done = match n {
        1..=4 if tap.weight.iter().all(|&w| w < 1 << 15) => {
            // Every corner's row: one that does not count reads the first live row at weight 0.
            let rows =
                core::array::from_fn(|i| live.get(i).filter(|_| i < n).unwrap_or(&live[0]).0);
            let weights = core::array::from_fn(|i| if i < n { live[i].1 } else { 0 });
            super::avx2::sample16(rows, weights, plan.input_zero_point, run)
        }
        _ => 0,
    };
    #[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
    let done = 0;
    let live = live.get(..n).unwrap_or(&[]);
    let rest = run.get_mut(done..).unwrap_or_default();
    let (chunks, tail) = rest.as_chunks_mut::<8>();
    for (i, out) in chunks.iter_mut().enumerate() {
        let mut s = i32x8::ZERO;
        for &(row, wt) in live {
            s += (widen_i8x8_at(row, done + 8 * i) - zp) * i32x8::splat(wt);
        }
        // |v| ≤ 4080 (module docs), so the narrowing keeps every value.
        *out = i16x8::from_i32x8_truncate((s + half) >> 11).to_array();
    }
    let at = c + done + 8 * chunks.len();
    for (j, d) in tail.iter_mut().enumerate() {
        *d = plan.sample(input, b, tap, at + j) as i16;
    }
}
