//! AVX2 forms of the fast path's two passes over a cell (x86-64 builds with AVX2 and without
//! AVX-512 VNNI, which run `vnni.rs`), bit-identical to the portable loops of `simd.rs`:
//! - [`gather_weights`]: eight table entries at a time decoded on lanes, their depth bytes
//!   fetched with one `vpgatherdd` (the dword at each byte index, low byte kept), and the points
//!   with a non-zero weight left-packed by a `vpermd` whose indices come from a 256-entry table
//!   of the live mask. The scalar loop waited on one depth load at a time: the depth tensor
//!   (2 MiB at nuScenes size) misses L2, and that loop was about half of the bench's samples;
//!   the gather keeps eight loads in flight.
//! - [`sums32`] / [`sums16`]: two points at a time, their context rows sign-extended to i16 and
//!   interleaved channel by channel (`vpunpck{l,h}wd`), so one `vpmaddwd` against the
//!   broadcast weight pair `(p_a, p_b)` adds `p_a·x_a + p_b·x_b` to eight channel sums — where
//!   the portable path spends a `vpmovsxwd`, a `vpmulld` and an add per point and eight
//!   channels. Each pair sum is at most `2·255·128 < 2^31` (no `vpmaddwd` lane saturates) and
//!   the partial sums are bounded as in `simd.rs` (`MAX_I32_INTERVAL · 32 640 < 2^31`), so the
//!   sums are the same integers.

use super::simd::{pairs, Decode};
use crate::kernels::avx2_util::{pair_dword, widen16_at};
use core::arch::x86_64::*;

/// Lane indices that move the set lanes of an 8-bit mask to the front, in order (the rest
/// point at lane 0 and are never read): `LEFT_PACK[m][i]` is the `i`-th set bit of `m`.
static LEFT_PACK: [[u32; 8]; 256] = left_pack_table();

const fn left_pack_table() -> [[u32; 8]; 256] {
    let mut t = [[0u32; 8]; 256];
    let mut m = 0;
    while m < 256 {
        let (mut lane, mut n) = (0, 0);
        while lane < 8 {
            if m & (1 << lane) != 0 {
                t[m][n] = lane as u32;
                n += 1;
            }
            lane += 1;
        }
        m += 1;
    }
    t
}

/// The first pass of a cell eight points at a time (see `simd::gather_cell`): returns
/// (points consumed, entries written to `rows` / `weights`, Σ p over the consumed points); the
/// caller's scalar loop takes the rest. Stops early — never reads or writes out of bounds —
/// where fewer than eight slots are left in `rows` or `weights`, or a lane's dword would reach
/// past `decode.last_dword` (`Decode::for_gather` checked it against `depth`).
#[inline(always)]
pub(super) fn gather_weights(
    points: &[u32],
    depth: &[u8],
    decode: Decode,
    rows: &mut [u32],
    weights: &mut [i16],
) -> (usize, usize, i32) {
    // SAFETY: this module is compiled only for x86-64 builds that enable AVX2 (its cfg in
    // mod.rs): the target CPU has it.
    unsafe { gather_avx2(points, depth, decode, rows, weights) }
}

#[target_feature(enable = "avx2")]
fn gather_avx2(
    points: &[u32],
    depth: &[u8],
    decode: Decode,
    rows: &mut [u32],
    weights: &mut [i16],
) -> (usize, usize, i32) {
    let Decode {
        bits,
        depth_bins,
        channels: ch,
        depth_zero_point: zd,
        last_dword,
    } = decode;
    // `Decode::for_gather` made `last_dword` for this tensor; checked again here (once per
    // cell) so that the gathers' SAFETY rests on this function alone.
    if last_dword < 0 || last_dword as usize + 4 > depth.len() {
        return (0, 0, 0);
    }
    let count = _mm_cvtsi32_si128(bits as i32);
    let mask = _mm256_set1_epi32(((1u64 << bits) - 1) as i32);
    let (bins, chans) = (
        _mm256_set1_epi32(depth_bins as i32),
        _mm256_set1_epi32(ch as i32),
    );
    let (low_byte, zero_point) = (_mm256_set1_epi32(0xFF), _mm256_set1_epi32(zd));
    let last = _mm256_set1_epi32(last_dword);
    let mut sum = _mm256_setzero_si256();
    let (mut used, mut n) = (0, 0);
    for block in points.as_chunks::<8>().0 {
        let (Some(r), Some(w)) = (
            rows.get_mut(n..n + 8)
                .and_then(|r| r.first_chunk_mut::<8>()),
            weights
                .get_mut(n..n + 8)
                .and_then(|w| w.first_chunk_mut::<8>()),
        ) else {
            break;
        };
        let e: __m256i = bytemuck::cast(*block);
        let pixel = _mm256_srl_epi32(e, count);
        // (Wrapping, as the AVX-512 form: a valid table's indices are far below 2^31.)
        let idx = _mm256_add_epi32(_mm256_mullo_epi32(pixel, bins), _mm256_and_si256(e, mask));
        // `idx ≤ last` unsigned on every lane: AVX2 has no unsigned compare, but
        // `max_u(idx, last) = last` is one.
        let inside = _mm256_cmpeq_epi32(_mm256_max_epu32(idx, last), last);
        if _mm256_movemask_ps(_mm256_castsi256_ps(inside)) != 0xFF {
            break;
        }
        // SAFETY: every lane's dword `depth[idx..idx + 4]` is inside `depth` (`idx ≤
        // last_dword` and `last_dword + 4 ≤ depth.len()`, both checked above,
        // unsigned, so no negative index passes), and `idx ≤ i32::MAX` keeps the gather's signed
        // offsets exact.
        let d = unsafe { _mm256_i32gather_epi32::<1>(depth.as_ptr().cast(), idx) };
        let p = _mm256_sub_epi32(_mm256_and_si256(d, low_byte), zero_point);
        let dead = _mm256_cmpeq_epi32(p, _mm256_setzero_si256());
        let live = !_mm256_movemask_ps(_mm256_castsi256_ps(dead)) as u32 & 0xFF;
        let order: __m256i = bytemuck::cast(LEFT_PACK[live as usize]);
        let offsets = _mm256_permutevar8x32_epi32(_mm256_mullo_epi32(pixel, chans), order);
        let packed = _mm256_permutevar8x32_epi32(p, order);
        // |p| ≤ 255: the saturating pack keeps every value.
        let packed = _mm_packs_epi32(
            _mm256_castsi256_si128(packed),
            _mm256_extracti128_si256::<1>(packed),
        );
        // The lanes past the live count are overwritten by the next block or ignored.
        *r = bytemuck::cast(offsets);
        *w = bytemuck::cast(packed);
        sum = _mm256_add_epi32(sum, p);
        n += live.count_ones() as usize;
        used += 8;
    }
    let lanes: [i32; 8] = bytemuck::cast(sum);
    (used, n, lanes.iter().fold(0i32, |a, &b| a.wrapping_add(b)))
}

/// `Σ_j weights[j] · context[rows[j] + c0 + c]` for `c` in `0..32`. A row whose 32 bytes are
/// not all inside `context` adds nothing (never: the plan checked the table).
#[inline(always)]
pub(super) fn sums32(context: &[i8], rows: &[u32], weights: &[i16], c0: usize) -> [i32; 32] {
    // SAFETY: as in `gather_weights`.
    bytemuck::cast(unsafe { sums_avx2::<2>(context, rows, weights, c0) })
}

/// [`sums32`] for 16 channels.
#[inline(always)]
pub(super) fn sums16(context: &[i8], rows: &[u32], weights: &[i16], c0: usize) -> [i32; 16] {
    // SAFETY: as in `gather_weights`.
    let [a] = unsafe { sums_avx2::<1>(context, rows, weights, c0) };
    a
}

/// The sums of `H` blocks of 16 channels from `c0`, in channel order.
#[inline]
#[target_feature(enable = "avx2")]
fn sums_avx2<const H: usize>(
    context: &[i8],
    rows: &[u32],
    weights: &[i16],
    c0: usize,
) -> [[i32; 16]; H] {
    // Per block, `unpacklo` pairs channels 0..4 (low 128-bit lane) and 8..12 (high lane) of
    // the two rows, `unpackhi` channels 4..8 and 12..16; `lo` and `hi` keep that order until
    // the end.
    let mut lo = [_mm256_setzero_si256(); H];
    let mut hi = [_mm256_setzero_si256(); H];
    for ([ra, rb], [wa, wb]) in pairs(rows, weights) {
        let wp = pair_dword(wa, wb);
        for (h, (l, u)) in lo.iter_mut().zip(hi.iter_mut()).enumerate() {
            let a = widen16_at(context, ra as usize + c0 + 16 * h);
            let b = widen16_at(context, rb as usize + c0 + 16 * h);
            *l = _mm256_add_epi32(*l, _mm256_madd_epi16(_mm256_unpacklo_epi16(a, b), wp));
            *u = _mm256_add_epi32(*u, _mm256_madd_epi16(_mm256_unpackhi_epi16(a, b), wp));
        }
    }
    // (A loop, not `array::from_fn`: its closure stayed a call per block, spilling the sums.)
    let mut out = [[0i32; 16]; H];
    for ((o, l), u) in out.iter_mut().zip(lo).zip(hi) {
        let (l, u): ([i32; 8], [i32; 8]) = (bytemuck::cast(l), bytemuck::cast(u));
        // Channel order: lo's low lane, hi's low lane, then lo's high lane, hi's high lane.
        for ((o, l), u) in o
            .chunks_exact_mut(8)
            .zip(l.chunks_exact(4))
            .zip(u.chunks_exact(4))
        {
            for (d, &v) in o.iter_mut().zip(l.iter().chain(u)) {
                *d = v;
            }
        }
    }
    out
}
