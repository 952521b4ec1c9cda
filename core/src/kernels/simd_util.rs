//! Small `wide` helpers shared by the fast paths. Loads take fixed-size arrays (from `as_chunks`,
//! `first_chunk` or [`chunk8`]), so no bounds check is left to fail and nothing can panic.

use wide::{i16x16, i16x8, i32x8, i8x16};

/// Sign-extends 16 int8 values to i16 lanes.
#[inline(always)]
pub fn widen_i8x16(chunk: &[i8; 16]) -> i16x16 {
    i16x16::from_i8x16(i8x16::from(*chunk))
}

/// Loads 16 i16 values.
#[inline(always)]
pub fn load_i16x16(chunk: &[i16; 16]) -> i16x16 {
    i16x16::from(*chunk)
}

/// Loads 8 i32 values.
#[inline(always)]
pub fn load_i32x8(chunk: &[i32; 8]) -> i32x8 {
    i32x8::from(*chunk)
}

/// Sign-extends 16 int8 values to two i32x8 (lanes 0–7, 8–15) through one i8 → i16 widening;
/// the eight-byte [`widen_i8x8_to_i32`] compiles to a chain of shifts and inserts instead.
#[cfg_attr(
    avx512_elementwise,
    allow(dead_code) // its one user, the 8-lane add/mul runs, is not built there
)]
#[inline(always)]
pub fn widen_i8x16_to_i32(chunk: &[i8; 16]) -> [i32x8; 2] {
    let w = widen_i8x16(chunk).to_array();
    let half = |h: usize| {
        i32x8::from_i16x8(i16x8::from(core::array::from_fn::<i16, 8, _>(|i| {
            w[8 * h + i]
        })))
    };
    [half(0), half(1)]
}

/// Sign-extends 8 int8 values to i32 lanes, through [`widen_i8x16`] of the chunk with eight
/// zero bytes above it: with AVX2 that is one `vpmovsxbw` and one `vpmovsxwd`, where the
/// lane-by-lane `chunk.map(i32::from)` compiled to a chain of about fifteen shifts, broadcasts
/// and blends (most of the deformable conv's sampling: eight channels a step, four corners).
#[inline(always)]
pub fn widen_i8x8_to_i32(chunk: &[i8; 8]) -> i32x8 {
    let mut both = [0i8; 16];
    both[..8].copy_from_slice(chunk);
    let [low, _]: [i16x8; 2] = bytemuck::cast(widen_i8x16(&both));
    i32x8::from_i16x8(low)
}

/// Sixteen i32 lanes to int8 by saturating packs (i32 → i16 → i8): for lanes already in
/// [−128, 127] (every caller clamps first, or means saturation as its clamp) this is `v as i8`
/// lane by lane. LLVM lowers that lane-by-lane form to a chain of shifts and ORs across the
/// register; it was 60 % of the resize blend's samples.
#[inline(always)]
pub fn narrow_i8x16(a: i32x8, b: i32x8) -> [i8; 16] {
    let (a, b) = (
        i16x8::from_i32x8_saturate(a).to_array(),
        i16x8::from_i32x8_saturate(b).to_array(),
    );
    let both: [i16; 16] = core::array::from_fn(|i| if i < 8 { a[i] } else { b[i - 8] });
    i8x16::from_i16x16_saturate(i16x16::new(both)).to_array()
}

/// [`narrow_i8x16`] of eight lanes.
#[inline(always)]
pub fn narrow_i8x8(v: i32x8) -> [i8; 8] {
    let bytes = narrow_i8x16(v, v);
    core::array::from_fn(|i| bytes[i])
}

/// The `N` values of `s` at `at..at + N`, or `None` past the end (every caller's plan has
/// checked the range; the `Option` is what keeps the access free of a panic path).
#[inline(always)]
pub fn chunk_at<const N: usize, T>(s: &[T], at: usize) -> Option<&[T; N]> {
    s.get(at..)?.first_chunk::<N>()
}

/// [`widen_i8x8_to_i32`] of `s[at..at + 8]`; zeros past the end (see [`chunk_at`]).
#[inline(always)]
pub fn widen_i8x8_at(s: &[i8], at: usize) -> i32x8 {
    chunk_at::<8, i8>(s, at).map_or(i32x8::ZERO, widen_i8x8_to_i32)
}

/// `s[at..at + len]`, or an empty slice past the end (see [`chunk_at`]): loops over it then do
/// nothing instead of reading out of bounds.
#[inline(always)]
pub fn part<T>(s: &[T], at: usize, len: usize) -> &[T] {
    s.get(at..at.saturating_add(len)).unwrap_or(&[])
}

/// Mutable [`part`].
#[inline(always)]
pub fn part_mut<T>(s: &mut [T], at: usize, len: usize) -> &mut [T] {
    s.get_mut(at..at.saturating_add(len)).unwrap_or(&mut [])
}

/// Takes `count` elements of `T` off the front of a byte scratch buffer (after aligning it),
/// without `unsafe`; returns them and the rest, or `None` if the buffer is too small.
pub fn take_scratch<T: bytemuck::Pod>(
    bytes: &mut [u8],
    count: usize,
) -> Option<(&mut [T], &mut [u8])> {
    let align = core::mem::align_of::<T>();
    let misalign = bytes.as_ptr() as usize % align;
    let skip = if misalign == 0 { 0 } else { align - misalign };
    let bytes = bytes.get_mut(skip..)?;
    let need = count.checked_mul(core::mem::size_of::<T>())?;
    if bytes.len() < need {
        return None;
    }
    let (head, tail) = bytes.split_at_mut(need);
    Some((bytemuck::try_cast_slice_mut(head).ok()?, tail))
}

/// Scratch bytes needed to take `count` elements of `T` from any starting alignment.
pub const fn scratch_bytes_for<T>(count: usize) -> usize {
    count * core::mem::size_of::<T>() + core::mem::align_of::<T>() - 1
}

/// Dot products of one i16 patch (length padded to a multiple of 16, at least the rows' length)
/// with four int8 rows of equal length `k`, each row offset by `−row_zp` (an i16 in −255..=255
/// after the subtraction, so every `pmaddwd` pair sum fits in i32).
///
/// Chunks come from `as_chunks`, so no access can go out of bounds: a patch or row shorter than
/// the contract says ends the sums early (the plans make that impossible) instead of panicking.
#[inline(always)]
pub fn dot4(patch: &[i16], row_zp: i32, rows: [&[i8]; 4]) -> [i32; 4] {
    let zp = i16x16::splat(row_zp as i16);
    let (pc, _) = patch.as_chunks::<16>();
    let [(r0, t0), (r1, t1), (r2, t2), (r3, t3)] = rows.map(|r| r.as_chunks::<16>());
    let mut acc = [i32x8::ZERO; 4];
    for ((((p, w0), w1), w2), w3) in pc.iter().zip(r0).zip(r1).zip(r2).zip(r3) {
        let pv = load_i16x16(p);
        acc[0] += pv.dot(widen_i8x16(w0) - zp);
        acc[1] += pv.dot(widen_i8x16(w1) - zp);
        acc[2] += pv.dot(widen_i8x16(w2) - zp);
        acc[3] += pv.dot(widen_i8x16(w3) - zp);
    }
    let tail = pc.get(r0.len()).map_or(&[][..], |c| &c[..]);
    let mut out = [0i32; 4];
    for ((o, a), t) in out.iter_mut().zip(acc).zip([t0, t1, t2, t3]) {
        *o = a.reduce_add() + tail_dot(tail, row_zp, t);
    }
    out
}

/// The scalar part of a dot product past the last full chunk of 16.
#[inline(always)]
fn tail_dot(patch: &[i16], row_zp: i32, row: &[i8]) -> i32 {
    patch
        .iter()
        .zip(row)
        .map(|(&p, &w)| p as i32 * (w as i32 - row_zp))
        .sum()
}

/// One-row version of [`dot4`].
#[inline(always)]
pub fn dot1(patch: &[i16], row_zp: i32, row: &[i8]) -> i32 {
    let zp = i16x16::splat(row_zp as i16);
    let (pc, _) = patch.as_chunks::<16>();
    let (rc, rt) = row.as_chunks::<16>();
    let mut acc = i32x8::ZERO;
    for (p, w) in pc.iter().zip(rc) {
        acc += load_i16x16(p).dot(widen_i8x16(w) - zp);
    }
    let tail = pc.get(rc.len()).map_or(&[][..], |c| &c[..]);
    acc.reduce_add() + tail_dot(tail, row_zp, rt)
}

/// `store(&mut out[u], dot(patch, row u), u)` for each row (four rows per [`dot4`] pass, then
/// [`dot1`]), until either the rows or `out` run out. The one loop the dense kernels share.
#[inline(always)]
pub fn dot_rows<'r, T>(
    patch: &[i16],
    row_zp: i32,
    mut rows: impl Iterator<Item = &'r [i8]>,
    out: &mut [T],
    mut store: impl FnMut(&mut T, i32, usize),
) {
    let (quads, tail) = out.as_chunks_mut::<4>();
    let full = 4 * quads.len();
    for (q, d) in quads.iter_mut().enumerate() {
        let (Some(r0), Some(r1), Some(r2), Some(r3)) =
            (rows.next(), rows.next(), rows.next(), rows.next())
        else {
            return;
        };
        let accs = dot4(patch, row_zp, [r0, r1, r2, r3]);
        for j in 0..4 {
            store(&mut d[j], accs[j], 4 * q + j);
        }
    }
    for (j, (d, r)) in tail.iter_mut().zip(rows).enumerate() {
        store(d, dot1(patch, row_zp, r), full + j);
    }
}

/// `MultiplyByQuantizedMultiplier` on eight lanes with one (multiplier, shift), bit-identical to
/// [`crate::fixed::multiply_by_quantized_multiplier`] for `multiplier >= 0`.
///
/// Double rounding needs no 64-bit arithmetic shift (which `wide`'s `i64x4` does not have on
/// AVX2, where its `>>` is logical): gemmlowp's nudged, truncating division equals
/// `(a·b + 2^30) >> 31` for either sign of `a·b` (the negative nudge `1 − 2^30` plus the
/// `2^31 − 1` that turns truncation into flooring is `2^30` again), and the low 32 bits of that
/// shift are the same for a logical and an arithmetic shift. The `i32::MIN · i32::MIN`
/// saturation cannot occur with a non-negative multiplier.
#[inline(always)]
pub fn mbqm_x8(x: i32x8, multiplier: i32, shift: i32) -> i32x8 {
    #[cfg(feature = "single-rounding")]
    {
        let a = x.to_array();
        let mut o = [0i32; 8];
        for (d, &v) in o.iter_mut().zip(&a) {
            *d = crate::fixed::single_rounding(v, multiplier, shift);
        }
        i32x8::from(o)
    }
    #[cfg(not(feature = "single-rounding"))]
    {
        let left = shift.max(0);
        let right = (-shift).clamp(0, 31);
        rounding_divide_by_pot_x8(srdhm_lanes(x << left, i32x8::splat(multiplier)), right)
    }
}

/// gemmlowp's `SaturatingRoundingDoublingHighMul`, lane by lane, computed as
/// `low32((a·b + 2^30) >> 31)` with i64 products (see [`mbqm_x8`] for why that is exact for
/// either sign); the one saturating case, `a = b = i32::MIN`, gives `i32::MAX` as the scalar.
#[inline(always)]
pub fn srdhm_lanes(a: i32x8, b: i32x8) -> i32x8 {
    use wide::CmpEq;
    let min = i32x8::splat(i32::MIN);
    (a.cmp_eq(min) & b.cmp_eq(min)).blend(i32x8::splat(i32::MAX), doubling_high_mul(a, b))
}

/// `low32((a·b + 2^30) >> 31)` per lane, AVX2: `vpmuldq` multiplies the even lanes and, after
/// a 32-bit shift, the odd ones; the even results are the low halves of `(p + 2^30) >> 31`, the
/// odd ones the high halves of `(p + 2^30) << 1` (the same bits one dword up), blended.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[inline(always)]
fn doubling_high_mul(a: i32x8, b: i32x8) -> i32x8 {
    use safe_arch::*;
    let (a, b): (m256i, m256i) = (bytemuck::cast(a), bytemuck::cast(b));
    let nudge = set_splat_i64_m256i(1 << 30);
    let even = add_i64_m256i(mul_i64_low_bits_m256i(a, b), nudge);
    let odd = mul_i64_low_bits_m256i(shr_imm_u64_m256i::<32>(a), shr_imm_u64_m256i::<32>(b));
    let odd = add_i64_m256i(odd, nudge);
    let r = blend_imm_i32_m256i::<0b1010_1010>(
        shr_imm_u64_m256i::<31>(even),
        shl_imm_u64_m256i::<1>(odd),
    );
    bytemuck::cast(r)
}

/// [`doubling_high_mul`] on any target: i64 products of four lanes at a time.
#[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
#[inline(always)]
fn doubling_high_mul(a: i32x8, b: i32x8) -> i32x8 {
    let (x, y) = (a.to_array(), b.to_array());
    let half = |v: &[i32; 8], k: usize| wide::i32x4::from([v[k], v[k + 1], v[k + 2], v[k + 3]]);
    let nudge = wide::i64x4::splat(1 << 30);
    let lo: [i32; 8] = bytemuck::cast((half(&x, 0).mul_widen(half(&y, 0)) + nudge) >> 31);
    let hi: [i32; 8] = bytemuck::cast((half(&x, 4).mul_widen(half(&y, 4)) + nudge) >> 31);
    // The low half of each i64: the even i32 on little-endian targets, the odd one otherwise.
    const L: usize = if cfg!(target_endian = "little") { 0 } else { 1 };
    i32x8::from([
        lo[L],
        lo[2 + L],
        lo[4 + L],
        lo[6 + L],
        hi[L],
        hi[2 + L],
        hi[4 + L],
        hi[6 + L],
    ])
}

/// The softmax's Q5.26 score difference `(d·m + 2^(r−1)) >> r` (i64 arithmetic, the scalar
/// [`crate::kernels::softmax::SoftmaxPlan::scaled_score_diff`]) on eight lanes, for `d ≤ 0`
/// with `−d < 2^31`, `m > 0` and `1 ≤ r ≤ 63`, whose result fits i32 (the plan's radius).
///
/// With `p = −d·m ≥ 0` (an unsigned 32 × 32 → 64 product), `floor((h − p)/2^r)` for
/// `h = 2^(r−1)` is `−floor((p + h − 1)/2^r)`: a logical shift, which AVX2 has for i64 lanes
/// (it lacks the arithmetic one).
// (AVX-512 builds run `softmax/avx512.rs`'s sixteen-lane version instead; tested either way.)
#[cfg_attr(
    all(target_arch = "x86_64", target_feature = "avx512f"),
    allow(dead_code)
)]
#[inline(always)]
pub fn score_diff_lanes(d: i32x8, m: i32, r: i32) -> i32x8 {
    score_diff_impl(i32x8::ZERO - d, m, r)
}

/// [`score_diff_lanes`] on AVX2: `vpmuludq` on the even lanes and, after a 32-bit shift, the
/// odd ones; `vpsrlq` by a register count; the odd results shifted back up and blended.
#[cfg(all(target_arch = "x86_64", target_feature = "avx2"))]
#[cfg_attr(target_feature = "avx512f", allow(dead_code))]
#[inline(always)]
fn score_diff_impl(neg_d: i32x8, m: i32, r: i32) -> i32x8 {
    use safe_arch::*;
    let nd: m256i = bytemuck::cast(neg_d);
    let m = set_splat_i64_m256i(m as u32 as i64);
    let nudge = set_splat_i64_m256i((1i64 << (r - 1).clamp(0, 62)) - 1);
    let count = set_i64_m128i(0, r.clamp(0, 64) as i64);
    let even = shr_all_u64_m256i(add_i64_m256i(mul_u64_low_bits_m256i(nd, m), nudge), count);
    let odd = mul_u64_low_bits_m256i(shr_imm_u64_m256i::<32>(nd), m);
    let odd = shr_all_u64_m256i(add_i64_m256i(odd, nudge), count);
    let q = blend_imm_i32_m256i::<0b1010_1010>(even, shl_imm_u64_m256i::<32>(odd));
    i32x8::ZERO - bytemuck::cast::<m256i, i32x8>(q)
}

/// [`score_diff_lanes`] on any target: the same formula lane by lane in u64.
#[cfg(not(all(target_arch = "x86_64", target_feature = "avx2")))]
#[inline(always)]
fn score_diff_impl(neg_d: i32x8, m: i32, r: i32) -> i32x8 {
    let nudge = (1u64 << (r - 1).clamp(0, 62)) - 1;
    let r = r.clamp(0, 63) as u32;
    i32x8::from(neg_d.to_array().map(|nd| {
        let p = nd as u32 as u64 * m as u32 as u64;
        ((p + nudge) >> r) as i32
    })) * i32x8::splat(-1)
}

/// gemmlowp's `RoundingDivideByPOT` on eight lanes (`exponent` in 0..=31).
#[inline(always)]
pub fn rounding_divide_by_pot_x8(x: i32x8, exponent: i32) -> i32x8 {
    use wide::{CmpGt, CmpLt};
    let mask = i32x8::splat(((1i64 << exponent) - 1) as i32);
    let remainder = x & mask;
    // Comparison masks are −1 for true: subtracting them adds one.
    let threshold = (mask >> 1) - x.cmp_lt(i32x8::ZERO);
    (x >> exponent) - remainder.cmp_gt(threshold)
}

/// Two patches against four rows at once (each weight chunk is widened once and used twice,
/// each patch chunk loaded once and used four times): `out[p][r]`, same contract as [`dot4`].
#[inline(always)]
pub fn dot4x2(p0: &[i16], p1: &[i16], row_zp: i32, rows: [&[i8]; 4]) -> [[i32; 4]; 2] {
    let zp = i16x16::splat(row_zp as i16);
    let (c0, _) = p0.as_chunks::<16>();
    let (c1, _) = p1.as_chunks::<16>();
    let [(r0, t0), (r1, t1), (r2, t2), (r3, t3)] = rows.map(|r| r.as_chunks::<16>());
    let mut a0 = [i32x8::ZERO; 4];
    let mut a1 = [i32x8::ZERO; 4];
    for (((((x0, x1), w0), w1), w2), w3) in c0.iter().zip(c1).zip(r0).zip(r1).zip(r2).zip(r3) {
        let (v0, v1) = (load_i16x16(x0), load_i16x16(x1));
        // Written out row by row on purpose: a loop over `[w0, w1, w2, w3]` indexing the
        // accumulator arrays made LLVM spill them, and the whole model's convs went from 124 to
        // 186 ms (`xalign profile`, default target).
        let w = widen_i8x16(w0) - zp;
        a0[0] += v0.dot(w);
        a1[0] += v1.dot(w);
        let w = widen_i8x16(w1) - zp;
        a0[1] += v0.dot(w);
        a1[1] += v1.dot(w);
        let w = widen_i8x16(w2) - zp;
        a0[2] += v0.dot(w);
        a1[2] += v1.dot(w);
        let w = widen_i8x16(w3) - zp;
        a0[3] += v0.dot(w);
        a1[3] += v1.dot(w);
    }
    let tail0 = c0.get(r0.len()).map_or(&[][..], |c| &c[..]);
    let tail1 = c1.get(r0.len()).map_or(&[][..], |c| &c[..]);
    let mut out = [[0i32; 4]; 2];
    for (r, t) in [t0, t1, t2, t3].into_iter().enumerate() {
        out[0][r] = a0[r].reduce_add() + tail_dot(tail0, row_zp, t);
        out[1][r] = a1[r].reduce_add() + tail_dot(tail1, row_zp, t);
    }
    out
}

/// Four patches against two rows at once: `out[p][r] = Σ_k p[k]·rows[r][k]` over the rows'
/// length (both equal, at most the patches' length). Each weight chunk is widened once and used
/// four times — [`dot4x2`] uses each twice — so a chunk costs two widenings, eight multiplies and
/// eight adds instead of four, eight and eight (the deformable conv's tile on builds without
/// AVX-512 VNNI: four pixels, two channels a pass).
#[cfg_attr(vnni512, allow(dead_code))]
#[inline(always)]
pub fn dot2x4(p: [&[i16]; 4], rows: [&[i8]; 2]) -> [[i32; 2]; 4] {
    let [(c0, _), (c1, _), (c2, _), (c3, _)] = p.map(|x| x.as_chunks::<16>());
    let [(r0, t0), (r1, t1)] = rows.map(|r| r.as_chunks::<16>());
    // Written out pixel by pixel, as `dot4x2`: loops over arrays of accumulators spilled them.
    let (mut a0, mut a1, mut a2, mut a3) = (
        [i32x8::ZERO; 2],
        [i32x8::ZERO; 2],
        [i32x8::ZERO; 2],
        [i32x8::ZERO; 2],
    );
    let chunks = c0.iter().zip(c1).zip(c2).zip(c3).zip(r0).zip(r1);
    for (((((x0, x1), x2), x3), w0), w1) in chunks {
        let v = [
            load_i16x16(x0),
            load_i16x16(x1),
            load_i16x16(x2),
            load_i16x16(x3),
        ];
        let w = widen_i8x16(w0);
        a0[0] += v[0].dot(w);
        a1[0] += v[1].dot(w);
        a2[0] += v[2].dot(w);
        a3[0] += v[3].dot(w);
        let w = widen_i8x16(w1);
        a0[1] += v[0].dot(w);
        a1[1] += v[1].dot(w);
        a2[1] += v[2].dot(w);
        a3[1] += v[3].dot(w);
    }
    let full = r0.len().min(r1.len());
    let mut out = [[0i32; 2]; 4];
    for ((o, a), c) in out.iter_mut().zip([a0, a1, a2, a3]).zip([c0, c1, c2, c3]) {
        // The rows' last `k mod 16` against the same patch positions.
        let tail = c.get(full).map_or(&[][..], |c| &c[..]);
        for ((d, acc), t) in o.iter_mut().zip(a).zip([t0, t1]) {
            *d = acc.reduce_add() + tail_dot(tail, 0, t);
        }
    }
    out
}

/// [`mbqm_x8`] with a multiplier and shift per lane (per-channel requantization).
#[inline(always)]
pub fn mbqm_x8_lanes(x: i32x8, multiplier: [i32; 8], shift: [i32; 8]) -> i32x8 {
    #[cfg(feature = "single-rounding")]
    {
        let a = x.to_array();
        let mut o = [0i32; 8];
        for l in 0..8 {
            o[l] = crate::fixed::single_rounding(a[l], multiplier[l], shift[l]);
        }
        i32x8::from(o)
    }
    #[cfg(not(feature = "single-rounding"))]
    {
        let s = i32x8::from(shift);
        let left = s.max(i32x8::ZERO);
        let e = (i32x8::ZERO - s).max(i32x8::ZERO).min(i32x8::splat(31));
        let h = srdhm_lanes(x << left, i32x8::from(multiplier));
        // Rounding divide by a per-lane power of two (gemmlowp's formula, lane by lane).
        use wide::{CmpGt, CmpLt};
        let ones = i32x8::splat(1);
        // (1 << 31) − 1 wraps to i32::MAX as the scalar path's i64 arithmetic gives.
        let mask = (ones << e) - ones;
        let remainder = h & mask;
        let threshold = (mask >> 1) - h.cmp_lt(i32x8::ZERO);
        (h >> e) - remainder.cmp_gt(threshold)
    }
}

/// Requantizes eight accumulators of channels `c0..c0 + 8` (bias already added) to int8.
#[inline(always)]
pub fn requant_x8(rq: &crate::tensor::Requant<'_>, acc: i32x8, c0: usize) -> [i8; 8] {
    requant_lanes(rq, acc, core::array::from_fn(|l| c0 + l))
}

/// Requantizes eight accumulators (bias already added) with lane `l`'s multiplier `m[l]` and
/// shift `s[l]` to int8: [`crate::fixed::requantize`] on eight lanes, bit-identical.
#[inline(always)]
pub fn requant_vec(
    rq: &crate::tensor::Requant<'_>,
    acc: i32x8,
    m: [i32; 8],
    s: [i32; 8],
) -> [i8; 8] {
    let v = mbqm_x8_lanes(acc, m, s) + i32x8::splat(rq.output_zero_point);
    narrow_i8x8(
        v.max(i32x8::splat(rq.act_min))
            .min(i32x8::splat(rq.act_max)),
    )
}

/// Requantizes eight accumulators, lane `l` of channel `channels[l]` (bias already added), to
/// int8: [`crate::tensor::Requant::apply`] on eight lanes, bit-identical.
#[inline(always)]
pub fn requant_lanes(rq: &crate::tensor::Requant<'_>, acc: i32x8, channels: [usize; 8]) -> [i8; 8] {
    let m = channels.map(|c| rq.channel(c).0);
    let s = channels.map(|c| rq.channel(c).1);
    let v = mbqm_x8_lanes(acc, m, s) + i32x8::splat(rq.output_zero_point);
    narrow_i8x8(
        v.max(i32x8::splat(rq.act_min))
            .min(i32x8::splat(rq.act_max)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixed::{multiply_by_quantized_multiplier, saturating_rounding_doubling_high_mul};

    /// Edge values plus a deterministic spread: signs, zero, ±1, the nudge boundary 2^30, and
    /// i32::MIN / MAX (MIN × MIN is gemmlowp's one saturating case).
    fn values() -> [i32; 24] {
        let mut v = [
            i32::MIN,
            i32::MIN + 1,
            -(1 << 30) - 1,
            -(1 << 30),
            -65_537,
            -3,
            -1,
            0,
            1,
            2,
            3,
            65_535,
            (1 << 30) - 1,
            1 << 30,
            i32::MAX - 1,
            i32::MAX,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        ];
        let mut s = 0x2545_F491_4F6C_DD1Du64;
        for x in v.iter_mut().skip(16) {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            *x = (s >> 32) as i32;
        }
        v
    }

    /// The lane SRDHM (AVX2 `vpmuldq` path on AVX2 builds, the i64x4 path otherwise) equals
    /// the scalar specification for every pair of edge values, in every lane position.
    #[test]
    fn srdhm_lanes_equals_scalar_on_edges() {
        let v = values();
        for (i, &a) in v.iter().enumerate() {
            let b: [i32; 8] = core::array::from_fn(|l| v[(i + 3 * l + 1) % v.len()]);
            for rot in 0..8 {
                let av: [i32; 8] = core::array::from_fn(|l| if l == rot { a } else { b[7 - l] });
                let got = srdhm_lanes(i32x8::from(av), i32x8::from(b)).to_array();
                for l in 0..8 {
                    assert_eq!(got[l], saturating_rounding_doubling_high_mul(av[l], b[l]));
                }
            }
        }
        let min = i32x8::splat(i32::MIN);
        assert_eq!(srdhm_lanes(min, min).to_array(), [i32::MAX; 8]);
    }

    /// The softmax's score difference matches its i64 scalar on every edge the contract
    /// admits: d from 0 to −(2^31 − 1), multipliers 2^30 ..= i32::MAX, shifts 1 ..= 32 (the
    /// plan's range), rounding ties (d·m an odd multiple of 2^(r−1)).
    #[test]
    fn score_diff_lanes_equals_scalar() {
        let ds = [
            0,
            -1,
            -2,
            -3,
            -(1 << 20),
            -(1 << 30),
            -(1 << 30) - 1,
            -1_234_567_891,
            -(i32::MAX - 1),
            -i32::MAX,
            -7,
            -65_536,
            -65_537,
            -999_999,
            -5,
            -(1 << 26),
        ];
        let ms = [
            1 << 30,
            (1 << 30) + 1,
            1_518_500_250,
            2_000_000_000,
            i32::MAX,
        ];
        for &m in &ms {
            for r in 1..=32 {
                let scalar = |d: i32| (d as i64 * m as i64 + (1i64 << (r - 1))) >> r;
                let fits: [i32; 16] = ds.map(|d| if scalar(d) >= i32::MIN as i64 { d } else { 0 });
                for chunk in fits.chunks_exact(8) {
                    let d: [i32; 8] = chunk.try_into().unwrap();
                    let got = score_diff_lanes(i32x8::from(d), m, r).to_array();
                    for l in 0..8 {
                        assert_eq!(got[l] as i64, scalar(d[l]), "d {} m {m} r {r}", d[l]);
                    }
                }
            }
        }
        // A tie: d·m = −2^(r−1) rounds up to 0 (half up), −3·2^(r−1) to −1.
        let d = i32x8::from([-1, -3, -1, -3, 0, 0, 0, 0]);
        assert_eq!(
            score_diff_lanes(d, 1 << 30, 31).to_array()[..4],
            [0, -1, 0, -1]
        );
    }

    /// Per-lane multipliers and shifts (left and right) match the scalar requantization.
    #[test]
    fn mbqm_lanes_equals_scalar() {
        let v = values();
        let mult: [i32; 8] = [
            1 << 30,
            i32::MAX,
            1_518_500_250,
            1 << 30,
            1_073_741_825,
            2_000_000_000,
            1_234_567_890,
            1_500_000_000,
        ];
        let shift: [i32; 8] = [-31, -20, -1, 0, 1, 5, -8, 8];
        for chunk in v.chunks_exact(8) {
            let x: [i32; 8] = core::array::from_fn(|l| chunk[l] >> (shift[l].max(0)));
            let got = mbqm_x8_lanes(i32x8::from(x), mult, shift).to_array();
            for l in 0..8 {
                assert_eq!(
                    got[l],
                    multiply_by_quantized_multiplier(x[l], mult[l], shift[l])
                );
            }
        }
    }
}
