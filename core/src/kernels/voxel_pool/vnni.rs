//! AVX-512 VNNI form of the fast path's per-cell channel sums: two points at a time, their
//! context rows sign-extended to i16 and interleaved channel by channel, so one `vpdpwssd`
//! against the broadcast weight pair `(p_a, p_b)` adds `p_a·x_a + p_b·x_b` to sixteen channel
//! sums — against the portable path's widening multiply (`vpmovsxwd` + `vpmulld`) and add per
//! point and eight channels. The sums are the same integers (every partial sum is bounded as in
//! the module docs of `simd.rs`: `MAX_I32_INTERVAL · 32 640 < 2^31`, and `vpdpwssd` wraps, it
//! does not saturate), so the result is bit-identical.

use super::simd::{pairs, Decode};
use crate::kernels::simd_util::chunk_at;
use core::arch::x86_64::*;

/// `Σ_j weights[j] · context[rows[j] + c0 + c]` for `c` in `0..32`. A row whose 32 bytes are
/// not all inside `context` adds nothing (never: the plan checked the table).
#[inline(always)]
pub(super) fn sums32(context: &[i8], rows: &[u32], weights: &[i16], c0: usize) -> [i32; 32] {
    // SAFETY: this module is compiled only under `cfg(vnni512)`, which core/build.rs sets only
    // when the whole build enables avx512f, avx512bw and avx512vnni: the target CPU has them.
    unsafe { sums32_avx512(context, rows, weights, c0) }
}

/// [`sums32`] for 16 channels.
#[inline(always)]
pub(super) fn sums16(context: &[i8], rows: &[u32], weights: &[i16], c0: usize) -> [i32; 16] {
    // SAFETY: as in `sums32`.
    unsafe { sums16_avx512(context, rows, weights, c0) }
}

/// The weight pair `(a, b)` in every dword: `a` in the low half, as `vpdpwssd` pairs words.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn weight_pair(a: i16, b: i16) -> __m512i {
    _mm512_set1_epi32(((b as i32) << 16) | (a as u16 as i32))
}

/// 32 context bytes from `at`, sign-extended to i16; zero if they are not all inside.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn row32(context: &[i8], at: usize) -> __m512i {
    match chunk_at::<32, i8>(context, at) {
        // SAFETY: `c` is 32 readable bytes; the load has no alignment requirement.
        Some(c) => _mm512_cvtepi8_epi16(unsafe { _mm256_loadu_si256(c.as_ptr().cast()) }),
        None => _mm512_setzero_si512(),
    }
}

/// 16 context bytes from `at` (zero if not all inside), as a 128-bit vector.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn row16(context: &[i8], at: usize) -> __m128i {
    match chunk_at::<16, i8>(context, at) {
        // SAFETY: `c` is 16 readable bytes; the load has no alignment requirement.
        Some(c) => unsafe { _mm_loadu_si128(c.as_ptr().cast()) },
        None => _mm_setzero_si128(),
    }
}

#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn sums32_avx512(context: &[i8], rows: &[u32], weights: &[i16], c0: usize) -> [i32; 32] {
    // Per 128-bit block `L`, `unpacklo` interleaves channels 8L..8L+4 of the two rows and
    // `unpackhi` channels 8L+4..8L+8; `lo` and `hi` keep that order until the end.
    let (mut lo, mut hi) = (_mm512_setzero_si512(), _mm512_setzero_si512());
    for ([ra, rb], [wa, wb]) in pairs(rows, weights) {
        let (a, b) = (
            row32(context, ra as usize + c0),
            row32(context, rb as usize + c0),
        );
        let wp = weight_pair(wa, wb);
        lo = _mm512_dpwssd_epi32(lo, _mm512_unpacklo_epi16(a, b), wp);
        hi = _mm512_dpwssd_epi32(hi, _mm512_unpackhi_epi16(a, b), wp);
    }
    let (lo, hi): ([i32; 16], [i32; 16]) = (bytemuck::cast(lo), bytemuck::cast(hi));
    let mut out = [0i32; 32];
    for ((o, l), h) in out
        .chunks_exact_mut(8)
        .zip(lo.chunks_exact(4))
        .zip(hi.chunks_exact(4))
    {
        for (d, &v) in o.iter_mut().zip(l.iter().chain(h)) {
            *d = v;
        }
    }
    out
}

#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn sums16_avx512(context: &[i8], rows: &[u32], weights: &[i16], c0: usize) -> [i32; 16] {
    // Two rows' 16 bytes side by side, sign-extended ([a0..a15, b0..b15] as i16), then one
    // word permutation to [a0, b0, a1, b1, …]: the sums come out in channel order.
    let interleave = _mm512_set_epi16(
        31, 15, 30, 14, 29, 13, 28, 12, 27, 11, 26, 10, 25, 9, 24, 8, 23, 7, 22, 6, 21, 5, 20, 4,
        19, 3, 18, 2, 17, 1, 16, 0,
    );
    let mut acc = _mm512_setzero_si512();
    for ([ra, rb], [wa, wb]) in pairs(rows, weights) {
        let (a, b) = (
            row16(context, ra as usize + c0),
            row16(context, rb as usize + c0),
        );
        acc = pair16(interleave, a, b, weight_pair(wa, wb), acc);
    }
    bytemuck::cast(acc)
}

/// `acc + p_a·a + p_b·b` per channel of two 16-byte rows.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn pair16(interleave: __m512i, a: __m128i, b: __m128i, wp: __m512i, acc: __m512i) -> __m512i {
    let ab = _mm512_cvtepi8_epi16(_mm256_set_m128i(b, a));
    _mm512_dpwssd_epi32(acc, _mm512_permutexvar_epi16(interleave, ab), wp)
}

/// The first pass of a cell (see `simd::gather_cell`) sixteen points at a time: decode the table
/// entries, gather their depth bytes (`vpgatherdd` of the dword at each byte index, low byte
/// kept), and compress the points with a non-zero weight `p = d − zd` into `rows` (context
/// row offset `pixel · ch`, wrapping as the scalar `as u32`) and `weights`. Returns (points
/// consumed, entries written, Σ p over the consumed points); the caller runs its scalar loop
/// on the rest. Stops early — never reads or writes out of bounds — where fewer than sixteen
/// slots are left in `rows` or `weights`, or a lane's dword would reach past
/// `decode.last_dword` (`Decode::for_gather` checked it against `depth`).
#[inline(always)]
pub(super) fn gather_weights(
    points: &[u32],
    depth: &[u8],
    decode: Decode,
    rows: &mut [u32],
    weights: &mut [i16],
) -> (usize, usize, i32) {
    // SAFETY: as in `sums32`.
    unsafe { gather_avx512(points, depth, decode, rows, weights) }
}

#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn gather_avx512(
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
    // Lane `i` gathers only where `idx < last_dword + 1` (below `i32::MAX` from
    // `Decode::for_gather`; saturating keeps a hand-made one conservative).
    let limit = _mm512_set1_epi32(last_dword.saturating_add(1));
    let count = _mm_cvtsi32_si128(bits as i32);
    let mask = _mm512_set1_epi32(((1u64 << bits) - 1) as i32);
    let (bins, chans) = (
        _mm512_set1_epi32(depth_bins as i32),
        _mm512_set1_epi32(ch as i32),
    );
    let (low_byte, zero_point) = (_mm512_set1_epi32(0xFF), _mm512_set1_epi32(zd));
    let mut sum = _mm512_setzero_si512();
    let (mut used, mut n) = (0, 0);
    for block in points.as_chunks::<16>().0 {
        let (Some(r), Some(w)) = (rows.get_mut(n..n + 16), weights.get_mut(n..n + 16)) else {
            break;
        };
        // SAFETY: `block` is 64 readable bytes.
        let e = unsafe { _mm512_loadu_si512(block.as_ptr().cast()) };
        let pixel = _mm512_srl_epi32(e, count);
        let idx = _mm512_add_epi32(_mm512_mullo_epi32(pixel, bins), _mm512_and_si512(e, mask));
        if _mm512_cmplt_epu32_mask(idx, limit) != u16::MAX {
            break;
        }
        // SAFETY: every lane's dword `depth[idx..idx + 4]` is inside `depth` (`idx ≤
        // last_dword` and `last_dword + 4 ≤ depth.len()`, both checked above,
        // unsigned, so no negative index passes).
        let d = unsafe { _mm512_i32gather_epi32::<1>(idx, depth.as_ptr().cast()) };
        let p = _mm512_sub_epi32(_mm512_and_si512(d, low_byte), zero_point);
        let live = _mm512_cmpneq_epi32_mask(p, _mm512_setzero_si512());
        let offsets = _mm512_maskz_compress_epi32(live, _mm512_mullo_epi32(pixel, chans));
        let packed = _mm512_cvtepi32_epi16(_mm512_maskz_compress_epi32(live, p));
        // SAFETY: `r` is 16 writable u32 (64 bytes), `w` 16 writable i16 (32 bytes); the
        // lanes past the live count are overwritten by the next block or ignored.
        unsafe {
            _mm512_storeu_si512(r.as_mut_ptr().cast(), offsets);
            _mm256_storeu_si256(w.as_mut_ptr().cast(), packed);
        }
        sum = _mm512_add_epi32(sum, p);
        n += live.count_ones() as usize;
        used += 16;
    }
    (used, n, _mm512_reduce_add_epi32(sum))
}

/// `simd::requant8` sixteen lanes at a time (`crate::fixed::requantize` of `sum − correction`,
/// double rounding, clamped to int8) for whole 16-sum chunks of `sums` into `out`.
#[cfg(not(feature = "single-rounding"))]
#[inline(always)]
pub(super) fn requantize_into(
    sums: &[i32],
    correction: i32,
    multiplier: i32,
    shift: i32,
    zero_point: i32,
    out: &mut [i8],
) {
    // SAFETY: as in `sums32`.
    unsafe { requantize_avx512(sums, correction, multiplier, shift, zero_point, out) }
}

#[cfg(not(feature = "single-rounding"))]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn requantize_avx512(
    sums: &[i32],
    correction: i32,
    multiplier: i32,
    shift: i32,
    zero_point: i32,
    out: &mut [i8],
) {
    use crate::kernels::avx512_util::{requantize, splat};
    let (m, s, c) = (splat(multiplier), splat(shift), splat(correction));
    let (chunks, _) = sums.as_chunks::<16>();
    let (outs, _) = out.as_chunks_mut::<16>();
    for (x, o) in chunks.iter().zip(outs) {
        let x: __m512i = bytemuck::cast(*x);
        let y = requantize(_mm512_sub_epi32(x, c), m, s, zero_point, -128, 127);
        *o = bytemuck::cast(_mm512_cvtepi32_epi8(y));
    }
}
