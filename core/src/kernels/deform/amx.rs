//! Intel AMX form of the deformable conv's weighted sum (`amx-int8`; on only where
//! `conv::amx::enable` turned the conv's AMX path on, and the caller gave
//! [`DeformPlan::amx_bytes`] of scratch past `scratch_bytes`). Bit-identical to
//! [`super::reference`].
//!
//! The modulated samples are i16 (`|v| ≤ 4080`), and AMX multiplies bytes. So each sample is
//! split exactly into `v = 256·hi + lo`, `lo = v & 255` (u8) and `hi = v >> 8` (s8, −16..=15),
//! and `Σ w·v = 256·Σ w·hi + Σ w·lo`: one `tdpbusd` (u8 × s8) of the `lo` bytes and one
//! `tdpbssd` (s8 × s8) of the `hi` bytes against the same int8 weights, both exact in i32
//! (`|Σ w·hi| ≤ 16·128·depth`, and the plan caps `depth·4080·128` below 2^31, so `256·Σ w·hi`
//! and the final sum fit too). Two instructions of 16 384 multiply-adds against `vpdpwssd`'s 32.
//!
//! Tiles of sixteen output pixels, taken in the flattened (batch, row, column) order (the
//! pixels are independent; the last tile may be partial, its spare rows computed and dropped):
//! each pixel's samples are built as the portable path builds them (`simd::build_patch`) and
//! split into two byte planes, `[16 pixels][k64]` each (`k64` the depth rounded up to 64,
//! zeros past it), which are `A`. `B` is the weights packed as the conv tile packs them
//! (`[block][dword][16 channels × 4 bytes]`, rows of `k64/4` dwords), once per call into the
//! scratch. Accumulators `tmm0`/`tmm1` (`lo`) and `tmm2`/`tmm3` (`hi`) for two 16-channel
//! blocks per pass; `tmm4`/`tmm5` the planes' chunk, `tmm6` the weights'. Every chunk is a
//! full 64 bytes (the padding is zero weights), so one tile configuration serves every call.
//! The sums leave through the portable path's epilogue (`simd::finish_x8`, `plan.finish`).

use super::DeformPlan;
use crate::kernels::conv::amx::{release, zero_accumulators, Sums, TileConfig};
use crate::kernels::conv::vnni::packed;
use crate::kernels::simd_util::{part_mut, take_scratch};
use core::arch::asm;
use core::arch::x86_64::*;

/// Pixels per tile (the tiles' rows; `DeformPlan::amx_bytes` sizes the planes for them).
const PIXELS: usize = super::AMX_PIXELS;

/// The depth rounded up to whole 64-byte chunks.
fn k64(plan: &DeformPlan<'_>) -> usize {
    (plan.taps() * plan.filter.c).div_ceil(64) * 64
}

/// The whole call on AMX where it may run (the switch is on, one group, more than sixteen
/// output channels, the scratch holds `scratch_bytes + amx_bytes`); `false` (nothing
/// written) otherwise. The inputs are checked
/// by the caller (`simd::eval`).
pub(super) fn eval(
    plan: &DeformPlan<'_>,
    input: &[i8],
    offsets: &[i16],
    mask: Option<&[u8]>,
    output: &mut [i8],
    scratch: &mut [u8],
) -> bool {
    let need = plan.scratch_bytes.saturating_add(plan.amx_bytes);
    // One block of output channels leaves the tile too little to do per sampled pixel: the
    // golden export's 3×3 32 → 16 at 16×16 ran 110–113 µs on it against 96–104 on VNNI.
    let wide = plan.filter.n > 16;
    if !crate::kernels::conv::amx::enabled() || plan.amx_bytes == 0 || scratch.len() < need || !wide
    {
        return false;
    }
    let Some((head, tail)) = scratch.split_at_mut_checked(plan.scratch_bytes) else {
        return false;
    };
    let (fs, os) = (plan.filter, plan.output);
    let k = plan.taps() * fs.c;
    let k64 = k64(plan);
    let blocks = fs.n.div_ceil(16);
    let k_pad = k.div_ceil(16) * 16;
    let Some((patch, _)) = take_scratch::<i16>(head, k_pad) else {
        return false;
    };
    // The planes and the packed weights, from the tail's first cache-line boundary.
    let skip = tail.as_ptr().align_offset(64).min(tail.len());
    let Some(tail) = tail.get_mut(skip..) else {
        return false;
    };
    let Some((planes, weights)) = tail.split_at_mut_checked(2 * PIXELS * k64) else {
        return false;
    };
    let Some(weights) = weights.get_mut(..blocks * 16 * k64) else {
        return false;
    };
    packed::pack_rows(plan.weights, k, k64 / 4, blocks, weights);
    let Some((lo, hi)) = planes.split_at_mut_checked(PIXELS * k64) else {
        return false;
    };
    let pixels = os.n * os.h * os.w;
    // All eight tiles 16 rows × 64 bytes.
    let config = TileConfig::of([(PIXELS, 64); 8]);
    // SAFETY: `enabled()` means the CPU has AMX and the integrator obtained the OS's
    // permission for the tile state (`conv::amx::enable`).
    unsafe { config.load() };
    let mut sums = [const { Sums([[0; 16]; PIXELS]) }; 4];
    let mut table = super::simd::TapTable::new(plan);
    for first in (0..pixels).step_by(PIXELS) {
        let count = PIXELS.min(pixels - first);
        for j in 0..count {
            let at = first + j;
            let (b, oy, ox) = (at / (os.h * os.w), at / os.w % os.h, at % os.w);
            let at = (b, oy, ox);
            super::simd::build_patch(plan, input, offsets, mask, at, patch, &mut table);
            let (lo_row, hi_row) = (part_mut(lo, j * k64, k64), part_mut(hi, j * k64, k64));
            // SAFETY: this module is compiled only under `cfg(vnni512)`, which core/build.rs
            // sets only when the whole build enables avx512f, avx512bw and avx512vnni.
            unsafe { split(patch.get(..k).unwrap_or(&[]), lo_row, hi_row) };
        }
        let (planes, sizes, pixels) = ((&*lo, &*hi), (k64, blocks), (first, count));
        // SAFETY: as above (the tile state is configured); `tile` checks its buffers.
        unsafe { tile(plan, planes, weights, sizes, pixels, output, &mut sums) };
    }
    // SAFETY: as above; releases the tile state this call configured.
    unsafe { release() };
    true
}

/// `patch` (i16 samples) into `lo` (`v & 255`) and `hi` (`v >> 8`) bytes, zeros past it up to
/// the planes' length.
#[target_feature(enable = "avx512f,avx512bw")]
fn split(patch: &[i16], lo: &mut [u8], hi: &mut [u8]) {
    let (chunks, tail) = patch.as_chunks::<32>();
    let (lo_c, _) = lo.as_chunks_mut::<32>();
    let (hi_c, _) = hi.as_chunks_mut::<32>();
    for ((v, l), h) in chunks.iter().zip(lo_c).zip(hi_c) {
        let v: __m512i = bytemuck::cast(*v);
        *l = bytemuck::cast(_mm512_cvtepi16_epi8(v));
        *h = bytemuck::cast(_mm512_cvtepi16_epi8(_mm512_srai_epi16::<8>(v)));
    }
    let done = 32 * chunks.len();
    for (i, &v) in tail.iter().enumerate() {
        if let (Some(l), Some(h)) = (lo.get_mut(done + i), hi.get_mut(done + i)) {
            (*l, *h) = (v as u8, (v >> 8) as u8);
        }
    }
    let n = patch.len();
    for p in [lo, hi] {
        if let Some(rest) = p.get_mut(n..) {
            rest.fill(0);
        }
    }
}

/// The sixteen pixels from `first` (`count` of them real) against every block, two per pass,
/// into `output`. `false` where a buffer is shorter than the tiles read (nothing written; never
/// from `eval`, which cut them to size).
///
/// # Safety
/// The tiles are configured (`eval`).
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
// SAFETY: the `asm!` blocks below rely on the `# Safety` contract above, which the one caller
// (`eval`) states at its call, and on the lengths checked at the top.
unsafe fn tile(
    plan: &DeformPlan<'_>,
    (lo, hi): (&[u8], &[u8]),
    weights: &[u8],
    (k64, blocks): (usize, usize),
    (first, count): (usize, usize),
    output: &mut [i8],
    sums: &mut [Sums; 4],
) -> bool {
    let cout = plan.filter.n;
    let (k4, chunks) = (k64 / 4, k64 / 64);
    // Every tile load below reads inside these: 16 rows of `k64` bytes per plane (row m of
    // chunk c at `m·k64 + 64c`), and `blocks·k4` rows of 64 bytes of weights.
    if lo.len() < PIXELS * k64 || hi.len() < PIXELS * k64 || weights.len() < blocks * k4 * 64 {
        return false;
    }
    let mut b0 = 0;
    while b0 < blocks {
        let nb = (blocks - b0).min(2);
        // SAFETY: tiles configured (the contract).
        unsafe { zero_accumulators() };
        for c in 0..chunks {
            let (Some(a_lo), Some(a_hi)) = (lo.get(64 * c..), hi.get(64 * c..)) else {
                return false;
            };
            let (a_lo, a_hi) = (a_lo.as_ptr(), a_hi.as_ptr());
            // SAFETY: rows m = 0..16 of 64 bytes at `64c + m·k64`: inside the planes (checked
            // above, `c < k64/64`).
            unsafe {
                asm!(
                    "tileloadd tmm4, [{lo} + {s}*1]",
                    "tileloadd tmm5, [{hi} + {s}*1]",
                    lo = in(reg) a_lo,
                    hi = in(reg) a_hi,
                    s = in(reg) k64,
                    options(nostack, readonly)
                )
            };
            // Block b0 + bb's dwords 16c .. 16c + 16: 16 rows of 64 bytes.
            let w = |bb: usize| weights.get(((b0 + bb) * k4 + 16 * c) * 64..);
            let (Some(w0), w1) = (w(0), w(1)) else {
                return false;
            };
            // SAFETY: 16 rows of 64 bytes from dword `(b0 + bb)·k4 + 16c`, below
            // `blocks·k4` (checked above); tiles configured.
            unsafe {
                asm!(
                    "tileloadd tmm6, [{w} + {s}*1]",
                    "tdpbusd tmm0, tmm4, tmm6",
                    "tdpbssd tmm2, tmm5, tmm6",
                    w = in(reg) w0.as_ptr(),
                    s = in(reg) 64usize,
                    options(nostack, readonly)
                )
            };
            if let (2, Some(w1)) = (nb, w1) {
                // SAFETY: as above, block b0 + 1 < blocks.
                unsafe {
                    asm!(
                        "tileloadd tmm6, [{w} + {s}*1]",
                        "tdpbusd tmm1, tmm4, tmm6",
                        "tdpbssd tmm3, tmm5, tmm6",
                        w = in(reg) w1.as_ptr(),
                        s = in(reg) 64usize,
                        options(nostack, readonly)
                    )
                };
            }
        }
        let [s0, s1, s2, s3] = &mut *sums;
        // SAFETY: each store writes 16 rows of 64 bytes at stride 64: exactly one `Sums`
        // (1 KiB); tiles configured.
        unsafe {
            asm!(
                "tilestored [{a} + {s}*1], tmm0",
                "tilestored [{b} + {s}*1], tmm1",
                "tilestored [{c} + {s}*1], tmm2",
                "tilestored [{d} + {s}*1], tmm3",
                a = in(reg) s0.0.as_mut_ptr(),
                b = in(reg) s1.0.as_mut_ptr(),
                c = in(reg) s2.0.as_mut_ptr(),
                d = in(reg) s3.0.as_mut_ptr(),
                s = in(reg) 64usize,
                options(nostack)
            )
        };
        for bb in 0..nb {
            let co = (b0 + bb) * 16;
            let n = cout.saturating_sub(co).min(16);
            let (lo_s, hi_s) = (&sums[bb].0, &sums[2 + bb].0);
            for (j, (l, h)) in lo_s.iter().zip(hi_s).enumerate().take(count) {
                // Σ w·v = 256·Σ w·hi + Σ w·lo (exact: module docs).
                let acc: [i32; 16] = core::array::from_fn(|i| (h[i] << 8).wrapping_add(l[i]));
                let dst = part_mut(output, (first + j) * cout + co, n);
                finish_block(plan, &acc, co, dst);
            }
        }
        b0 += 2;
    }
    true
}

/// Channels `co ..` (`dst.len()` ≤ 16 of them) of one pixel from their accumulators: eight
/// lanes at a time, then one by one.
#[inline(always)]
fn finish_block(plan: &DeformPlan<'_>, acc: &[i32; 16], co: usize, dst: &mut [i8]) {
    let n = dst.len();
    if n == 16 {
        dst.copy_from_slice(&super::vnni::finish16(plan, *acc, co));
        return;
    }
    let mut c = 0;
    while c + 8 <= n {
        let lanes: [i32; 8] = core::array::from_fn(|i| acc[c + i]);
        let q = super::simd::finish_x8(plan, wide::i32x8::from(lanes), co + c);
        for (d, v) in part_mut(dst, c, 8).iter_mut().zip(q) {
            *d = v;
        }
        c += 8;
    }
    for (i, d) in dst.iter_mut().enumerate().skip(c) {
        *d = plan.finish(acc[i], co + i);
    }
}
