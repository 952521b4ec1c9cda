//! Exact integer Winograd F(2×2, 3×3) for the AVX2 conv (`cfg(avx2_conv)`): dense 3×3 convs of
//! stride 1 and dilation 1 over [`MIN_INPUT_CHANNELS`]..=[`MAX_INPUT_CHANNELS`] channels.
//! Bit-identical to [`super::reference`]: every step is integer arithmetic whose result is
//! exact.
//!
//! Why: on a CPU without VNNI the exact int8 product is `vpmaddwd` (`avx2.rs`), whose tile
//! already runs near its ceiling; the only way left to go faster is fewer products. Winograd's
//! F(2×2, 3×3) makes a 2×2 block of outputs from 16 products per input channel instead of 36
//! (2.25× fewer), at the price of transforms that are additions only.
//!
//! The algorithm (Lavin & Gray 2015), per 2×2 output tile and input channel: the 4×4 input
//! window `d` becomes `V = Bᵀ d B`, the 3×3 kernel `g` becomes `U = G₂ g G₂ᵀ`, and
//! `Y = Aᵀ [Σ_c U ⊙ V] A` with
//!
//! ```text
//!      | 1  0 -1  0 |        | 2  0  0 |
//! Bᵀ = | 0  1  1  0 |   G₂ = | 1  1  1 |   Aᵀ = | 1  1  1  0 |
//!      | 0 -1  1  0 |        | 1 -1  1 |        | 0  1 -1 -1 |
//!      | 0  1  0 -1 |        | 0  0  2 |
//! ```
//!
//! `G₂` is twice the textbook `G` (whose halves are not integers), so `Y = 4·S`, four times the
//! exact sums `S` of the reference, and the sums are `Y >> 2`.
//!
//! Number formats and bounds:
//! - `d` holds `x − zp` in −255..=255 (0 where the window leaves the input, as the reference
//!   skips those taps). Each `V` entry adds or subtracts four of them: |V| ≤ 1 020, an i16.
//! - Each `U` entry is `Σ G₂[a][i]·g[i][j]·G₂[b][j]`; the rows of `G₂` sum to at most 3 in
//!   magnitude, so |U| ≤ 3·3·128 = 1 152, an i16.
//! - `vpmaddwd` of two (V, U) channel pairs is at most 2·1 020·1 152 < 2^22: exact in i32.
//! - The sums over channels and the output transform use wrapping i32 adds. They are ring
//!   operations, so the result is `4·S` modulo 2^32; `|S| ≤ 9·C·255·128`, and with
//!   `C ≤ MAX_INPUT_CHANNELS` = 256, `|4·S| < 2^29`: the wrapped value *is* `4·S`, and the
//!   arithmetic shift by 2 is exact. (The intermediates may wrap; the result cannot.)
//!
//! Layout: the weights are transformed and packed once per call (as the direct tile packs
//! them) into blocks of `8·V` output channels, each block 16 matrices `[ξ][channel pair][lane]`
//! of i16 pairs (0 past the input and output channels); a tile's transformed input is 16 rows
//! `[ξ][channel pair]` of i16 pairs. One Winograd position `ξ` of a block is then exactly the
//! direct tile's k-pair product (`super::avx2::tile`) with `k = C`.

use super::avx2::{finish, tile, zero_vector, EpilogueTables, Patches, PACK_DWORDS, PATCH_DWORDS};
use super::{Conv2dPlan, ConvOut};
use crate::kernels::simd_util::{part, part_mut};
use core::arch::x86_64::__m256i;
use wide::{i16x16, i32x8, i8x16};

/// Largest input channel count: one 16-channel block's 16 transformed matrices fit
/// [`PACK_DWORDS`] (16·128 pairs·16 lanes), and it keeps `4·S` below 2^31 (module docs).
pub(super) const MAX_INPUT_CHANNELS: usize = 256;
/// Smallest input channel count that runs faster here than on the direct tile: with fewer,
/// the per-position loops are too short and the transforms and the epilogue dominate
/// (`ab.sh`, three rounds: 3×3 24→24 at 48×88 523 → 663 µs, 32→32 at 100×100 1 841 → 1 597,
/// 48→48 3 600 → 2 640, 64→48 4 787 → 3 114, 64→64 at 64×176 6 684 → 5 173).
const MIN_INPUT_CHANNELS: usize = 32;
/// Largest output channel count (the direct tile's epilogue tables).
const MAX_CHANNELS: usize = super::avx2::MAX_CHANNELS;
/// Winograd positions per tile (4×4).
const POSITIONS: usize = 16;
/// A segment's transformed input columns, in chunks of sixteen channels: `2·len + 2` columns
/// of 4 rows of `⌈C/16⌉` chunks (36 KiB; the segment is shortened to fit, at least 8 tiles
/// at `C` = 256).
const COLUMN_CHUNKS: usize = 1152;

#[repr(C, align(32))]
struct Columns([[i16; 16]; COLUMN_CHUNKS]);

/// Runs a 3×3, stride-1, dilation-1 dense conv with Winograd F(2×2, 3×3) into `output`.
/// Returns `false`, having written nothing, for any other geometry or past the limits above;
/// the caller then runs the direct tile.
pub(super) fn eval<T: ConvOut>(plan: &Conv2dPlan<'_>, input: &[i8], output: &mut [T]) -> bool {
    let (fs, is, os, p) = (plan.filter, plan.input, plan.output, plan.params);
    if p.groups != 1
        || (fs.h, fs.w) != (3, 3)
        || (p.stride_h, p.stride_w, p.dilation_h, p.dilation_w) != (1, 1, 1, 1)
        || fs.c < MIN_INPUT_CHANNELS
        || fs.c > MAX_INPUT_CHANNELS
        || fs.c != is.c
        || fs.n == 0
        || fs.n > MAX_CHANNELS
        || os.c != fs.n
        || output.len() != os.n * os.h * os.w * fs.n
        || input.len() != is.n * is.h * is.w * is.c
    {
        return false;
    }
    let (n, pairs) = (fs.n, fs.c.div_ceil(2));
    // The tile shapes of the direct path, chosen the same way (`avx2::eval`).
    let wide =
        n.next_multiple_of(24) <= n.next_multiple_of(16) && POSITIONS * pairs * 24 <= PACK_DWORDS;
    // SAFETY: this module is compiled only under `cfg(avx2_conv)`, which core/build.rs sets
    // only when the whole build enables avx2: the target CPU has it.
    unsafe {
        if n <= 8 {
            run::<T, 1, 4>(plan, input, output);
        } else if wide {
            run::<T, 3, 3>(plan, input, output);
        } else {
            run::<T, 2, 4>(plan, input, output);
        }
    }
    true
}

/// [`eval`] with `V` vectors per block and `P` tiles per call of the product (checks done).
/// An avx2 function so that the tile, the transforms and the epilogue inline into it (from a
/// plain function the tile stayed a call whose returned sums went through `memmove`: 2× the
/// direct path's time on 48→48).
#[target_feature(enable = "avx2")]
fn run<T: ConvOut, const V: usize, const P: usize>(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    output: &mut [T],
) {
    let (fs, os) = (plan.filter, plan.output);
    let (n, pairs) = (fs.n, fs.c.div_ceil(2));
    let width = 8 * V;
    let matrix = pairs * width;
    let block_dwords = POSITIONS * matrix;
    let blocks = n.div_ceil(width);
    // At least one block: `pairs ≤ 128` fits 16 channels (and 24 where `eval` chose them).
    let per_pass = (PACK_DWORDS / block_dwords).clamp(1, blocks);
    let tile_dwords = POSITIONS * pairs;
    let (tiles_h, tiles_w) = (os.h.div_ceil(2), os.w.div_ceil(2));
    // Tiles per segment: a multiple of `P` (a group never reads past the segment), at least
    // one group (`16·128·8 = PATCH_DWORDS`), no more than the row needs.
    // Column transforms of a segment: `2·len + 2` columns of 4 rows of `chunks` vectors.
    let chunks = fs.c.div_ceil(16);
    let column = 4 * chunks;
    let fit = (PATCH_DWORDS / tile_dwords).min((COLUMN_CHUNKS / column - 2) / 2);
    let segment = (fit / P * P).clamp(P, tiles_w.next_multiple_of(P));
    let tables = EpilogueTables::new(plan);
    let mut packed = [0i32; PACK_DWORDS];
    // Zeroed once: with an odd channel count, each row's last dword pairs the last channel
    // with a slot the transform never writes (its weight is 0 too); the tiles of a last
    // group's missing columns are computed and never stored.
    let mut patches = Patches([0; PATCH_DWORDS]);
    let mut columns = Columns([[0; 16]; COLUMN_CHUNKS]);
    let pad = plan.params.padding;
    let mut m = [[[zero_vector(); V]; POSITIONS]; P];
    let mut first = 0;
    while first < blocks {
        let count = per_pass.min(blocks - first);
        let pass = part_mut(&mut packed, 0, count * block_dwords);
        pack(plan, pairs, first * width, width, pass);
        for b in 0..os.n {
            for ty in 0..tiles_h {
                let mut s0 = 0;
                while s0 < tiles_w {
                    let len = segment.min(tiles_w - s0);
                    // The segment's input columns down the tile row (`Bᵀ d` of each), then
                    // each tile from its four columns (`· B`): neighbouring tiles share two.
                    let y0 = (2 * ty) as isize - pad.top as isize;
                    let x0 = (2 * s0) as isize - pad.left as isize;
                    transform_columns(plan, input, b, y0, x0, 2 * len + 2, &mut columns.0);
                    let tiles = patches.0.chunks_exact_mut(tile_dwords).take(len);
                    for (t, v) in tiles.enumerate() {
                        let c = columns.0.get(2 * t * column..).unwrap_or(&[]);
                        transform_tile(c, chunks, 2 * pairs, bytemuck::cast_slice_mut(v));
                    }
                    for (q, weights) in pass.chunks_exact(block_dwords).enumerate() {
                        let c0 = (first + q) * width;
                        for g in (0..len).step_by(P) {
                            // Every position of every tile is written before it is read.
                            for (xi, u) in weights.chunks_exact(matrix).enumerate() {
                                let group: [&[i32]; P] = core::array::from_fn(|i| {
                                    part(&patches.0, ((g + i) * POSITIONS + xi) * pairs, pairs)
                                });
                                for (mi, s) in m.iter_mut().zip(tile::<V, P>(group, u)) {
                                    mi[xi] = s;
                                }
                            }
                            for (i, mi) in m.iter().enumerate().take(len - g) {
                                let tx = s0 + g + i;
                                store(plan, &tables, output, (b, ty, tx), c0, mi);
                            }
                        }
                    }
                    s0 += len;
                }
            }
        }
        first += count;
    }
}

/// The output transform of one tile's block (`Aᵀ M A`, then `>> 2`: module docs) and the
/// epilogue of its pixels inside the output (a last row or column of tiles may hang over).
#[inline(always)]
fn store<T: ConvOut, const V: usize>(
    plan: &Conv2dPlan<'_>,
    tables: &EpilogueTables,
    output: &mut [T],
    (b, ty, tx): (usize, usize, usize),
    c0: usize,
    m: &[[__m256i; V]; POSITIONS],
) {
    let (os, n) = (plan.output, plan.filter.n);
    let live = (8 * V).min(n - c0);
    let y = output_transform(m);
    for (d, sums) in y.iter().enumerate() {
        let (oy, ox) = (2 * ty + d / 2, 2 * tx + d % 2);
        if oy < os.h && ox < os.w {
            let out = part_mut(output, os.offset(b, oy, ox, c0), live);
            finish(plan, tables, c0, sums, out);
        }
    }
}

/// `Aᵀ M A >> 2` lane by lane: the 2×2 outputs `[y00, y01, y10, y11]` from the 4×4 `M`
/// (wrapping adds: exact at the end, module docs).
#[inline(always)]
fn output_transform<const V: usize>(m: &[[__m256i; V]; POSITIONS]) -> [[__m256i; V]; 4] {
    let mut y = [[zero_vector(); V]; 4];
    for v in 0..V {
        let at = |r: usize, c: usize| -> i32x8 { bytemuck::cast(m[r * 4 + c][v]) };
        // Rows: t0 = M0 + M1 + M2, t1 = M1 − M2 − M3 (per column).
        let t0: [i32x8; 4] = core::array::from_fn(|c| at(0, c) + at(1, c) + at(2, c));
        let t1: [i32x8; 4] = core::array::from_fn(|c| at(1, c) - at(2, c) - at(3, c));
        // Columns, the same combination.
        for (r, t) in [t0, t1].iter().enumerate() {
            let left = t[0] + t[1] + t[2];
            let right = t[1] - t[2] - t[3];
            y[2 * r][v] = bytemuck::cast(left >> 2);
            y[2 * r + 1][v] = bytemuck::cast(right >> 2);
        }
    }
    y
}

/// `Bᵀ d` of `count` input columns from `x0` (negative or past the input: zeros) down the
/// four input rows from `y0` of image `b`, into `dst`: per column, 4 rows of `⌈C/16⌉` chunks
/// of sixteen channels (lanes past `C` hold `−zp` and are never stored into a tile).
///
/// Whole chunks go through fixed-size arrays (`as_chunks`): the first form, through offset
/// helpers with a length per access, spent about 1 100 cycles per tile in the two transforms
/// (a quarter of 3×3 64→48).
fn transform_columns(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    b: usize,
    y0: isize,
    x0: isize,
    count: usize,
    dst: &mut [[i16; 16]],
) {
    let is = plan.input;
    let cin = is.c;
    let chunks = cin.div_ceil(16);
    let zp = i16x16::splat(plan.input_zero_point as i16);
    // Each input row's start, or `None` above or below the input.
    let rows: [Option<usize>; 4] = core::array::from_fn(|r| {
        let iy = y0 + r as isize;
        (iy >= 0 && (iy as usize) < is.h).then(|| is.offset(b, iy as usize, 0, 0))
    });
    let widen = |x: &[i8; 16]| i16x16::from_i8x16(i8x16::from(*x)) - zp;
    for (i, col) in dst.chunks_exact_mut(4 * chunks).take(count).enumerate() {
        let ix = x0 + i as isize;
        if ix < 0 || ix as usize >= is.w {
            col.fill([0; 16]);
            continue;
        }
        // The column's four pixels (empty outside the input: their taps are 0).
        let pixel: [&[i8]; 4] =
            rows.map(|r| r.map_or(&[][..], |o| part(input, o + ix as usize * cin, cin)));
        let whole: [&[[i8; 16]]; 4] = pixel.map(|p| p.as_chunks::<16>().0);
        for c in 0..chunks {
            let d: [i16x16; 4] = if c < cin / 16 {
                whole.map(|w| w.get(c).map_or(i16x16::ZERO, widen))
            } else {
                // The partial last chunk (`C` not a multiple of 16).
                pixel.map(|p| {
                    let mut x = [0i8; 16];
                    for (d, &s) in x.iter_mut().zip(p.get(16 * c..).unwrap_or(&[])) {
                        *d = s;
                    }
                    if p.is_empty() {
                        i16x16::ZERO
                    } else {
                        widen(&x)
                    }
                })
            };
            for (r, x) in bt(d).iter().enumerate() {
                if let Some(o) = col.get_mut(r * chunks + c) {
                    *o = x.to_array();
                }
            }
        }
    }
}

/// `(Bᵀ d) B` of one tile from its four transformed columns (`columns`, from the tile's first,
/// laid out as [`transform_columns`] writes them) into `v` (`[ξ][channel]`, rows of `row` =
/// `2·⌈C/2⌉` i16).
#[inline(always)]
fn transform_tile(columns: &[[i16; 16]], chunks: usize, row: usize, v: &mut [i16]) {
    let at = |j: usize, i: usize, c: usize| -> i16x16 {
        columns
            .get((4 * j + i) * chunks + c)
            .map_or(i16x16::ZERO, |x| i16x16::from(*x))
    };
    if row == 16 * chunks {
        // Rows of whole chunks (`C` a multiple of 16): the tile as chunks too.
        let (v, _) = v.as_chunks_mut::<16>();
        for i in 0..4 {
            for c in 0..chunks {
                let y = bt([at(0, i, c), at(1, i, c), at(2, i, c), at(3, i, c)]);
                for (j, y) in y.iter().enumerate() {
                    if let Some(o) = v.get_mut((4 * i + j) * chunks + c) {
                        *o = y.to_array();
                    }
                }
            }
        }
        return;
    }
    for i in 0..4 {
        for c in 0..chunks {
            let y = bt([at(0, i, c), at(1, i, c), at(2, i, c), at(3, i, c)]);
            for (j, y) in y.iter().enumerate() {
                store16(v, (4 * i + j) * row + 16 * c, 16.min(row - 16 * c), *y);
            }
        }
    }
}

/// The first `live` ≤ 16 lanes of `x` into `s` from `at` (one 32-byte store when whole).
#[inline(always)]
fn store16(s: &mut [i16], at: usize, live: usize, x: i16x16) {
    let dst = part_mut(s, at, live);
    match <&mut [i16; 16]>::try_from(&mut *dst) {
        Ok(whole) => *whole = x.to_array(),
        Err(_) => {
            for (d, &v) in dst.iter_mut().zip(x.as_array_ref()) {
                *d = v;
            }
        }
    }
}

/// `Bᵀ x` of one column of four (i16; |result| ≤ 2·max|x|).
#[inline(always)]
fn bt([x0, x1, x2, x3]: [i16x16; 4]) -> [i16x16; 4] {
    [x0 - x2, x1 + x2, x2 - x1, x1 - x3]
}

/// Transforms (`G₂ g G₂ᵀ`) and packs output channels `c0..c0 + width·blocks` of the OHWI
/// 3×3 weights into `dst`: block, then position `ξ`, then channel pair, then lane, as i16
/// pairs (module docs); 0 past the input and output channels. Fills all of `dst`.
fn pack(plan: &Conv2dPlan<'_>, pairs: usize, c0: usize, width: usize, dst: &mut [i32]) {
    dst.fill(0);
    let (n, cin) = (plan.filter.n, plan.filter.c);
    let halves: &mut [i16] = bytemuck::cast_slice_mut(dst);
    let matrix = 2 * pairs * width;
    for (q, block) in halves.chunks_exact_mut(POSITIONS * matrix).enumerate() {
        for lane in 0..width {
            let co = c0 + q * width + lane;
            if co >= n {
                break;
            }
            let w = part(plan.weights, co * 9 * cin, 9 * cin);
            for c in 0..cin {
                let g: [i32; 9] =
                    core::array::from_fn(|t| w.get(t * cin + c).map_or(0, |&x| x as i32));
                let u = transform_kernel(g);
                let slot = ((c / 2) * width + lane) * 2 + c % 2;
                for (xi, &x) in u.iter().enumerate() {
                    if let Some(d) = block.get_mut(xi * matrix + slot) {
                        *d = x as i16;
                    }
                }
            }
        }
    }
}

/// `G₂ g G₂ᵀ` of one 3×3 kernel (row-major), row-major 4×4; |entries| ≤ 1 152.
fn transform_kernel(g: [i32; 9]) -> [i32; POSITIONS] {
    const G2: [[i32; 3]; 4] = [[2, 0, 0], [1, 1, 1], [1, -1, 1], [0, 0, 2]];
    // t = G₂ g (4×3), then t G₂ᵀ.
    let t: [[i32; 3]; 4] = core::array::from_fn(|a| {
        core::array::from_fn(|j| (0..3).map(|i| G2[a][i] * g[i * 3 + j]).sum())
    });
    core::array::from_fn(|xi| {
        let (a, b) = (xi / 4, xi % 4);
        (0..3).map(|j| t[a][j] * G2[b][j]).sum()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The transforms' identity on one channel, by brute force: for random 4×4 windows and
    /// 3×3 kernels at the extremes, `Aᵀ (U ⊙ V) A = 4 · (the 2×2 direct correlation)`, and
    /// every `U` and `V` entry is within the i16 bounds the module docs state.
    #[test]
    fn transforms_give_four_times_the_direct_sums() {
        let mut s = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = |lo: i32, hi: i32| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            lo + (s % (hi - lo + 1) as u64) as i32
        };
        for case in 0..2000 {
            // Extremes first: every input ±255, every weight −128 or 127.
            let d: [i32; 16] = core::array::from_fn(|_| match case % 4 {
                0 => 255,
                1 => -255,
                _ => next(-255, 255),
            });
            let g: [i32; 9] = core::array::from_fn(|_| match case % 4 {
                0 => -128,
                1 => 127,
                _ => next(-128, 127),
            });
            let u = transform_kernel(g);
            assert!(u.iter().all(|&x| x.abs() <= 1152), "{u:?}");
            let lanes: [i16x16; POSITIONS] = core::array::from_fn(|at| i16x16::splat(d[at] as i16));
            let cols: [[i16x16; 4]; 4] =
                core::array::from_fn(|j| bt([lanes[j], lanes[4 + j], lanes[8 + j], lanes[12 + j]]));
            let mut m = [[zero_vector(); 1]; POSITIONS];
            for i in 0..4 {
                let vi = bt([cols[0][i], cols[1][i], cols[2][i], cols[3][i]]);
                for (j, x) in vi.iter().enumerate() {
                    let v = x.as_array_ref()[0] as i32;
                    assert!(v.abs() <= 1020, "{v}");
                    m[4 * i + j][0] = bytemuck::cast(i32x8::splat(v * u[4 * i + j]));
                }
            }
            let y = output_transform(&m);
            for (k, yk) in y.iter().enumerate() {
                let (oy, ox) = (k / 2, k % 2);
                let direct: i32 = (0..9)
                    .map(|t| d[(oy + t / 3) * 4 + ox + t % 3] * g[t])
                    .sum();
                let got: [i32; 8] = bytemuck::cast(yk[0]);
                assert_eq!(got[0], direct, "case {case}, output {k}");
            }
        }
    }
}
