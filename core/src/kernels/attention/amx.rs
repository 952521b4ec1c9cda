//! Intel AMX form of the attention's two products (on only where `conv::amx::enable` turned the
//! AMX paths on and the caller gave [`AttentionPlan::amx_bytes`] of scratch; heads of at most
//! 64 dims). The softmax between them is the softmax kernel's fast path in three steps per
//! block: each row's exponentials and their exact sum (`softmax::simd::score_row_exponentials`),
//! the sixteen rows' reciprocals at once (`softmax::avx512::reciprocals16`), and each row's
//! probabilities straight into the byte planes `P·V` reads (`probability_planes`): the same
//! numbers as the row softmax. Bit-identical to [`super::reference`].
//!
//! Sixteen query rows per block.
//! - **Scores**: one `tdpbssd` (s8 × s8) of the block's raw queries (`A`: 16 rows × dh bytes)
//!   and sixteen raw keys (`B`: `⌈dh/4⌉` dword rows of 16 keys × 4 dims) gives `Σ_d q·k` for
//!   16 × 16 pairs, and the zero points come back as sums: `Σ (q − zq)(k − zk) = Σ q·k − zk·Σ q
//!   − zq·Σ k + dh·zq·zk`. Only `−zq·Σ k` is added (per key, `colcorr`): the other two terms
//!   are the same for every score of a query row, and the softmax reads a row only through the
//!   differences `s − max(row)` (exact, mod.rs), so its probabilities are the same without them.
//!   `|Σ q·k − zq·Σ k| ≤ 2·dh·2^14`: no i32 wraps.
//! - **`P·V`**: the u16 probabilities split exactly into bytes, `p = 256·hi + lo` (both u8), and
//!   `Σ_j p·v = 256·Σ hi·v + Σ lo·v`: two `tdpbusd` (u8 × s8) per 64 keys against the raw values
//!   (`B`: 16 key dwords × 16 dims × 4 keys), then `Σ p·(v − zv) = Σ p·v − zv·Σ p`. `Σ lo·v` and
//!   `Σ hi·v` are at most `255·128·N < 2^31` (N ≤ 65 535), and the result below 2^25 (mod.rs):
//!   exact.
//!
//! Padding: keys past N are zero in `B` (both products), dims past dh are zero in `A` and `B`;
//! query rows past N in the last block have zero queries, no softmax and no output.

use super::{AmxLayout as Layout, AttentionPlan, AMX_ROWS as ROWS};
use crate::error::{Error, Result};
use crate::kernels::conv::amx::{release, TileConfig};
use crate::kernels::simd_util::{part, part_mut, take_scratch};
use crate::kernels::softmax;
use core::arch::asm;
use core::arch::x86_64::__m512i;

/// The tiles of both products, configured once per call: the scores' accumulator `tmm0` (16
/// rows × 64 bytes), the queries `tmm1` (16 rows × `4·dq` bytes) and a key block `tmm2` (`dq`
/// rows × 64 bytes); `P·V`'s accumulators `tmm3` (low bytes) and `tmm4` (high bytes), the
/// planes' chunks `tmm5`, `tmm6` and the values `tmm7`, all 16 rows × 64 bytes. (Two
/// configurations, loaded in turn for each block of sixteen query rows, cost two `ldtilecfg`
/// per block: a tenth of the 64-token bench's AMX samples. The scores' one accumulator chain
/// ran as fast as three at 4096 tokens: 121 against 121–125 ms.)
fn tiles_config(dq: usize) -> TileConfig {
    let dq = dq.clamp(1, 16);
    let full = (16, 64);
    TileConfig::of([full, (16, 4 * dq), (dq, 64), full, full, full, full, full])
}

/// The whole call on AMX (`Ok(true)`), or `Ok(false)` (nothing written) where this path does not
/// run: AMX off, a head over `AMX_MAX_HEAD_DIM` dims, or a scratch below the buffers (the
/// exponential table after them is used where the scratch also holds it: `amx_bytes`).
pub(super) fn eval(
    plan: &AttentionPlan<'_>,
    q: &[i8],
    k: &[i8],
    v: &[i8],
    out: &mut [i8],
    scratch: &mut [u8],
    mut external: Option<&mut softmax::simd::ExpTable<'_>>,
) -> Result<bool> {
    let (n, dh) = (plan.tokens, plan.head_dim);
    let lay = Layout::new(n, dh);
    if !crate::kernels::conv::amx::enabled()
        || dh > super::AMX_MAX_HEAD_DIM
        || plan.amx_bytes == 0
        || scratch.len() < lay.scratch_bytes()
    {
        return Ok(false);
    }
    plan.check_io(q, k, v, out)?;
    let have = scratch.len();
    let err = || Error::ScratchTooSmall {
        needed: plan.amx_bytes,
        actual: have,
    };
    let (lines, rest) = take_scratch::<__m512i>(scratch, lay.lines()).ok_or_else(err)?;
    let bytes: &mut [u8] = bytemuck::cast_slice_mut(lines);
    // The buffers, in `AmxLayout::parts`' order and sizes.
    let [kt, colcorr, vt, qs, scores, planes, sums] = {
        let mut bytes = Some(bytes);
        lay.parts().map(|len| {
            let (part, rest) = bytes.take().unwrap_or_default().split_at_mut_checked(len)?;
            bytes = Some(rest);
            Some(part)
        })
    };
    let (Some(kt), Some(colcorr), Some(vt), Some(qs)) = (kt, colcorr, vt, qs) else {
        return Err(err());
    };
    let (Some(scores), Some(planes), Some(sums)) = (scores, planes, sums) else {
        return Err(err());
    };
    let colcorr: &mut [i32] = bytemuck::cast_slice_mut(colcorr);
    let scores: &mut [i32] = bytemuck::cast_slice_mut(scores);
    let sums: &mut [i32] = bytemuck::cast_slice_mut(sums);
    // The caller's exponential table, or one after the buffers, as the blocked path takes it.
    let mut own = match external {
        Some(_) => None,
        None => super::blocked::exp_table(plan, rest)?,
    };
    let width = (plan.heads * dh).max(1);
    let (zq, zv) = (plan.q.zero_point, plan.v.zero_point);
    let config = tiles_config(lay.dq);
    // The work runs in a closure so that every exit, `?` included, reaches the `tilerelease`
    // below.
    // SAFETY: `enabled()` means the CPU has AMX and the integrator obtained the OS's permission
    // for the tile state (`conv::amx::enable`); `scores_tiles` and `pv_tiles` use this
    // configuration and check their buffers.
    unsafe { config.load() };
    #[allow(clippy::redundant_closure_call)]
    let result = (|| -> Result<()> {
        for h in 0..plan.heads {
            let head = |rows, j| super::blocked::head_row(rows, width, h * dh, dh, j);
            pack_keys(kt, colcorr, &lay, n, |j| head(k, j), zq);
            pack_values(vt, &lay, n, |j| head(v, j));
            for i0 in (0..n).step_by(ROWS) {
                let rows = (n - i0).min(ROWS);
                for (m, line) in qs.chunks_exact_mut(64).enumerate() {
                    line.fill(0);
                    if m < rows {
                        for (d, &x) in line.iter_mut().zip(head(q, i0 + m)) {
                            *d = x as u8;
                        }
                    }
                }
                // SAFETY: tiles configured above (`tiles_config`); `scores_tiles` checks its
                // buffers.
                unsafe { scores_tiles(qs, kt, scores, &lay) };
                // Each row's exponentials in place of its scores and their exact sums, then
                // the sixteen rows' reciprocals at once (rows past N: sum 0, never read).
                let kb16 = lay.score_row();
                let mut exact = [0i64; ROWS];
                for (m, sum) in exact.iter_mut().enumerate().take(rows) {
                    let s = part_mut(scores, m * kb16, n);
                    // SAFETY: this module is compiled only under `cfg(vnni512)`, which
                    // core/build.rs sets only when the build enables avx512f and avx512bw.
                    let range = unsafe { add_corrections(s, colcorr) };
                    // (Two arms for the two tables: their lifetimes differ.)
                    let sm = &plan.softmax;
                    *sum = match (external.as_deref_mut(), own.as_mut()) {
                        (Some(t), _) => {
                            softmax::simd::score_row_exponentials(sm, Some(t), s, range)
                        }
                        (None, t) => softmax::simd::score_row_exponentials(sm, t, s, range),
                    };
                }
                let (scale, bits) = softmax::avx512::reciprocals16(&exact);
                let mut psum = [0i32; ROWS];
                let pr = lay.plane_row();
                let (lo, hi) = planes.split_at_mut_checked(ROWS * pr).ok_or_else(err)?;
                for (m, ps) in psum.iter_mut().enumerate().take(rows) {
                    let e = part(scores, m * kb16, n);
                    let (l, r) = (part_mut(lo, m * pr, lay.k64), part_mut(hi, m * pr, lay.k64));
                    // The row softmax's output exponent (`row_u16_in_place_of`).
                    let exponent = bits[m] + 31 - 16;
                    *ps = softmax::avx512::probability_planes(e, scale[m], exponent, l, r);
                }
                for b in 0..lay.db {
                    // SAFETY: tiles configured above; `pv_tiles` checks its buffers.
                    let acc = unsafe { pv_tiles(lo, hi, vt, sums, &lay, b) };
                    for (m, (lanes, &ps)) in acc.iter().zip(&psum).enumerate().take(rows) {
                        let dims = (dh - (16 * b).min(dh)).min(16);
                        let dst = part_mut(out, (i0 + m) * width + h * dh + 16 * b, dims);
                        // SAFETY: as for `add_corrections`.
                        let y = unsafe { finish16(plan, lanes, zv.wrapping_mul(ps)) };
                        for (o, &y) in dst.iter_mut().zip(&y) {
                            *o = y;
                        }
                    }
                }
            }
        }
        Ok(())
    })();
    // SAFETY: as above; releases the tile state this call configured.
    unsafe { release() };
    result.map(|()| true)
}

/// `Kᵀ` of one head as `B` tiles, raw: block `b`'s dword row `d` holds dims `4d .. 4d + 4` of
/// keys `16b .. 16b + 16` (key `n` at bytes `4n ..`), zero past N and dh; and each key's
/// `colcorr[j] = −zq·Σ_d k[j, d]` (zero past N).
fn pack_keys<'k>(
    kt: &mut [u8],
    colcorr: &mut [i32],
    lay: &Layout,
    n: usize,
    key: impl Fn(usize) -> &'k [i8],
    zq: i32,
) {
    kt.fill(0);
    colcorr.fill(0);
    for j in 0..n {
        let (block, lane) = (j / 16, j % 16);
        let row = key(j);
        for (d, &x) in row.iter().enumerate() {
            let at = (block * lay.dq + d / 4) * 64 + 4 * lane + d % 4;
            if let Some(b) = kt.get_mut(at) {
                *b = x as u8;
            }
        }
        let sum: i32 = row.iter().map(|&x| x as i32).sum();
        if let Some(c) = colcorr.get_mut(j) {
            *c = zq.wrapping_mul(sum).wrapping_neg();
        }
    }
}

/// V of one head as `B` tiles, raw: dim block `b`'s dword row `r` (keys `4r .. 4r + 4`) holds
/// dim `16b + c` of key `4r + i` at byte `4c + i`; zero past N and dh.
fn pack_values<'v>(vt: &mut [u8], lay: &Layout, n: usize, value: impl Fn(usize) -> &'v [i8]) {
    vt.fill(0);
    let rows = lay.k64 / 4;
    for j in 0..n {
        for (d, &x) in value(j).iter().enumerate() {
            let at = ((d / 16) * rows + j / 4) * 64 + 4 * (d % 16) + j % 4;
            if let Some(b) = vt.get_mut(at) {
                *b = x as u8;
            }
        }
    }
}

/// Adds each key's correction to its score (`s[j] += colcorr[j]`) and returns the row's
/// maximum and minimum (the softmax's two passes over the row, here in the pass that writes it).
#[target_feature(enable = "avx512f")]
fn add_corrections(s: &mut [i32], colcorr: &[i32]) -> (i32, i32) {
    use core::arch::x86_64::*;
    let (s16, s_tail) = s.as_chunks_mut::<16>();
    let (c16, _) = colcorr.as_chunks::<16>();
    let (mut hi, mut lo) = (_mm512_set1_epi32(i32::MIN), _mm512_set1_epi32(i32::MAX));
    for (x, c) in s16.iter_mut().zip(c16) {
        let v = _mm512_add_epi32(bytemuck::cast(*x), bytemuck::cast(*c));
        (hi, lo) = (_mm512_max_epi32(hi, v), _mm512_min_epi32(lo, v));
        *x = bytemuck::cast(v);
    }
    let (mut max, mut min) = (_mm512_reduce_max_epi32(hi), _mm512_reduce_min_epi32(lo));
    // The tail's corrections follow the whole chunks'.
    let c_rest = colcorr.get(16 * s16.len()..).unwrap_or(&[]);
    for (x, &c) in s_tail.iter_mut().zip(c_rest) {
        *x = x.wrapping_add(c);
        (max, min) = (max.max(*x), min.min(*x));
    }
    (max, min)
}

/// Sixteen `Σ p·v` sums minus `zv·Σ p` (`offset`), requantized by the plan's per-tensor
/// multiplier (`avx512_util::requantize`, `plan.requant.apply` on sixteen lanes).
#[target_feature(enable = "avx512f")]
fn finish16(plan: &AttentionPlan<'_>, acc: &[i32; 16], offset: i32) -> [i8; 16] {
    use crate::kernels::avx512_util::{requantize, splat};
    use core::arch::x86_64::*;
    let rq = &plan.requant;
    let (m, s) = rq.channel(0);
    let x = _mm512_sub_epi32(bytemuck::cast(*acc), splat(offset));
    let y = requantize(
        x,
        splat(m),
        splat(s),
        rq.output_zero_point,
        rq.act_min,
        rq.act_max,
    );
    bytemuck::cast(_mm512_cvtepi32_epi8(y))
}

/// The block's scores: for each key block, `tdpbssd` of the staged queries (`qs`: 16 rows of
/// 64 bytes) and the block's `Kᵀ` tile, stored as row `m`'s keys `16b .. 16b + 16` at
/// `scores[m·16·kb + 16b]`. Nothing runs where a buffer is shorter than the tiles read.
///
/// # Safety
/// The tiles are configured ([`tiles_config`] for this layout).
#[target_feature(enable = "avx512f")]
// SAFETY: the `asm!` blocks rely on the configured tiles (the `# Safety` contract, stated by
// the one caller) and on the lengths checked at the top.
unsafe fn scores_tiles(qs: &[u8], kt: &[u8], scores: &mut [i32], lay: &Layout) {
    let row = lay.score_row();
    let stride = 4 * row;
    // `tmm1` reads 16 rows of `4·dq ≤ 64` bytes at stride 64; each key block `dq` rows of 64
    // bytes; each store 16 rows of 64 bytes at stride `4·row` bytes (`row = 16·(kb + 1)`
    // elements).
    if qs.len() < 64 * ROWS || kt.len() < 64 * lay.kb * lay.dq || scores.len() < ROWS * row {
        return;
    }
    // SAFETY: 16 rows of at most 64 bytes at stride 64 inside `qs` (checked).
    unsafe {
        asm!("tileloadd tmm1, [{p} + {s}*1]", p = in(reg) qs.as_ptr(), s = in(reg) 64usize,
            options(nostack, readonly))
    };
    for blk in 0..lay.kb {
        let (Some(bt), Some(dst)) = (kt.get(64 * lay.dq * blk..), scores.get_mut(16 * blk..))
        else {
            return;
        };
        // SAFETY: `dq` rows of 64 bytes from `64·dq·blk` (inside `kt`: checked), and 16 rows of
        // 16 elements at stride `row` from element `16·blk`: the last ends at
        // `15·row + 16·(blk + 1) ≤ 16·row` elements (blk < kb; checked); tiles configured.
        unsafe {
            asm!(
                "tilezero tmm0",
                "tileloadd tmm2, [{b} + {s}*1]",
                "tdpbssd tmm0, tmm1, tmm2",
                "tilestored [{d} + {t}*1], tmm0",
                b = in(reg) bt.as_ptr(),
                s = in(reg) 64usize,
                d = in(reg) dst.as_mut_ptr(),
                t = in(reg) stride,
                options(nostack)
            )
        };
    }
}

/// Dim block `b` of the block's `Σ_j p·v` (raw values): per 64 keys, `tdpbusd` of the low and
/// of the high probability bytes against the packed values; returns row `m`'s sixteen sums
/// `Σ lo·v + 256·Σ hi·v` (wrapping). Zeros where a buffer is shorter than the tiles read.
///
/// # Safety
/// The tiles are configured ([`tiles_config`]).
#[target_feature(enable = "avx512f")]
// SAFETY: as `scores_tiles`.
unsafe fn pv_tiles(
    lo: &[u8],
    hi: &[u8],
    vt: &[u8],
    sums: &mut [i32],
    lay: &Layout,
    b: usize,
) -> [[i32; 16]; ROWS] {
    let mut acc = [[0i32; 16]; ROWS];
    let chunks = lay.k64 / 64;
    let vrows = lay.k64 / 4;
    let pr = lay.plane_row();
    // Planes: 16 rows of `k64` bytes at stride `pr`; values: block `b`'s `k64/4` rows of 64
    // bytes; two stores of 16 rows of 64 bytes.
    if lo.len() < ROWS * pr
        || hi.len() < ROWS * pr
        || vt.len() < 64 * vrows * (b + 1)
        || sums.len() < 2 * 16 * ROWS
    {
        return acc;
    }
    // SAFETY: tiles configured.
    unsafe { asm!("tilezero tmm3", "tilezero tmm4", options(nostack, nomem)) };
    for c in 0..chunks {
        let (Some(l), Some(h), Some(w)) = (
            lo.get(64 * c..),
            hi.get(64 * c..),
            vt.get(64 * (vrows * b + 16 * c)..),
        ) else {
            return acc;
        };
        // SAFETY: rows m = 0..16 of 64 bytes at `64c + m·pr` inside each plane, and 16 rows of
        // 64 bytes from row `vrows·b + 16c` of the values (all checked above); tiles configured.
        unsafe {
            asm!(
                "tileloadd tmm5, [{l} + {s}*1]",
                "tileloadd tmm6, [{h} + {s}*1]",
                "tileloadd tmm7, [{w} + {t}*1]",
                "tdpbusd tmm3, tmm5, tmm7",
                "tdpbusd tmm4, tmm6, tmm7",
                l = in(reg) l.as_ptr(),
                h = in(reg) h.as_ptr(),
                w = in(reg) w.as_ptr(),
                s = in(reg) pr,
                t = in(reg) 64usize,
                options(nostack, readonly)
            )
        };
    }
    let Some((s_lo, s_hi)) = sums.split_at_mut_checked(16 * ROWS) else {
        return acc;
    };
    // SAFETY: each store writes 16 rows of 64 bytes at stride 64: 256 i32, inside `s_lo` and
    // `s_hi` (checked); tiles configured.
    unsafe {
        asm!(
            "tilestored [{a} + {s}*1], tmm3",
            "tilestored [{b} + {s}*1], tmm4",
            a = in(reg) s_lo.as_mut_ptr(),
            b = in(reg) s_hi.as_mut_ptr(),
            s = in(reg) 64usize,
            options(nostack)
        )
    };
    for ((row, l), h) in acc
        .iter_mut()
        .zip(s_lo.chunks_exact(16))
        .zip(s_hi.chunks_exact(16))
    {
        for ((a, &l), &h) in row.iter_mut().zip(l).zip(h) {
            *a = l.wrapping_add(h.wrapping_shl(8));
        }
    }
    acc
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The corrected row and its range against the plain loop: every length from 1 to 70 (whole
    /// 16-lane chunks and tails), the extremes where the row's maximum or minimum lies in the
    /// tail, and wrapping corrections.
    #[test]
    fn corrections_and_range_equal_the_plain_loop() {
        for n in 1..=70usize {
            for (at_max, at_min) in [(0, n - 1), (n - 1, 0), (n / 2, n - 1)] {
                let row: Vec<i32> = (0..n as i32).map(|j| (j * 7_919) % 1_001 - 500).collect();
                let mut corr: Vec<i32> = (0..80).map(|j| (j * 31) % 97 - 48).collect();
                corr[at_max] = i32::MAX - 600;
                corr[at_min] = i32::MIN + 600;
                let want: Vec<i32> = row
                    .iter()
                    .zip(&corr)
                    .map(|(&x, &c)| x.wrapping_add(c))
                    .collect();
                let range = (
                    *want.iter().max().unwrap_or(&0),
                    *want.iter().min().unwrap_or(&0),
                );
                let mut got = row.clone();
                // SAFETY: the module is compiled only where the build enables AVX-512 F.
                let r = unsafe { add_corrections(&mut got, &corr) };
                assert_eq!(got, want, "n {n}");
                assert_eq!(r, range, "n {n}, max at {at_max}, min at {at_min}");
            }
        }
    }
}
