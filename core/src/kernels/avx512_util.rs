//! Sixteen-lane AVX-512 F forms of the gemmlowp fixed-point helpers (`simd_util`'s eight-lane
//! ones), bit-identical to the scalar `crate::fixed` functions; compiled only when the whole
//! build enables `avx512f`. Used by the score-row softmax (`softmax/avx512.rs`), the VNNI
//! conv tile's epilogue (`conv/vnni.rs`) and the int8 add and mul (`elementwise/avx512.rs`).
//!
//! Every function is `#[target_feature(enable = "avx512f")]` and computes on values only (no
//! pointer is read, except [`load16`]'s bounds-checked slice), so callers with the feature call
//! them without `unsafe`.

use core::arch::x86_64::*;

/// Sixteen i32 lanes.
pub(crate) type Lanes = __m512i;

/// All lanes `x`.
#[inline]
#[target_feature(enable = "avx512f")]
pub(crate) fn splat(x: i32) -> Lanes {
    _mm512_set1_epi32(x)
}

/// Lanes `t[at .. at + 16]` (zeros where `t` is shorter), one 64-byte load. Reading a
/// `[i32; 16]` chunk through `bytemuck::cast(*chunk)` instead, LLVM sometimes copied it to the
/// stack as two 32-byte halves and loaded those as one vector, a store-forwarding stall (the
/// AVX-512 depthwise conv's per-channel tables: 5.6 → 3.4 ms once they were vectors; the conv
/// tile's epilogue, which had the same copy, measured the same either way).
#[allow(unsafe_code)]
#[inline]
#[target_feature(enable = "avx512f")]
pub(crate) fn load16(t: &[i32], at: usize) -> Lanes {
    match t.get(at..at.saturating_add(16)) {
        // SAFETY: `c` is sixteen readable i32 (64 bytes); the load needs no alignment.
        Some(c) => unsafe { _mm512_loadu_si512(c.as_ptr().cast()) },
        None => _mm512_setzero_si512(),
    }
}

/// `SaturatingRoundingDoublingHighMul` per lane as `low32((a·b + 2^30) >> 31)` (exact for
/// either sign, see `simd_util::mbqm_x8`); `a = b = i32::MIN` gives `i32::MAX`.
#[inline]
#[target_feature(enable = "avx512f")]
pub(crate) fn srdhm(a: Lanes, b: Lanes) -> Lanes {
    let r = srdhm_unsaturated(a, b);
    let min = splat(i32::MIN);
    let both_min = _mm512_cmpeq_epi32_mask(a, min) & _mm512_cmpeq_epi32_mask(b, min);
    _mm512_mask_mov_epi32(r, both_min, splat(i32::MAX))
}

/// [`srdhm`] without its saturating case: exact (the same value) for every pair of lanes but
/// `a = b = i32::MIN`, which callers rule out (e.g. one operand bounded away from it); four
/// vector operations fewer.
#[inline]
#[target_feature(enable = "avx512f")]
pub(crate) fn srdhm_unsaturated(a: Lanes, b: Lanes) -> Lanes {
    let nudge = _mm512_set1_epi64(1 << 30);
    let even = _mm512_add_epi64(_mm512_mul_epi32(a, b), nudge);
    let odd = _mm512_mul_epi32(_mm512_srli_epi64::<32>(a), _mm512_srli_epi64::<32>(b));
    let odd = _mm512_add_epi64(odd, nudge);
    _mm512_mask_blend_epi32(
        0xAAAA,
        _mm512_srli_epi64::<31>(even),
        _mm512_slli_epi64::<1>(odd),
    )
}

/// gemmlowp's `RoundingDivideByPOT` per lane with one `exponent` (0..=31).
#[inline]
#[target_feature(enable = "avx512f")]
pub(crate) fn rdbp(x: Lanes, exponent: i32) -> Lanes {
    rdbp_lanes(x, splat(exponent.clamp(0, 31)))
}

/// gemmlowp's `RoundingDivideByPOT` with lane `l`'s exponent `e[l]` (each in 0..=31):
/// `(x >> e) + (remainder > mask/2 + (x < 0))`.
#[inline]
#[target_feature(enable = "avx512f")]
pub(crate) fn rdbp_lanes(x: Lanes, e: Lanes) -> Lanes {
    let one = splat(1);
    // (1 << 31) − 1 wraps to i32::MAX, as the scalar path's i64 arithmetic gives.
    let mask = _mm512_sub_epi32(_mm512_sllv_epi32(one, e), one);
    let remainder = _mm512_and_si512(x, mask);
    let negative = _mm512_cmplt_epi32_mask(x, _mm512_setzero_si512());
    let half = _mm512_srai_epi32::<1>(mask);
    let threshold = _mm512_mask_add_epi32(half, negative, half, one);
    let shifted = _mm512_srav_epi32(x, e);
    let up = _mm512_cmpgt_epi32_mask(remainder, threshold);
    _mm512_mask_add_epi32(shifted, up, shifted, one)
}

/// `crate::fixed::double_rounding` (`MultiplyByQuantizedMultiplier`) per lane with lane `l`'s
/// multiplier `m[l]` and shift `s[l]` (each in `-31..=30`): `x << max(s, 0)` (wrapping, as the
/// scalar `wrapping_mul`), SRDHM, rounding divide by `2^min(max(−s, 0), 31)`.
#[inline]
#[target_feature(enable = "avx512f")]
pub(crate) fn mbqm(x: Lanes, m: Lanes, s: Lanes) -> Lanes {
    let zero = _mm512_setzero_si512();
    let left = _mm512_max_epi32(s, zero);
    let right = _mm512_min_epi32(_mm512_max_epi32(_mm512_sub_epi32(zero, s), zero), splat(31));
    rdbp_lanes(srdhm(_mm512_sllv_epi32(x, left), m), right)
}

/// [`mbqm`] with one multiplier `m ≥ 0` and one shift for all lanes, in one rounding where the
/// shift is a right shift (`shift ≤ −1`, i.e. `e = −shift ≥ 1`; else [`mbqm`] itself).
/// With `p = x·m` in i64, SRDHM is `⌊(p + 2^30) / 2^31⌋` (for either sign: gemmlowp's
/// negative nudge with a truncating division is the same floor) and never saturates (`m` is not
/// `i32::MIN`); the rounding divide of that `v` by `2^e` is `⌊(v + 2^(e−1) − [v < 0]) / 2^e⌋`
/// (half away from zero), and `v < 0` exactly when `p < −2^30`. Nested floors of integer
/// quotients merge (`⌊(⌊a/b⌋ + c)/d⌋ = ⌊(a + c·b)/(b·d)⌋`), so the result is
/// `⌊(p + 2^30 + 2^(30+e) − 2^31·[p < −2^30]) / 2^(31+e)⌋`: `|p| < 2^62` and the addend is
/// below 2^62, so nothing wraps. Twelve vector operations per sixteen lanes against
/// [`mbqm`]'s twenty-odd. Bit-identical to [`mbqm`] for every `x` (unit-tested).
#[cfg_attr(feature = "single-rounding", allow(dead_code))] // the int8 add and mul
#[inline]
#[target_feature(enable = "avx512f")]
pub(crate) fn mbqm_uniform(x: Lanes, m: i32, shift: i32) -> Lanes {
    if shift >= 0 || m < 0 {
        return mbqm(x, splat(m), splat(shift));
    }
    let e = (-(shift as i64)).min(31);
    let mult = _mm512_set1_epi64(m as i64);
    let add = _mm512_set1_epi64((1i64 << 30) + (1i64 << (30 + e)));
    let below = _mm512_set1_epi64(-(1i64 << 30));
    let fix = _mm512_set1_epi64(1i64 << 31);
    let count = _mm_cvtsi64_si128(31 + e);
    let round = |p: Lanes| -> Lanes {
        let t = _mm512_add_epi64(p, add);
        let t = _mm512_mask_sub_epi64(t, _mm512_cmplt_epi64_mask(p, below), t, fix);
        _mm512_sra_epi64(t, count)
    };
    let even = round(mul_epi32(x, mult));
    let odd = round(mul_epi32(_mm512_srli_epi64::<32>(x), mult));
    _mm512_mask_blend_epi32(0xAAAA, even, _mm512_slli_epi64::<32>(odd))
}

/// `crate::fixed::requantize` per lane (bias already added): [`mbqm`] with lane `l`'s
/// multiplier `m[l]` and shift `s[l]`, plus the zero point, clamped.
#[cfg_attr(any(not(vnni512), feature = "single-rounding"), allow(dead_code))] // the VNNI tiles' epilogues
#[inline]
#[target_feature(enable = "avx512f")]
pub(crate) fn requantize(x: Lanes, m: Lanes, s: Lanes, zp: i32, lo: i32, hi: i32) -> Lanes {
    let v = _mm512_add_epi32(mbqm(x, m, s), splat(zp));
    _mm512_min_epi32(_mm512_max_epi32(v, splat(lo)), splat(hi))
}

/// Channels `c0 .. c0 + 16` of `acc` (bias added) requantized to int8: [`requantize`] with the
/// channels' multipliers and shifts loaded as vectors (a per-tensor pair splat). The eight-lane
/// `simd_util::requant_x8` looks each lane's pair up through `Requant::channel`, which was most
/// of the pillars' requantization and a seventh of the small DCN. Single-rounding builds run
/// `requant_x8` on each half (the sixteen-lane form is double rounding). Channels past the
/// arrays' end get multiplier 0 (callers pass whole blocks).
#[cfg_attr(not(vnni512), allow(dead_code))] // the pillars' and the DCN's VNNI epilogues
#[inline]
#[target_feature(enable = "avx512f")]
pub(crate) fn requantize_channels(
    rq: &crate::tensor::Requant<'_>,
    acc: Lanes,
    c0: usize,
) -> [i8; 16] {
    #[cfg(not(feature = "single-rounding"))]
    {
        let lanes = |t: &[i32]| -> Lanes {
            match t {
                [one] => splat(*one),
                _ => load16(t, c0),
            }
        };
        let (zp, lo, hi) = (rq.output_zero_point, rq.act_min, rq.act_max);
        let y = requantize(acc, lanes(rq.multipliers), lanes(rq.shifts), zp, lo, hi);
        // In the int8 range already: `vpmovdb` truncates to the same bytes.
        bytemuck::cast(_mm512_cvtepi32_epi8(y))
    }
    #[cfg(feature = "single-rounding")]
    {
        use crate::kernels::simd_util::requant_x8;
        let [a, b]: [[i32; 8]; 2] = bytemuck::cast(acc);
        let (y0, y1) = (
            requant_x8(rq, wide::i32x8::from(a), c0),
            requant_x8(rq, wide::i32x8::from(b), c0 + 8),
        );
        bytemuck::cast([y0, y1])
    }
}

/// One output channel's requantization constants in the form [`requantize_prepared`] reads,
/// derived once per call from the channel's (multiplier, shift) instead of once per vector:
/// the left shift `max(s, 0)`, the right exponent `e = min(max(−s, 0), 31)`, the remainder
/// mask `2^e − 1` and its half (`mask >> 1`, the rounding threshold for `x ≥ 0`).
#[cfg_attr(any(not(vnni512), feature = "single-rounding"), allow(dead_code))]
#[derive(Clone, Copy)]
pub(crate) struct ShiftParts {
    pub left: i32,
    pub right: i32,
    pub mask: i32,
    pub half: i32,
}

impl ShiftParts {
    /// The parts of `shift` (any i32; a valid plan's is in `-31..=30`), as [`mbqm`] computes
    /// them per lane.
    #[cfg_attr(any(not(vnni512), feature = "single-rounding"), allow(dead_code))]
    pub(crate) fn of(shift: i32) -> Self {
        let right = shift.saturating_neg().clamp(0, 31);
        // (1 << 31) − 1 wraps to i32::MAX, as `rdbp_lanes` (and the scalar i64 form) gives.
        let mask = 1i32.wrapping_shl(right as u32).wrapping_sub(1);
        ShiftParts {
            left: shift.max(0),
            right,
            mask,
            half: mask >> 1,
        }
    }
}

/// `vpmuldq`: the signed products of the low dwords of each qword. Written as `asm!` because
/// `_mm512_mul_epi32` is lowered as a 64-bit multiply of two sign-extended operands, and where
/// LLVM hoisted one extension out of a loop (a multiplier table loaded once per channel block,
/// used for every pixel) it could no longer see the operand was one, and emitted `vpmullq` (three
/// µops, 15 cycles' latency) after an explicit extension of the other: in the AMX conv tile's
/// epilogue, half its samples.
#[cfg_attr(any(not(vnni512), feature = "single-rounding"), allow(dead_code))]
#[allow(unsafe_code)]
#[inline]
#[target_feature(enable = "avx512f")]
fn mul_epi32(a: Lanes, b: Lanes) -> Lanes {
    let r: Lanes;
    // SAFETY: `vpmuldq` on registers only (no memory, no stack, no flags); the function's
    // target feature guarantees AVX-512 F.
    unsafe {
        core::arch::asm!(
            "vpmuldq {r}, {a}, {b}",
            r = lateout(zmm_reg) r,
            a = in(zmm_reg) a,
            b = in(zmm_reg) b,
            options(pure, nomem, nostack, preserves_flags)
        );
    }
    r
}

/// [`requantize`] from constants prepared per channel: `m_odd` holds in lane `2i` the
/// multiplier of lane `2i + 1` (what `vpmuldq` reads for the odd products), and `left`,
/// `right`, `mask`, `half` are lanes of [`ShiftParts`]. Bit-identical to [`requantize`] for
/// every `x` provided no lane's multiplier is `i32::MIN` — which holds for every valid plan
/// (`fixed::validate_multiplier`: multipliers are ≥ 0; callers check it where they build the
/// tables) — because SRDHM's one saturating case, `a = b = i32::MIN`, then cannot occur. About
/// twenty vector operations per sixteen lanes against [`requantize`]'s thirty-three (the VNNI
/// conv tile's epilogue was a third of the samples of the 24-channel camera conv).
#[cfg_attr(any(not(vnni512), feature = "single-rounding"), allow(dead_code))]
#[allow(clippy::too_many_arguments)]
#[inline]
#[target_feature(enable = "avx512f")]
pub(crate) fn requantize_prepared(
    x: Lanes,
    m: Lanes,
    m_odd: Lanes,
    parts: [Lanes; 4],
    zp: i32,
    lo: i32,
    hi: i32,
) -> Lanes {
    let [left, right, mask, half] = parts;
    let a = _mm512_sllv_epi32(x, left);
    // SRDHM as `low32((a·m + 2^30) >> 31)`, even and odd lanes (see `srdhm`).
    let nudge = _mm512_set1_epi64(1 << 30);
    let even = _mm512_add_epi64(mul_epi32(a, m), nudge);
    let odd = mul_epi32(_mm512_srli_epi64::<32>(a), m_odd);
    let odd = _mm512_add_epi64(odd, nudge);
    let r = _mm512_mask_blend_epi32(
        0xAAAA,
        _mm512_srli_epi64::<31>(even),
        _mm512_slli_epi64::<1>(odd),
    );
    // RoundingDivideByPOT (see `rdbp_lanes`), its mask and half from the table.
    let remainder = _mm512_and_si512(r, mask);
    let negative = _mm512_cmplt_epi32_mask(r, _mm512_setzero_si512());
    let threshold = _mm512_mask_add_epi32(half, negative, half, splat(1));
    let shifted = _mm512_srav_epi32(r, right);
    let up = _mm512_cmpgt_epi32_mask(remainder, threshold);
    let q = _mm512_mask_add_epi32(shifted, up, shifted, splat(1));
    let v = _mm512_add_epi32(q, splat(zp));
    _mm512_min_epi32(_mm512_max_epi32(v, splat(lo)), splat(hi))
}

#[cfg(test)]
#[allow(unsafe_code)]
mod tests {
    use super::*;

    /// The one-rounding MBQM equals the scalar double rounding for every shift −31..=30 (the
    /// non-negative ones take `mbqm`), multipliers at 0, 1, 2^30 and i32::MAX and others, and
    /// inputs at both ends of i32, around ±2^30 (where the SRDHM's sign flips the nudge) and
    /// spread between.
    #[test]
    fn one_rounding_mbqm_equals_the_double_rounding() {
        if !std::arch::is_x86_feature_detected!("avx512f") {
            return;
        }
        let mut xs: Vec<i32> = vec![
            i32::MIN,
            i32::MIN + 1,
            -(1 << 30) - 1,
            -(1 << 30),
            -(1 << 30) + 1,
            -65_536,
            -32_768,
            -1,
            0,
            1,
            32_767,
            1 << 30,
            i32::MAX - 1,
            i32::MAX,
        ];
        let mut r = 0x9E37_79B9u32;
        for _ in 0..(16 * 64 - xs.len()) {
            r ^= r << 13;
            r ^= r >> 17;
            r ^= r << 5;
            xs.push((r as i32) >> (r % 24));
        }
        for m in [
            0,
            1,
            3,
            1 << 30,
            (1 << 30) + 12_345,
            1_518_500_250,
            i32::MAX,
        ] {
            for shift in -31..=30 {
                for chunk in xs.chunks(16) {
                    let mut lanes = [0i32; 16];
                    lanes[..chunk.len()].copy_from_slice(chunk);
                    // SAFETY: AVX-512 F detected above; the function computes on values only.
                    let got: [i32; 16] =
                        unsafe { bytemuck::cast(mbqm_uniform(bytemuck::cast(lanes), m, shift)) };
                    for (l, &x) in lanes.iter().enumerate() {
                        let want = crate::fixed::double_rounding(x, m, shift);
                        assert_eq!(got[l], want, "x {x}, m {m}, shift {shift}");
                    }
                }
            }
        }
    }
}
