//! AVX-512 VNNI form of the fast path's weighted sum: the modulated samples are i16 (|v| ≤ 4080,
//! so not the u8 operand of `vpdpbusd`), but `vpdpwssd` multiplies i16 pairs and adds both
//! products into an i32 lane — 32 MACs per `zmm` instruction against the 16 of the portable
//! path's `pmaddwd` + add. Four patches × four weight rows per pass: each widened weight vector serves four pixels,
//! each patch vector four rows. Integer sums are
//! exact (`|v·w| ≤ 4080·128` and the plan caps the depth so the total fits i32), so only the
//! order of additions differs from the reference: bit-identical.
//!
//! The samples: [`TapLanes`] holds a pixel's taps corner-major (steps 1–3 of `deform/mod.rs`
//! on sixteen taps per vector where the geometry fits the lanes, tap by tap elsewhere), and
//! [`sample_tap`] computes step 4 for a run of channels from it.

use super::{DeformPlan, Tap, MAX_DEFORM_TAPS};
use crate::kernels::avx512_util;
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
#[inline]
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

/// [`DeformPlan::finish`] for channels `co..co + 16` on sixteen lanes: `acc + 16·bias`
/// (wrapping, as the scalar form; `|bias| < 2^26`, so the shift cannot overflow), then
/// `avx512_util::requantize_channels`. (Called by the AMX tile, which single-rounding builds
/// leave out.)
#[cfg_attr(feature = "single-rounding", allow(dead_code))]
#[inline(always)]
pub(super) fn finish16(plan: &DeformPlan<'_>, acc: [i32; 16], co: usize) -> [i8; 16] {
    // SAFETY: as in `dot_quad`: the build enables avx512f, avx512bw and avx512vnni.
    unsafe { finish16_512(plan, acc, co) }
}

/// Output channels `co..co + 16` (weight `rows`) of the four patches `p`, requantized: four
/// [`dot4x4`]s and [`finish16_512`] in one call (the tile's calls had been a tenth of the
/// golden export's 32 → 16).
#[inline(always)]
pub(super) fn block16(
    plan: &DeformPlan<'_>,
    p: [&[i16]; 4],
    rows: [&[i8]; 16],
    co: usize,
) -> [[i8; 16]; 4] {
    // SAFETY: as in `dot_quad`.
    unsafe { block16_512(plan, p, rows, co) }
}

#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn block16_512(
    plan: &DeformPlan<'_>,
    p: [&[i16]; 4],
    rows: [&[i8]; 16],
    co: usize,
) -> [[i8; 16]; 4] {
    let q: [[[i32; 4]; 4]; 4] = core::array::from_fn(|r| {
        dot4x4(
            p,
            [
                rows[4 * r],
                rows[4 * r + 1],
                rows[4 * r + 2],
                rows[4 * r + 3],
            ],
        )
    });
    core::array::from_fn(|px| {
        let acc = core::array::from_fn(|i| q[i / 4][px][i % 4]);
        finish16_512(plan, acc, co)
    })
}

#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn finish16_512(plan: &DeformPlan<'_>, acc: [i32; 16], co: usize) -> [i8; 16] {
    let mut v: __m512i = bytemuck::cast(acc);
    if let Some(b) = plan.bias {
        let bias = avx512_util::load16(b, co);
        v = _mm512_add_epi32(v, _mm512_slli_epi32::<{ super::SAMPLE_FRAC_BITS }>(bias));
    }
    avx512_util::requantize_channels(&plan.requant, v, co)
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

/// One pixel's taps of one offset group as [`sample_tap`] reads them, corner-major: for tap `t`,
/// `row[n][t]` is where corner `n`'s channels start within the image, `(y·W + x)·C` (0 where
/// the corner is outside the image), `pair_a[t]` / `pair_b[t]` the Q15 weights of corners
/// (0, 1) / (2, 3) as the i16 pairs `pmaddwd` takes (`W_hi << 16 | W_lo`), and
/// `round[t] = 2^10 − zp·ΣW`. The one Q15 weight
/// that is not an i16, `W_0 = 32768` (a tap on a whole pixel: only corner 0 can reach it, since
/// every other corner's weight has a factor `ly` or `lx` ≤ 1023), is stored as corners 0 and 1
/// both on that pixel at 16384 each: the same sum.
///
/// [`TapLanes::fill`] computes steps 1–3 for sixteen taps per vector (the offsets' scaling in
/// i64 lanes, the rest in i32) where the plan's geometry fits those lanes ([`TapLanes::new`]);
/// elsewhere tap by tap through [`DeformPlan::tap_into`]. Both give the same table (tested).
pub(crate) struct TapLanes {
    row: [[usize; MAX_DEFORM_TAPS]; 4],
    pair_a: [i32; MAX_DEFORM_TAPS],
    pair_b: [i32; MAX_DEFORM_TAPS],
    round: [i32; MAX_DEFORM_TAPS],
    /// `i·dilation_h` and `j·dilation_w` of tap `k = i·kw + j`.
    grid_y: [i64; MAX_DEFORM_TAPS],
    grid_x: [i64; MAX_DEFORM_TAPS],
    /// Whether the lanes hold the plan's coordinates exactly (see `new`).
    lanes: bool,
}

/// Largest input height or width, and largest padding and sampling-grid extent, for the
/// vector taps: `H << 10` and `W << 10` fit i32 lanes with room, `y·W + x` below 2^31 is
/// checked separately, and every base coordinate is far inside i64.
const LANE_LIMIT: usize = 1 << 20;

impl TapLanes {
    /// An empty table for `plan`. The vector form needs `H, W < 2^20`, `H·W < 2^31`, `C < 2^32`
    /// (so `(y·W + x)·C` is one `vpmuludq`), and the sampling grid (`(Ho − 1)·sh +
    /// (kh − 1)·dh`, likewise for x) and the padding below 2^20, so that every coordinate the
    /// scalar form computes in i64 is the same in the lanes; the tap-by-tap form serves the
    /// rest.
    pub(crate) fn new(plan: &DeformPlan<'_>) -> Self {
        let (is, fs, os, p) = (plan.input, plan.filter, plan.output, plan.params);
        let extent = |o: usize, s: usize, k: usize, d: usize| {
            o.saturating_sub(1)
                .checked_mul(s)
                .zip(k.saturating_sub(1).checked_mul(d))
                .and_then(|(a, b)| a.checked_add(b))
                .is_some_and(|e| e < LANE_LIMIT)
        };
        let lanes = is.h < LANE_LIMIT
            && is.w < LANE_LIMIT
            && is.h * is.w < 1 << 31
            && is.c < 1 << 32
            && p.padding.top < LANE_LIMIT
            && p.padding.left < LANE_LIMIT
            && extent(os.h, p.stride_h, fs.h, p.dilation_h)
            && extent(os.w, p.stride_w, fs.w, p.dilation_w);
        let fw = fs.w.max(1);
        // Within `LANE_LIMIT` where `lanes` holds; unused otherwise.
        let grid = |k: usize, d: usize, along_y: bool| {
            let i = if along_y { k / fw } else { k % fw };
            i.saturating_mul(d).min(LANE_LIMIT) as i64
        };
        TapLanes {
            row: [[0; MAX_DEFORM_TAPS]; 4],
            pair_a: [0; MAX_DEFORM_TAPS],
            pair_b: [0; MAX_DEFORM_TAPS],
            round: [0; MAX_DEFORM_TAPS],
            grid_y: core::array::from_fn(|k| grid(k, p.dilation_h, true)),
            grid_x: core::array::from_fn(|k| grid(k, p.dilation_w, false)),
            lanes,
        }
    }

    /// Steps 1–3 of the module docs for every tap of offset group `og` at output `at` =
    /// (`b`, `oy`, `ox`).
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    fn fill(
        &mut self,
        plan: &DeformPlan<'_>,
        offsets: &[i16],
        mask: Option<&[u8]>,
        at: (usize, usize, usize),
        og: usize,
    ) {
        if !(self.lanes && self.fill_lanes(plan, offsets, mask, at, og)) {
            self.fill_taps(plan, offsets, mask, at, og);
        }
    }

    /// The tap-by-tap form: [`DeformPlan::tap_into`], then the corner-pair layout.
    fn fill_taps(
        &mut self,
        plan: &DeformPlan<'_>,
        offsets: &[i16],
        mask: Option<&[u8]>,
        (b, oy, ox): (usize, usize, usize),
        og: usize,
    ) {
        let (fw, c) = (plan.filter.w, plan.input.c);
        let zp = plan.input_zero_point;
        for k in 0..plan.taps().min(MAX_DEFORM_TAPS) {
            let mut t = Tap::default();
            plan.tap_into(offsets, mask, b, oy, ox, og, k / fw, k % fw, &mut t);
            let (mut px, mut w) = (t.pixel, t.weight);
            if w[0] == 1 << 15 {
                (w[0], w[1], px[1]) = (1 << 14, 1 << 14, px[0]);
            }
            for (n, &v) in px.iter().enumerate() {
                // Below the input's length (the tap's pixel is inside the image).
                self.row[n][k] = v.saturating_mul(c);
            }
            let pair = |lo: i32, hi: i32| (hi << 16) | (lo & 0xFFFF);
            self.pair_a[k] = pair(w[0], w[1]);
            self.pair_b[k] = pair(w[2], w[3]);
            self.round[k] = (1 << 10) - zp.wrapping_mul(w[0] + w[1] + w[2] + w[3]);
        }
    }

    /// The vector form, sixteen taps per step; `false` (table partly written) where the offsets
    /// or the mask are shorter than the plan's (not from `eval`, which checked them).
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    fn fill_lanes(
        &mut self,
        plan: &DeformPlan<'_>,
        offsets: &[i16],
        mask: Option<&[u8]>,
        (b, oy, ox): (usize, usize, usize),
        og: usize,
    ) -> bool {
        let (is, os, p) = (plan.input, plan.output, plan.params);
        let taps = plan.taps().min(MAX_DEFORM_TAPS);
        let pix = (b * os.h + oy) * os.w + ox;
        let oc0 = (pix * p.offset_groups + og) * taps;
        // Within 2^21 in magnitude (`new`).
        let by = (oy * p.stride_h) as i64 - p.padding.top as i64;
        let bx = (ox * p.stride_w) as i64 - p.padding.left as i64;
        let (h, w) = (is.h as i32, is.w as i32);
        let set = _mm512_set1_epi32;
        let scale = plan.offset_scale;
        let om = _mm512_set1_epi64(scale.multiplier as i64);
        let orn = _mm512_set1_epi64(1 << (scale.shift - 1));
        let osh = _mm_cvtsi64_si128(scale.shift as i64);
        // Step 1 for eight taps: `((base + grid) << 10) + (q·om + 2^(os−1)) >> os` in i64,
        // whether it is inside (−2^10, limit·2^10), and the value clamped to that range in i32.
        let coords = |d: __m256i, base: i64, grid: &[i64], limit: i32| {
            let g = match grid.first_chunk::<8>() {
                // SAFETY: 64 readable bytes; no alignment requirement.
                Some(g) => unsafe { _mm512_loadu_si512(g.as_ptr().cast()) },
                None => _mm512_setzero_si512(),
            };
            let d = _mm512_cvtepi32_epi64(d);
            let d = _mm512_sra_epi64(_mm512_add_epi64(_mm512_mul_epi32(d, om), orn), osh);
            let base = _mm512_slli_epi64::<10>(_mm512_add_epi64(_mm512_set1_epi64(base), g));
            let y = _mm512_add_epi64(base, d);
            let (lo, hi) = (
                _mm512_set1_epi64(-1 << 10),
                _mm512_set1_epi64((limit as i64) << 10),
            );
            let inside = _mm512_cmpgt_epi64_mask(y, lo) & _mm512_cmplt_epi64_mask(y, hi);
            let y = _mm512_min_epi64(_mm512_max_epi64(y, lo), hi);
            (_mm512_cvtepi64_epi32(y), inside)
        };
        let join =
            |lo: __m256i, hi: __m256i| _mm512_inserti64x4::<1>(_mm512_castsi256_si512(lo), hi);
        let mut k0 = 0;
        while k0 < taps {
            let n = (taps - k0).min(16);
            let Some(q) = offsets.get(2 * (oc0 + k0)..2 * (oc0 + k0 + n)) else {
                return false;
            };
            // SAFETY: `q` holds the 2n i16 the mask enables; masked-off lanes are not accessed.
            let v = unsafe { _mm512_maskz_loadu_epi16(lanes_u32(2 * n), q.as_ptr().cast()) };
            // Lane t: Δy in the low half, Δx in the high half (little-endian pairs).
            let dy = _mm512_srai_epi32::<16>(_mm512_slli_epi32::<16>(v));
            let dx = _mm512_srai_epi32::<16>(v);
            let half = |v: __m512i, i: usize| match i {
                0 => _mm512_castsi512_si256(v),
                _ => _mm512_extracti64x4_epi64::<1>(v),
            };
            let gy = self.grid_y.get(k0..).unwrap_or(&[]);
            let gx = self.grid_x.get(k0..).unwrap_or(&[]);
            let (y_lo, in_y_lo) = coords(half(dy, 0), by, gy, h);
            let (y_hi, in_y_hi) = coords(half(dy, 1), by, gy.get(8..).unwrap_or(&[]), h);
            let (x_lo, in_x_lo) = coords(half(dx, 0), bx, gx, w);
            let (x_hi, in_x_hi) = coords(half(dx, 1), bx, gx.get(8..).unwrap_or(&[]), w);
            // Lanes past the last tap compute a tap of offset zero, stored and never read.
            let inside = (in_y_lo & in_x_lo) as u16 | (((in_y_hi & in_x_hi) as u16) << 8);
            let (y, x) = (join(y_lo, y_hi), join(x_lo, x_hi));
            // Step 2: corners and fractions (y > −2^10, so y0 ≥ −1, and y0 < H).
            let (y0, x0) = (_mm512_srai_epi32::<10>(y), _mm512_srai_epi32::<10>(x));
            let frac = set(1023);
            let (ly, lx) = (_mm512_and_si512(y, frac), _mm512_and_si512(x, frac));
            let m = match mask {
                Some(mk) => {
                    let Some(mm) = mk.get(oc0 + k0..oc0 + k0 + n) else {
                        return false;
                    };
                    // SAFETY: `mm` holds the n bytes the mask enables.
                    let v =
                        unsafe { _mm512_maskz_loadu_epi8(lanes_u32(n) as u64, mm.as_ptr().cast()) };
                    _mm512_cvtepu8_epi32(_mm512_castsi512_si128(v))
                }
                None => set(256),
            };
            // Step 3: `(wy·wx·m + 2^12) >> 13`, at most 2^28 before the shift.
            let one = set(1 << 10);
            let (wy0, wy1) = (
                _mm512_mullo_epi32(_mm512_sub_epi32(one, ly), m),
                _mm512_mullo_epi32(ly, m),
            );
            let (wx0, wx1) = (_mm512_sub_epi32(one, lx), lx);
            let q15 = |a: __m512i, b: __m512i| {
                _mm512_srai_epi32::<13>(_mm512_add_epi32(_mm512_mullo_epi32(a, b), set(1 << 12)))
            };
            let zero = _mm512_setzero_si512();
            let y_first = _mm512_cmpge_epi32_mask(y0, zero);
            let y_second = _mm512_cmplt_epi32_mask(_mm512_add_epi32(y0, set(1)), set(h));
            let x_first = _mm512_cmpge_epi32_mask(x0, zero);
            let x_second = _mm512_cmplt_epi32_mask(_mm512_add_epi32(x0, set(1)), set(w));
            let corner = [
                inside & y_first & x_first,
                inside & y_first & x_second,
                inside & y_second & x_first,
                inside & y_second & x_second,
            ];
            let mut wt = [q15(wy0, wx0), q15(wy0, wx1), q15(wy1, wx0), q15(wy1, wx1)];
            // y0·W + x0 < H·W < 2^31 on the inside lanes (`new`).
            let base = _mm512_add_epi32(_mm512_mullo_epi32(y0, set(w)), x0);
            let mut px = [
                base,
                _mm512_add_epi32(base, set(1)),
                _mm512_add_epi32(base, set(w)),
                _mm512_add_epi32(base, set(w + 1)),
            ];
            for n in 0..4 {
                wt[n] = _mm512_maskz_mov_epi32(corner[n], wt[n]);
                px[n] = _mm512_maskz_mov_epi32(corner[n], px[n]);
            }
            let whole = _mm512_cmpeq_epi32_mask(wt[0], set(1 << 15));
            wt[0] = _mm512_mask_mov_epi32(wt[0], whole, set(1 << 14));
            wt[1] = _mm512_mask_mov_epi32(wt[1], whole, set(1 << 14));
            px[1] = _mm512_mask_mov_epi32(px[1], whole, px[0]);
            let pair = |lo: __m512i, hi: __m512i| {
                _mm512_or_si512(
                    _mm512_slli_epi32::<16>(hi),
                    _mm512_and_si512(lo, set(0xFFFF)),
                )
            };
            let sum = _mm512_add_epi32(
                _mm512_add_epi32(wt[0], wt[1]),
                _mm512_add_epi32(wt[2], wt[3]),
            );
            let round = _mm512_sub_epi32(
                set(1 << 10),
                _mm512_mullo_epi32(set(plan.input_zero_point), sum),
            );
            store16(&mut self.pair_a, k0, pair(wt[0], wt[1]));
            store16(&mut self.pair_b, k0, pair(wt[2], wt[3]));
            store16(&mut self.round, k0, round);
            // Pixels are non-negative and below 2^31, C below 2^32: `vpmuludq` of the
            // zero-extended lanes is the exact product.
            let c = _mm512_set1_epi64(is.c as i64);
            let rows = |v: __m256i| _mm512_mul_epu32(_mm512_cvtepu32_epi64(v), c);
            for (dst, v) in self.row.iter_mut().zip(px) {
                store8_wide(dst, k0, rows(half(v, 0)));
                store8_wide(dst, k0 + 8, rows(half(v, 1)));
            }
            k0 += 16;
        }
        true
    }
}

/// The low `n` bits (`n ≤ 32`).
#[inline(always)]
fn lanes_u32(n: usize) -> u32 {
    if n >= 32 {
        u32::MAX
    } else {
        (1u32 << n) - 1
    }
}

/// Sixteen i32 lanes into `dst[at..at + 16]` (skipped where `dst` is shorter: not in `fill`,
/// whose `at` is a multiple of 16 below `MAX_DEFORM_TAPS`).
#[inline]
#[target_feature(enable = "avx512f")]
fn store16(dst: &mut [i32; MAX_DEFORM_TAPS], at: usize, v: __m512i) {
    if let Some(d) = dst.get_mut(at..).and_then(|d| d.first_chunk_mut::<16>()) {
        // SAFETY: 64 writable bytes; no alignment requirement.
        unsafe { _mm512_storeu_si512(d.as_mut_ptr().cast(), v) };
    }
}

/// Eight u64 lanes into `dst[at..at + 8]` as usize (x86-64: the same width).
#[inline]
#[target_feature(enable = "avx512f")]
fn store8_wide(dst: &mut [usize; MAX_DEFORM_TAPS], at: usize, v: __m512i) {
    if let Some(d) = dst.get_mut(at..).and_then(|d| d.first_chunk_mut::<8>()) {
        // SAFETY: 64 writable bytes (usize is 8 bytes on x86-64); no alignment requirement.
        unsafe { _mm512_storeu_si512(d.as_mut_ptr().cast(), v) };
    }
}

/// [`super::simd::build_patch`] on AVX-512: the shared loops with [`TapLanes::fill`] and
/// [`sample_tap`] inlined, so a tap costs no call and no scalar tail.
#[inline(always)]
pub(super) fn build_patch(
    plan: &DeformPlan<'_>,
    input: &[i8],
    offsets: &[i16],
    mask: Option<&[u8]>,
    at: (usize, usize, usize),
    patch: &mut [i16],
    table: &mut TapLanes,
) {
    // SAFETY: as in `dot_quad`: the build enables avx512f, avx512bw and avx512vnni.
    unsafe { build_patch_512(plan, input, offsets, mask, at, patch, table) }
}

#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn build_patch_512(
    plan: &DeformPlan<'_>,
    input: &[i8],
    offsets: &[i16],
    mask: Option<&[u8]>,
    at: (usize, usize, usize),
    patch: &mut [i16],
    table: &mut TapLanes,
) {
    let is = plan.input;
    let image = at.0 * is.h * is.w * is.c;
    let fill = |t: &mut TapLanes, og: usize| t.fill(plan, offsets, mask, at, og);
    let sample = |t: &TapLanes, k: usize, c: usize, run: &mut [i16]| {
        let (Some(&a), Some(&b), Some(&r)) = (t.pair_a.get(k), t.pair_b.get(k), t.round.get(k))
        else {
            return;
        };
        let start = image + c;
        let rows = core::array::from_fn(|n| start + t.row[n].get(k).copied().unwrap_or(0));
        sample_tap(input, rows, (a, b, r), run);
    };
    super::simd::build_patch_with(plan, patch, table, fill, sample);
}

/// Step 4 of the module docs for one tap and a run of channels, bit-identical: `pmaddwd` on
/// corner pairs, `Σ_n W_n·x_n` over the interleaved samples of corners (0, 1) and (2, 3), minus
/// `zp·Σ W` folded into the rounding constant: `v = (Σ W·x + 2^10 − zp·Σ W) >> 11`, exact in
/// i32 (`|W·x| < 2^22`). `(pair_a, pair_b, round)` as [`TapLanes`] holds them; corner `n`'s
/// channels of the run start at `input[rows[n]]` (a zero-weight corner's row is read and
/// multiplied by 0). 32 channels per step; the last `len mod 32` through masked loads and a
/// masked store. Writes all of `out`, or nothing where a row would run past `input` (never
/// where the plan sized the buffers).
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn sample_tap(
    input: &[i8],
    rows: [usize; 4],
    (pair_a, pair_b, round): (i32, i32, i32),
    out: &mut [i16],
) {
    let (wa, wb) = (_mm512_set1_epi32(pair_a), _mm512_set1_epi32(pair_b));
    let round = _mm512_set1_epi32(round);
    // Per 128-bit block, `unpacklo` pairs channels 0–3 of the block, `unpackhi` 4–7; the
    // in-block `packs` puts them back in channel order. |v| ≤ 4080: the saturating pack keeps
    // every value.
    let samples = |x: [__m512i; 4]| {
        let lo = _mm512_add_epi32(
            _mm512_madd_epi16(_mm512_unpacklo_epi16(x[0], x[1]), wa),
            _mm512_madd_epi16(_mm512_unpacklo_epi16(x[2], x[3]), wb),
        );
        let hi = _mm512_add_epi32(
            _mm512_madd_epi16(_mm512_unpackhi_epi16(x[0], x[1]), wa),
            _mm512_madd_epi16(_mm512_unpackhi_epi16(x[2], x[3]), wb),
        );
        let lo = _mm512_srai_epi32::<11>(_mm512_add_epi32(lo, round));
        let hi = _mm512_srai_epi32::<11>(_mm512_add_epi32(hi, round));
        _mm512_packs_epi32(lo, hi)
    };
    let n = out.len();
    let [Some(r0), Some(r1), Some(r2), Some(r3)] =
        rows.map(|at| input.get(at..).and_then(|r| r.get(..n)))
    else {
        return;
    };
    let rows = [r0, r1, r2, r3];
    let (chunks, tail) = out.as_chunks_mut::<STEP>();
    let full = chunks.len();
    let [(c0, _), (c1, _), (c2, _), (c3, _)] = rows.map(|r| r.as_chunks::<STEP>());
    for ((((o, a), b), c), d) in chunks.iter_mut().zip(c0).zip(c1).zip(c2).zip(c3) {
        let x = [widen_i8(a), widen_i8(b), widen_i8(c), widen_i8(d)];
        // SAFETY: `o` is 64 writable bytes; the store has no alignment requirement.
        unsafe { _mm512_storeu_si512(o.as_mut_ptr().cast(), samples(x)) };
    }
    let rem = tail.len();
    if rem > 0 {
        let at = full * STEP;
        // rem < 32: bits 0..rem.
        let keep = (1u32 << rem) - 1;
        let x = rows.map(|r| {
            // SAFETY: every row holds at least `n = at + rem` bytes, so the `rem` lanes the
            // mask enables are in bounds; masked-off lanes are not accessed (they do not fault).
            let v = unsafe { _mm512_maskz_loadu_epi8(keep as u64, r.as_ptr().add(at).cast()) };
            _mm512_cvtepi8_epi16(_mm512_castsi512_si256(v))
        });
        // SAFETY: `tail` holds `rem` i16; the mask writes only those lanes.
        unsafe { _mm512_mask_storeu_epi16(tail.as_mut_ptr(), keep, samples(x)) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::deform::DeformParams;
    use crate::tensor::{Padding, Requant, Shape4};
    use proptest::prelude::*;

    /// A plan over `input` with a `kh × kw` kernel and one output channel.
    fn plan<'a>(
        params: DeformParams,
        input: Shape4,
        (kh, kw): (usize, usize),
        zp: i32,
        weights: &'a [i8],
        scale: f32,
        has_mask: bool,
    ) -> DeformPlan<'a> {
        let filter = Shape4::new(1, kh, kw, input.c / params.groups);
        DeformPlan::new(
            params, input, zp, filter, weights, None, scale, has_mask, REQUANT,
        )
        .unwrap()
    }

    const REQUANT: Requant<'static> = Requant {
        multipliers: &[1 << 30],
        shifts: &[0],
        output_zero_point: 0,
        act_min: -128,
        act_max: 127,
    };

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]
        /// The vector taps equal the tap-by-tap ones entry for entry, at every pixel and offset
        /// group: kernels up to 8 × 8 (64 taps: four vectors, the last partial), strides,
        /// dilations and padding, images down to one pixel, offsets over the whole i16 range,
        /// a few pixels or zero (every tap on a whole pixel: the 32768 weight), masks or none,
        /// zero points at both ends.
        #[test]
        fn vector_taps_equal_the_tap_by_tap_ones(
            (kh, kw) in (1usize..=8, 1usize..=8),
            (sh, sw, dh, dw) in (1usize..=3, 1usize..=3, 1usize..=3, 1usize..=3),
            pad in [0usize..=4, 0usize..=4, 0usize..=4, 0usize..=4],
            (n, eh, ew, og) in (1usize..=2, 0usize..=6, 0usize..=6, 1usize..=2),
            kind in 0u8..3,
            lg in -14i32..=3,
            masked in any::<bool>(),
            zp in prop_oneof![Just(-128i32), Just(127), -128i32..=127],
            seed in any::<u64>(),
        ) {
            if !std::arch::is_x86_feature_detected!("avx512bw") {
                return Ok(());
            }
            let padding = Padding { top: pad[0], bottom: pad[1], left: pad[2], right: pad[3] };
            let h = ((kh - 1) * dh + 1 + eh).saturating_sub(pad[0] + pad[1]).max(1);
            let w = ((kw - 1) * dw + 1 + ew).saturating_sub(pad[2] + pad[3]).max(1);
            let params = DeformParams {
                stride_h: sh,
                stride_w: sw,
                dilation_h: dh,
                dilation_w: dw,
                padding,
                groups: 1,
                offset_groups: og,
            };
            let input = Shape4::new(n, h, w, og);
            let weights = vec![1i8; kh * kw * og];
            let plan = plan(params, input, (kh, kw), zp, &weights, 2f32.powi(lg), masked);
            let mut x = seed | 1;
            let mut next = || {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                x
            };
            let offsets: Vec<i16> = (0..plan.offsets_len())
                .map(|_| match kind {
                    0 => next() as i16,
                    1 => (next() % 6001) as i16 - 3000,
                    _ => 0,
                })
                .collect();
            let mask: Vec<u8> = (0..plan.mask_len()).map(|_| next() as u8).collect();
            let mask = masked.then_some(&mask[..]);
            let (mut a, mut b) = (TapLanes::new(&plan), TapLanes::new(&plan));
            prop_assert!(a.lanes);
            let os = plan.output;
            let taps = plan.taps();
            for at in (0..os.n).flat_map(|b| {
                (0..os.h).flat_map(move |y| (0..os.w).map(move |x| (b, y, x)))
            }) {
                for g in 0..og {
                    // SAFETY: avx512f, avx512bw and avx512vnni are present (checked above; the
                    // module is compiled only where the build enables them).
                    let done = unsafe { a.fill_lanes(&plan, &offsets, mask, at, g) };
                    prop_assert!(done);
                    b.fill_taps(&plan, &offsets, mask, at, g);
                    for t in 0..taps {
                        for c in 0..4 {
                            prop_assert_eq!(a.row[c][t], b.row[c][t], "row {:?} {} {}", at, t, c);
                        }
                        prop_assert_eq!(a.pair_a[t], b.pair_a[t], "pair_a {:?} {}", at, t);
                        prop_assert_eq!(a.pair_b[t], b.pair_b[t], "pair_b {:?} {}", at, t);
                        prop_assert_eq!(a.round[t], b.round[t], "round {:?} {}", at, t);
                    }
                }
            }
        }
    }

    /// An input too tall for the lanes (`H = 2^20`) takes the tap-by-tap form, and the whole
    /// kernel still equals the reference on it.
    #[test]
    fn a_tall_input_takes_the_tap_by_tap_form() {
        if !std::arch::is_x86_feature_detected!("avx512bw") {
            return;
        }
        let input = Shape4::new(1, LANE_LIMIT, 1, 1);
        let weights = [3i8, -2, 5];
        let params = DeformParams {
            padding: Padding {
                top: 1,
                bottom: 1,
                left: 0,
                right: 0,
            },
            ..DeformParams::default()
        };
        let plan = plan(params, input, (3, 1), -5, &weights, 1.0 / 64.0, true);
        assert!(!TapLanes::new(&plan).lanes);
        let mut s = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        let x: Vec<i8> = (0..LANE_LIMIT).map(|_| next() as i8).collect();
        let offsets: Vec<i16> = (0..plan.offsets_len())
            .map(|_| (next() % 401) as i16 - 200)
            .collect();
        let mask: Vec<u8> = (0..plan.mask_len()).map(|_| next() as u8).collect();
        let mut out = vec![0i8; LANE_LIMIT];
        let mut scratch = vec![0u8; plan.scratch_bytes];
        super::super::simd::eval(&plan, &x, &offsets, Some(&mask), &mut out, &mut scratch).unwrap();
        let mut want = vec![0i8; LANE_LIMIT];
        super::super::reference::eval(&plan, &x, &offsets, Some(&mask), &mut want).unwrap();
        assert_eq!(out, want);
        // Not all one value: the offsets moved the samples.
        assert!(out.iter().any(|&v| v != out[0]));
    }
}
