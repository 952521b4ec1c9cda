//! AVX2 path of the dense convolution, for x86-64 builds with AVX2 and neither AVX-512 VNNI nor
//! AVX-VNNI (`cfg(avx2_conv)`, set by `core/build.rs`; AMD Zen 2/3, Intel before Ice Lake).
//! Bit-identical to [`super::reference`]: integer sums are exact, only their order changes.
//!
//! Without `vpdpbusd` the exact int8 product is `vpmaddwd` on i16: ORT's u8×s8 `vpmaddubsw`
//! saturates its i16 pair sums (255·127·2 > 2^15), so it is not an option for bit-identical
//! results. Both operands therefore go to i16 once: the patch holds `x − zp` (in −255..=255,
//! zero where the window leaves the input, "skip the tap"), and the weights are packed once per
//! call into **k-pairs**: block `b` of sixteen output channels holds, for every pair
//! `j = 0..⌈k/2⌉`, sixteen dwords `(w[c][2j], w[c][2j + 1])` as two i16 (0 past `k` and past
//! the last channel). One `vpmaddwd` of a pixel's broadcast patch dword against a packed vector
//! then adds `x[2j]·w[c][2j] + x[2j+1]·w[c][2j+1]` to eight channel sums, with no horizontal
//! reduction at the end (the portable path's `dot4x2` reduces every output).
//!
//! Overflow: a pair sum is at most 2·255·128 in magnitude, and a row has at most
//! `MAX_ACCUMULATION_DEPTH` = 65 536 products (the plan checks), so every partial sum is below
//! 65 536·255·128 < 2^31: the lanes' wrapping adds never wrap.
//!
//! The tile is `P` output pixels × `8·V` channels, `V` vectors of eight i32 sums per pixel:
//! - `V` = 2, `P` = 4 (sixteen channels, eight accumulators: enough independent chains to
//!   cover `vpmaddwd`'s latency at up to two per cycle; two weight loads and four broadcasts
//!   per pair);
//! - `V` = 3, `P` = 3 (24 channels, nine accumulators) where 24-channel blocks pad the channel
//!   count to no more lanes than 16-channel ones (17–24, 33–48, 65–72, … channels): 3×3 24→24
//!   672 → 549 µs; 48→48 the same within the noise. Four pixels of 24 channels (twelve
//!   accumulators) spilled: 3.68 → 5.19 ms on 48→48;
//! - `V` = 1, `P` = 4 for convs of at most eight channels (1×1 48→6: 377 → 269 µs).
//!
//! Weights are packed on the stack ([`PACK_DWORDS`]), as many blocks per pass as fit; each pass
//! runs every pixel (patches built again per pass: a few % where one block's weights are
//! tens of KiB, as on the paper's 336→256 fuser).
//!
//! Patches come from **row windows** where the geometry allows (one group, no horizontal
//! dilation, `stride_w·cin` even: [`WindowGeometry`]): per output row, each kernel row's input
//! row is converted to `x − zp` once, and every pixel's kernel rows are read in place from it,
//! one tile call per kernel row with the sums carried. The per-pixel gather converted every
//! input value once per tap (9× for a 3×3); it was a quarter of 3×3 24→24 and half the first
//! conv (cut out: 503 → 379 and 250 → 129 µs). Elsewhere (odd `stride_w·cin`, several groups)
//! a segment's patches are gathered per pixel.
//!
//! Throughput on the AMD EPYC (Zen 3) this was written on: a `vpmaddwd` + `vpaddd` stream
//! with four broadcasts per eight multiplies runs about 80 GMAC/s (1.6 multiplies per cycle
//! at 3.2 GHz), the ceiling of this formulation; the sign trick that would make `vpmaddubsw`
//! exact (`|x|` against `sign(x)·w`) ran 56 (docs/performance.md).

use super::{Conv2dPlan, ConvOut};
use crate::kernels::simd_util::{part, part_mut};
use core::arch::x86_64::*;

/// Packed-weight dwords on the stack: 128 KiB (a 16-channel block of the fuser's `k = 3024`
/// is 94.5 KiB).
pub(super) const PACK_DWORDS: usize = 32 * 1024;
/// Patches of a row segment, `x − zp` as i16, two per dword: 64 KiB. Each block's weights
/// are then read once per segment's tiles instead of every block once per four pixels, meant
/// to keep a block in L1; alternated against the per-four-pixel order (three rounds) it
/// measured the same within the noise on 48→48, 24→24, 64→64, 1×1 256 and the fuser.
pub(super) const PATCH_DWORDS: usize = 16 * 1024;
/// Longest patch in dwords (k-pairs): one 16-channel block's packed weights fit
/// [`PACK_DWORDS`] and a segment holds at least eight patches, so `k` up to 4 096
/// (3×3 over 455 channels). Longer rows run on the portable path.
const MAX_PAIRS: usize = PACK_DWORDS / 16;
/// Largest output channel count (the per-channel epilogue tables live on the stack, 12 KiB).
pub(super) const MAX_CHANNELS: usize = 1024;
/// Table length: the channels and a last block's lanes past them.
const TABLE: usize = MAX_CHANNELS + 24;

#[repr(C, align(32))]
pub(super) struct Patches(pub(super) [i32; PATCH_DWORDS]);

/// Runs a dense convolution on the AVX2 tile into `output` (int8 or i16). Returns `false`,
/// having written nothing, where the plan is outside the tile's limits (several groups, rows
/// longer than [`MAX_PAIRS`] pairs, more than [`MAX_CHANNELS`] outputs); the caller then runs
/// the portable path.
pub(super) fn eval<T: ConvOut>(plan: &Conv2dPlan<'_>, input: &[i8], output: &mut [T]) -> bool {
    let (fs, os) = (plan.filter, plan.output);
    let k = fs.h * fs.w * fs.c;
    let pairs = k.div_ceil(2);
    let n = fs.n;
    if plan.params.groups != 1
        || k == 0
        || pairs > MAX_PAIRS
        || n == 0
        || n > MAX_CHANNELS
        || os.c != n
        || output.len() != os.n * os.h * os.w * n
    {
        return false;
    }
    // 3×3 stride-1 convs: 2.25× fewer products (`winograd.rs`).
    if super::winograd::eval(plan, input, output) {
        return true;
    }
    let row_pairs = fs.h * (fs.w * fs.c).div_ceil(2);
    if n <= 8 {
        run_either::<T, 1, 4>(plan, input, output);
    } else if n.next_multiple_of(24) <= n.next_multiple_of(16)
        && pairs.max(row_pairs) * 24 <= PACK_DWORDS
    {
        run_either::<T, 3, 3>(plan, input, output);
    } else {
        run_either::<T, 2, 4>(plan, input, output);
    }
    true
}

/// [`run_windows`] where the geometry allows row windows, else [`run`] (per-pixel patches).
fn run_either<T: ConvOut, const V: usize, const P: usize>(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    output: &mut [T],
) {
    match WindowGeometry::new::<V, P>(plan) {
        Some(g) => run_windows::<T, V, P>(plan, input, output, g),
        None => run::<T, V, P>(plan, input, output),
    }
}

/// [`eval`] with `V` vectors per block and `P` pixels per tile (checks done).
fn run<T: ConvOut, const V: usize, const P: usize>(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    output: &mut [T],
) {
    let (fs, os) = (plan.filter, plan.output);
    let k = fs.h * fs.w * fs.c;
    let pairs = k.div_ceil(2);
    let n = fs.n;
    let width = 8 * V;
    let block_dwords = pairs * width;
    let blocks = n.div_ceil(width);
    // At least one block: `pairs ≤ MAX_PAIRS` fits 16 channels.
    let per_pass = (PACK_DWORDS / block_dwords).clamp(1, blocks);
    // Pixels per segment: whole groups of `2·P` patches in the buffer (at least one:
    // `pairs ≤ MAX_PAIRS = PATCH_DWORDS / 8`), no more than the row needs. A segment is a
    // multiple of `P`, so a tile never reads a patch past it.
    let step = 2 * P;
    let segment = (PATCH_DWORDS / pairs / step * step).clamp(step, os.w.next_multiple_of(step));
    let tables = EpilogueTables::new(plan);
    let mut packed = [0i32; PACK_DWORDS];
    // Zeroed once: a patch's dword past an odd `k` pairs `x[k − 1]` with a 0 that the gather
    // never overwrites (its packed weight is 0 too, so either way it adds nothing), and the
    // patches of a last group's missing pixels are computed and never stored.
    let mut patches = Patches([0; PATCH_DWORDS]);
    let row_len = os.w * n;
    let mut first = 0;
    while first < blocks {
        let count = per_pass.min(blocks - first);
        let pass = part_mut(&mut packed, 0, count * block_dwords);
        pack(plan.weights, k, 1, pairs, n, first * width, width, pass);
        for (r, out_row) in output.chunks_exact_mut(row_len).enumerate() {
            let (b, oy) = (r / os.h, r % os.h);
            let mut s0 = 0;
            while s0 < os.w {
                let len = segment.min(os.w - s0);
                for (i, p) in patches.0.chunks_exact_mut(pairs).take(len).enumerate() {
                    let halves: &mut [i16] = bytemuck::cast_slice_mut(p);
                    super::simd::gather(plan, input, b, oy, s0 + i, part_mut(halves, 0, k));
                }
                for (q, weights) in pass.chunks_exact(block_dwords).enumerate() {
                    let c0 = (first + q) * width;
                    let live = width.min(n - c0);
                    for g in (0..len).step_by(P) {
                        let group: [&[i32]; P] =
                            core::array::from_fn(|i| part(&patches.0, (g + i) * pairs, pairs));
                        let sums = tile::<V, P>(group, weights);
                        for (i, s) in sums.iter().enumerate().take(len - g) {
                            let out = part_mut(out_row, (s0 + g + i) * n + c0, live);
                            finish(plan, &tables, c0, s, out);
                        }
                    }
                }
                s0 += len;
            }
        }
        first += count;
    }
}

/// The row windows of the AVX2 tile (as `conv::RowWindows` for the VNNI tiles, in i16): for
/// one output row and a segment of `pixels` output pixels, kernel row `ky`'s input row holds
/// `x − zp` as i16 from `ky·stride` over the `cols` padded columns the segment reads (zero in
/// the padding and for rows outside the input), then zeros up to `stride`. Pixel `ox` of the
/// segment reads kernel row `ky` as `row_pairs` dwords from `ky·stride + ox·stride_w·cin`: the
/// tile's patch without a gather, each input row converted once per output row reading it
/// instead of once per tap. Needs one group, no horizontal dilation and `stride_w·cin` even (so
/// every pixel's run starts on a dword); a kernel row of odd length reads one i16 past its end,
/// against a zero weight (`pack`'s row padding), which the slack keeps inside the window.
#[derive(Clone, Copy, Debug)]
struct WindowGeometry {
    /// Output pixels per segment (a multiple of `P`, or the whole row).
    pixels: usize,
    /// Padded input columns a full segment reads.
    cols: usize,
    /// i16 per kernel row's window: `cols·cin` and at least two of slack, even.
    stride: usize,
    /// Pairs per kernel row: `⌈kw·cin / 2⌉`.
    row_pairs: usize,
}

impl WindowGeometry {
    fn new<const V: usize, const P: usize>(plan: &Conv2dPlan<'_>) -> Option<Self> {
        let (is, fs, os, p) = (plan.input, plan.filter, plan.output, plan.params);
        // (Plans have no zero dimension; `os.w == 0` keeps `pixels − 1` below from wrapping
        // for a hand-built one.)
        let unsupported = p.groups != 1 || p.dilation_w != 1 || (p.stride_w * is.c) % 2 != 0;
        if unsupported || fs.h == 0 || os.w == 0 {
            return None;
        }
        let row_pairs = (fs.w * is.c).div_ceil(2);
        if fs.h * row_pairs * 8 * V > PACK_DWORDS {
            return None;
        }
        let budget = 2 * PATCH_DWORDS / fs.h;
        let stride_of = |pixels: usize| -> Option<usize> {
            let cols = (pixels - 1).checked_mul(p.stride_w)?.checked_add(fs.w)?;
            Some((cols.checked_mul(is.c)? + 2).next_multiple_of(2))
        };
        // As many whole tiles as the buffer holds, no more than the row.
        let mut pixels = os.w.next_multiple_of(P);
        while pixels > P && stride_of(pixels).is_none_or(|s| s > budget) {
            pixels -= P;
        }
        let stride = stride_of(pixels).filter(|&s| s <= budget)?;
        let cols = (pixels - 1) * p.stride_w + fs.w;
        Some(WindowGeometry {
            pixels,
            cols,
            stride,
            row_pairs,
        })
    }
}

/// [`run`] with patches read in place from row windows ([`WindowGeometry`]).
fn run_windows<T: ConvOut, const V: usize, const P: usize>(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    output: &mut [T],
    geo: WindowGeometry,
) {
    let (fs, os, p) = (plan.filter, plan.output, plan.params);
    let k = fs.h * fs.w * fs.c;
    let n = fs.n;
    let width = 8 * V;
    let rp = geo.row_pairs;
    let block_dwords = fs.h * rp * width;
    let blocks = n.div_ceil(width);
    let per_pass = (PACK_DWORDS / block_dwords).clamp(1, blocks);
    let tables = EpilogueTables::new(plan);
    let mut packed = [0i32; PACK_DWORDS];
    let mut windows = Patches([0; PATCH_DWORDS]);
    // A pixel's run in dwords: `stride_w·cin` is even, so every run starts on one.
    let step = p.stride_w * fs.c / 2;
    let stride = geo.stride / 2;
    let row_len = os.w * n;
    let mut first = 0;
    while first < blocks {
        let count = per_pass.min(blocks - first);
        let pass = part_mut(&mut packed, 0, count * block_dwords);
        pack(plan.weights, k, fs.h, rp, n, first * width, width, pass);
        for (r, out_row) in output.chunks_exact_mut(row_len).enumerate() {
            let (b, oy) = (r / os.h, r % os.h);
            let mut s0 = 0;
            while s0 < os.w {
                let len = geo.pixels.min(os.w - s0);
                let halves: &mut [i16] = bytemuck::cast_slice_mut(&mut windows.0);
                build_windows(plan, input, b, oy, s0 * p.stride_w, geo, halves);
                for (q, weights) in pass.chunks_exact(block_dwords).enumerate() {
                    let c0 = (first + q) * width;
                    let live = width.min(n - c0);
                    for g in (0..len).step_by(P) {
                        // A last tile's missing pixels repeat its last one (computed, not
                        // stored), so every run is whole and inside the windows.
                        let at = |i: usize| (g + i).min(len - 1) * step;
                        let mut sums = [[zero_vector(); V]; P];
                        for ky in 0..fs.h {
                            let group: [&[i32]; P] =
                                core::array::from_fn(|i| part(&windows.0, ky * stride + at(i), rp));
                            let w = part(weights, ky * rp * width, rp * width);
                            sums = tile_from::<V, P>(sums, group, w);
                        }
                        for (i, s) in sums.iter().enumerate().take(len - g) {
                            let out = part_mut(out_row, (s0 + g + i) * n + c0, live);
                            finish(plan, &tables, c0, s, out);
                        }
                    }
                }
                s0 += len;
            }
        }
        first += count;
    }
}

/// Fills the row windows ([`WindowGeometry`]) of output row (b, oy) for the segment whose
/// first padded input column is `x0`: `geo.cols` columns per kernel row (fewer past the
/// padded row's end, left zero), the rest of each stride zero.
fn build_windows(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    b: usize,
    oy: usize,
    x0: usize,
    geo: WindowGeometry,
    win: &mut [i16],
) {
    let (is, fs, p) = (plan.input, plan.filter, plan.params);
    let zp = plan.input_zero_point;
    let c = is.c;
    // The input proper is padded columns `left .. left + w`; the window's columns inside it
    // are `lo .. hi` (`x0 ≤ lo ≤ hi ≤ x0 + cols`; empty in the padding, and then the source
    // offset is not read).
    let (left, end) = (p.padding.left, p.padding.left + is.w);
    let lo = x0.max(left).min(x0 + geo.cols);
    let hi = (x0 + geo.cols).min(end).max(lo);
    for ky in 0..fs.h {
        let buf = part_mut(win, ky * geo.stride, geo.stride);
        let iy = (oy * p.stride_h + ky * p.dilation_h) as isize - p.padding.top as isize;
        if iy < 0 || iy >= is.h as isize {
            buf.fill(0);
            continue;
        }
        let (pad_left, rest) = buf.split_at_mut(((lo - x0) * c).min(buf.len()));
        pad_left.fill(0);
        let (mid, pad_right) = rest.split_at_mut(((hi - lo) * c).min(rest.len()));
        let src = part(
            input,
            is.offset(b, iy as usize, lo.saturating_sub(left), 0),
            mid.len(),
        );
        for (d, &x) in mid.iter_mut().zip(src) {
            *d = (x as i32 - zp) as i16;
        }
        pad_right.fill(0);
    }
}

/// Packs output channels `c0..c0 + width·blocks` (zero past `n`) of the OHWI `weights` into
/// k-pair blocks of `width` channels (module docs), filling all of `dst`: as one row of `k`
/// (`rows` = 1) or as `rows` kernel rows of `k / rows` weights, each padded to `row_pairs`
/// pairs (row windows: a pixel's kernel rows are separate runs, so no pair may span two).
#[allow(clippy::too_many_arguments)]
fn pack(
    weights: &[i8],
    k: usize,
    rows: usize,
    row_pairs: usize,
    n: usize,
    c0: usize,
    width: usize,
    dst: &mut [i32],
) {
    let row_len = k / rows.max(1);
    for (q, block) in dst.chunks_exact_mut(rows * row_pairs * width).enumerate() {
        for (lane, c) in (c0 + q * width..c0 + (q + 1) * width).enumerate() {
            let filter = if c < n { part(weights, c * k, k) } else { &[] };
            let mut at = lane;
            for r in 0..rows {
                let row = part(filter, r * row_len, row_len);
                let (whole, odd) = row.as_chunks::<2>();
                for &[lo, hi] in whole {
                    if let Some(d) = block.get_mut(at) {
                        *d = pair(lo, hi);
                    }
                    at += width;
                }
                let filled = whole.len() + odd.len();
                if let Some(&lo) = odd.first() {
                    if let Some(d) = block.get_mut(at) {
                        *d = pair(lo, 0);
                    }
                    at += width;
                }
                // Past the row (channels past `n`, or nothing left of it): zero weights.
                for _ in filled..row_pairs {
                    if let Some(d) = block.get_mut(at) {
                        *d = 0;
                    }
                    at += width;
                }
            }
        }
    }
}

/// Two i8 weights as the i16 pair of one dword, `lo` in the low half (as `vpmaddwd` pairs).
#[inline(always)]
fn pair(lo: i8, hi: i8) -> i32 {
    ((hi as i16 as i32) << 16) | (lo as i16 as u16 as i32)
}

/// The `P` pixels' sums of one block of `8·V` channels: `[pixel][vector]`, channels in order.
/// `P` is 4, or 3 with `V` = 3 (nine accumulators; twelve spilled).
#[inline(always)]
pub(super) fn tile<const V: usize, const P: usize>(
    patches: [&[i32]; P],
    weights: &[i32],
) -> [[__m256i; V]; P] {
    tile_from::<V, P>([[zero_vector(); V]; P], patches, weights)
}

/// [`tile`] adding to the sums `acc` (a row-window pixel's kernel rows, one call each).
#[inline(always)]
pub(super) fn tile_from<const V: usize, const P: usize>(
    acc: [[__m256i; V]; P],
    patches: [&[i32]; P],
    weights: &[i32],
) -> [[__m256i; V]; P] {
    let at = |i: usize| patches.get(i).copied().unwrap_or(&[]);
    let start = |i: usize| acc.get(i).copied().unwrap_or([zero_vector(); V]);
    let mut out = [[zero_vector(); V]; P];
    if P == 3 {
        let acc = [start(0), start(1), start(2)];
        // SAFETY: this module is compiled only under `cfg(avx2_conv)`, which core/build.rs sets
        // only when the whole build enables avx2: the target CPU has it.
        let sums = unsafe { tile3_avx2::<V>(acc, [at(0), at(1), at(2)], weights) };
        for (o, s) in out.iter_mut().zip(sums) {
            *o = s;
        }
    } else {
        let acc = [start(0), start(1), start(2), start(3)];
        // SAFETY: as above.
        let sums = unsafe { tile4_avx2::<V>(acc, [at(0), at(1), at(2), at(3)], weights) };
        for (o, s) in out.iter_mut().zip(sums) {
            *o = s;
        }
    }
    out
}

/// A zero vector outside a `target_feature` function.
#[inline(always)]
pub(super) fn zero_vector() -> __m256i {
    bytemuck::cast([0i32; 8])
}

// Zipped iterators, not indices, in both tiles: every access is then free of bounds checks (an
// indexed form of this loop ran the 1×1 256→256 bench at 32 ms instead of 20).

#[inline]
#[target_feature(enable = "avx2")]
fn tile4_avx2<const V: usize>(
    mut acc: [[__m256i; V]; 4],
    patches: [&[i32]; 4],
    weights: &[i32],
) -> [[__m256i; V]; 4] {
    let (w, _) = weights.as_chunks::<8>();
    let [p0, p1, p2, p3] = patches;
    for ((((w, &a), &b), &c), &d) in w.chunks_exact(V).zip(p0).zip(p1).zip(p2).zip(p3) {
        let w: [__m256i; V] = core::array::from_fn(|v| bytemuck::cast(w[v]));
        for (s, x) in acc.iter_mut().zip([a, b, c, d]) {
            let x = _mm256_set1_epi32(x);
            for (a, &wv) in s.iter_mut().zip(&w) {
                *a = _mm256_add_epi32(*a, _mm256_madd_epi16(x, wv));
            }
        }
    }
    acc
}

#[inline]
#[target_feature(enable = "avx2")]
fn tile3_avx2<const V: usize>(
    mut acc: [[__m256i; V]; 3],
    patches: [&[i32]; 3],
    weights: &[i32],
) -> [[__m256i; V]; 3] {
    let (w, _) = weights.as_chunks::<8>();
    let [p0, p1, p2] = patches;
    for (((w, &a), &b), &c) in w.chunks_exact(V).zip(p0).zip(p1).zip(p2) {
        let w: [__m256i; V] = core::array::from_fn(|v| bytemuck::cast(w[v]));
        for (s, x) in acc.iter_mut().zip([a, b, c]) {
            let x = _mm256_set1_epi32(x);
            for (a, &wv) in s.iter_mut().zip(&w) {
                *a = _mm256_add_epi32(*a, _mm256_madd_epi16(x, wv));
            }
        }
    }
    acc
}

/// Per-channel bias, multiplier and shift, contiguous, so that a block's eight lanes are one
/// slice each (0 past the last channel).
pub(super) struct EpilogueTables {
    bias: [i32; TABLE],
    mult: [i32; TABLE],
    shift: [i32; TABLE],
}

impl EpilogueTables {
    pub(super) fn new(plan: &Conv2dPlan<'_>) -> Self {
        let mut t = EpilogueTables {
            bias: [0; TABLE],
            mult: [0; TABLE],
            shift: [0; TABLE],
        };
        let n = plan.filter.n.min(MAX_CHANNELS);
        for c in 0..n {
            let (m, s) = plan.requant.channel(c);
            t.bias[c] = plan.bias.and_then(|b| b.get(c)).copied().unwrap_or(0);
            t.mult[c] = m;
            t.shift[c] = s;
        }
        t
    }
}

/// Bias (wrapping, as the reference's add), requantization and clamp of one pixel's block of
/// sums into `out` (its first `out.len()` ≤ `8·V` channels, from channel `c0`).
#[inline(always)]
pub(super) fn finish<T: ConvOut, const V: usize>(
    plan: &Conv2dPlan<'_>,
    tables: &EpilogueTables,
    c0: usize,
    sums: &[__m256i; V],
    out: &mut [T],
) {
    for (h, (s, o)) in sums.iter().zip(out.chunks_mut(8)).enumerate() {
        let c = c0 + 8 * h;
        let lanes = |t: &[i32; TABLE]| -> [i32; 8] {
            t.get(c..c + 8)
                .and_then(|x| x.try_into().ok())
                .unwrap_or([0; 8])
        };
        // SAFETY: as in `tile` (avx2 in the whole build).
        let biased = unsafe { _mm256_add_epi32(*s, bytemuck::cast(lanes(&tables.bias))) };
        let biased = wide::i32x8::from(bytemuck::cast::<__m256i, [i32; 8]>(biased));
        let v = T::finish_prepared(plan, biased, lanes(&tables.mult), lanes(&tables.shift));
        // A whole half as one fixed-size copy (a variable-length one became a `memcpy` call in
        // the VNNI tile's epilogue); a last block's partial half element by element.
        match <&mut [T; 8]>::try_from(&mut *o) {
            Ok(whole) => *whole = v,
            Err(_) => {
                for (d, &x) in o.iter_mut().zip(v.iter()) {
                    *d = x;
                }
            }
        }
    }
}
