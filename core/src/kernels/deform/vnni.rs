//! AVX-512 VNNI form of the fast path's weighted sum: the modulated samples are i16 (|v| ≤ 4080,
//! so not the u8 operand of `vpdpbusd`), but `vpdpwssd` multiplies i16 pairs and adds both
//! products into an i32 lane — 32 MACs per `zmm` instruction against the 16 of the portable
//! path's `pmaddwd` + add. Four patches × four weight rows per pass: each widened weight vector serves four pixels,
//! each patch vector four rows. Integer sums are
//! exact (`|v·w| ≤ 4080·128` and the plan caps the depth so the total fits i32), so only the
//! order of additions differs from the reference: bit-identical.

use crate::kernels::conv::vnni::lanes::reduce4;
use core::arch::x86_64::*;

/// Taps per step: 32 i16 samples fill one `zmm`.
const STEP: usize = 32;

/// [`dot4x4`] from code built without `#[target_feature]`.
#[inline(always)]
pub(super) fn dot_quad(p: [&[i16]; 4], rows: [&[i8]; 4]) -> [[i32; 4]; 4] {
    // SAFETY: this module is compiled only under `cfg(vnni512)`, which core/build.rs sets only
    // when the whole build enables avx512f, avx512bw and avx512vnni: the target CPU has them.
    unsafe { dot4x4(p, rows) }
}

/// `out[p][r] = Σ_k patch_p[k] · rows[r][k]` over the rows' length `k` (all four equal, at most
/// the patches' length). Patches past `k` are not read.
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn dot4x4(p: [&[i16]; 4], rows: [&[i8]; 4]) -> [[i32; 4]; 4] {
    let k = rows[0].len();
    let mut acc = [[_mm512_setzero_si512(); 4]; 4];
    let [(c0, _), (c1, _), (c2, _), (c3, _)] = p.map(|x| x.as_chunks::<STEP>());
    let [(r0, _), (r1, _), (r2, _), (r3, _)] = rows.map(|r| r.as_chunks::<STEP>());
    let full = r0
        .len()
        .min(c0.len())
        .min(c1.len())
        .min(c2.len())
        .min(c3.len());
    for i in 0..full {
        // Fixed-size loops over `[V; 4]` arrays unroll into registers (16 accumulators).
        let v = [
            load_i16(&c0[i]),
            load_i16(&c1[i]),
            load_i16(&c2[i]),
            load_i16(&c3[i]),
        ];
        for (r, row) in [r0, r1, r2, r3].into_iter().enumerate() {
            let w = match row.get(i) {
                Some(chunk) => widen_i8(chunk),
                None => _mm512_setzero_si512(),
            };
            for (a, x) in acc.iter_mut().zip(v) {
                a[r] = _mm512_dpwssd_epi32(a[r], x, w);
            }
        }
    }
    // The last k mod 32 taps: zero-filled copies, so no load reaches past any slice.
    let at = full * STEP;
    if at < k {
        let v = p.map(|x| tail_i16(x, at, k));
        for (r, row) in rows.iter().enumerate() {
            let w = tail_i8(row, at, k);
            for (a, x) in acc.iter_mut().zip(v) {
                a[r] = _mm512_dpwssd_epi32(a[r], x, w);
            }
        }
    }
    [
        reduce4(acc[0]),
        reduce4(acc[1]),
        reduce4(acc[2]),
        reduce4(acc[3]),
    ]
}

/// 32 i16 as one vector.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn load_i16(chunk: &[i16; STEP]) -> __m512i {
    // SAFETY: `chunk` is 64 readable bytes; the load has no alignment requirement.
    unsafe { _mm512_loadu_si512(chunk.as_ptr().cast()) }
}

/// 32 i8 sign-extended to 32 i16.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn widen_i8(chunk: &[i8; STEP]) -> __m512i {
    // SAFETY: `chunk` is 32 readable bytes; the load has no alignment requirement.
    _mm512_cvtepi8_epi16(unsafe { _mm256_loadu_si256(chunk.as_ptr().cast()) })
}

/// Elements `at..k` of `s` (fewer than 32) as a vector, zero beyond; zero where `s` is shorter.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn tail_i16(s: &[i16], at: usize, k: usize) -> __m512i {
    let mut buf = [0i16; STEP];
    for (d, &v) in buf.iter_mut().zip(s.get(at..k).unwrap_or(&[])) {
        *d = v;
    }
    load_i16(&buf)
}

/// [`tail_i16`] for a weight row, sign-extended.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn tail_i8(s: &[i8], at: usize, k: usize) -> __m512i {
    let mut buf = [0i8; STEP];
    for (d, &v) in buf.iter_mut().zip(s.get(at..k).unwrap_or(&[])) {
        *d = v;
    }
    widen_i8(&buf)
}

/// Step 4 of the module docs for 32 channels at a time, bit-identical: `pmaddwd` on corner
/// pairs, `Σ_n W_n·x_n` over the interleaved samples of corners (0, 1) and (2, 3), minus
/// `zp·Σ W` folded into the rounding constant: `v = (Σ W·x + 2^10 − zp·Σ W) >> 11`, exact in
/// i32 (`|W·x| < 2^22`). The Q15 weights are below 2^15 except when one corner takes the whole
/// sample (`W = 32768`, the others 0): that corner is paired with itself at 16384 + 16384.
/// `rows[n]` holds corner `n`'s channels from the run's first on (a zero-weight corner's row is
/// read and multiplied by 0). Fills whole 32-sample chunks of `out`; returns how many samples
/// it wrote (the caller finishes the rest).
#[inline(always)]
pub(super) fn sample_run(rows: [&[i8]; 4], weight: [i32; 4], zp: i32, out: &mut [i16]) -> usize {
    // SAFETY: as in `dot_pair`: the build enables avx512f, avx512bw and avx512vnni.
    unsafe { sample_chunks(rows, weight, zp, out) }
}

#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn sample_chunks(rows: [&[i8]; 4], weight: [i32; 4], zp: i32, out: &mut [i16]) -> usize {
    let (rows, w) = match weight.iter().position(|&w| w >= 1 << 15) {
        Some(n) => ([rows[n]; 4], [1 << 14, 1 << 14, 0, 0]),
        None => (rows, weight),
    };
    let pair = |lo: i32, hi: i32| _mm512_set1_epi32((hi << 16) | (lo & 0xFFFF));
    let (wa, wb) = (pair(w[0], w[1]), pair(w[2], w[3]));
    let round = _mm512_set1_epi32((1 << 10) - zp * (w[0] + w[1] + w[2] + w[3]));
    let (chunks, _) = out.as_chunks_mut::<STEP>();
    let [(r0, _), (r1, _), (r2, _), (r3, _)] = rows.map(|r| r.as_chunks::<STEP>());
    let mut done = 0;
    for ((((o, a), b), c), d) in chunks.iter_mut().zip(r0).zip(r1).zip(r2).zip(r3) {
        let (x0, x1, x2, x3) = (widen_i8(a), widen_i8(b), widen_i8(c), widen_i8(d));
        // Per 128-bit block, `unpacklo` pairs channels 0–3 of the block, `unpackhi` 4–7; the
        // in-block `packs` below puts them back in channel order.
        let lo = _mm512_add_epi32(
            _mm512_madd_epi16(_mm512_unpacklo_epi16(x0, x1), wa),
            _mm512_madd_epi16(_mm512_unpacklo_epi16(x2, x3), wb),
        );
        let hi = _mm512_add_epi32(
            _mm512_madd_epi16(_mm512_unpackhi_epi16(x0, x1), wa),
            _mm512_madd_epi16(_mm512_unpackhi_epi16(x2, x3), wb),
        );
        let lo = _mm512_srai_epi32::<11>(_mm512_add_epi32(lo, round));
        let hi = _mm512_srai_epi32::<11>(_mm512_add_epi32(hi, round));
        // |v| ≤ 4080: the saturating pack keeps every value.
        let v = _mm512_packs_epi32(lo, hi);
        // SAFETY: `o` is 64 writable bytes; the store has no alignment requirement.
        unsafe { _mm512_storeu_si512(o.as_mut_ptr().cast(), v) };
        done += STEP;
    }
    done
}
