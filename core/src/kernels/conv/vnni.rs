//! x86-64 VNNI path of the dense and grouped convolution, compiled only when the build enables
//! AVX-512 VNNI (`avx512f`, `avx512bw`, `avx512vnni`: 64-byte `zmm` steps, e.g. `-C
//! target-cpu=native` on this machine) or, without AVX-512, AVX-VNNI (`avx2`, `avxvnni`: the
//! same `vpdpbusd` on 32-byte `ymm`); `core/build.rs` picks one (`cfg(vnni512)` /
//! `cfg(vnni256)`, both setting `cfg(vnni_conv)`). The portable `wide` path in [`super::simd`]
//! is always there. Bit-identical to [`super::reference`].
//!
//! `vpdpbusd` multiplies unsigned by signed bytes, four pairs per i32 lane, 64 multiply-adds
//! per instruction. The patch therefore holds `u = x + 128` (`x ^ 0x80`) and, for taps outside
//! the input, `zp + 128` (so that `u − (zp + 128) = x − zp` is 0 there, "skip the tap"). Then
//!
//! `Σ (x − zp)·w = Σ u·w − (zp + 128)·Σ w`
//!
//! over the whole weight row, with `Σ w` computed once per call. Every product is at most
//! 255·128 and a row has at most `MAX_ACCUMULATION_DEPTH` = 65 536 of them, so `Σ u·w`,
//! `(zp + 128)·Σ w` and their difference — the reference's accumulator — all fit i32: the
//! wrapping arithmetic is exact.
//!
//! The micro-kernel is four output pixels × four output channels: 16 zmm accumulators, four
//! patch and four weight loads per 64 bytes of the row. The last `k mod 64` bytes are masked
//! loads (nothing past the row is read), and the sixteen sums are reduced four at a time with
//! unpacks. Output rows whose width is not a multiple of four finish on the portable path.

use super::{Conv2dPlan, ConvOut};
use crate::kernels::simd_util::{part, part_mut, take_scratch};

/// Largest output channel count this path takes: the row sums live on the stack (4 KiB).
pub(super) const MAX_CHANNELS: usize = 1024;

/// Pixels per micro-kernel tile.
pub(super) const PIXELS: usize = 4;

/// `Σ w` of every weight row (`k` weights each), once per call; `None` (the tile does not run)
/// past [`MAX_CHANNELS`] output channels.
pub(super) fn row_sums(plan: &Conv2dPlan<'_>, k: usize) -> Option<[i32; MAX_CHANNELS]> {
    if plan.filter.n > MAX_CHANNELS {
        return None;
    }
    let mut sums = [0i32; MAX_CHANNELS];
    for (s, row) in sums.iter_mut().zip(plan.weights.chunks_exact(k.max(1))) {
        *s = row.iter().map(|&w| w as i32).sum();
    }
    Some(sums)
}

/// Pixels of output row (b, oy) the tile wrote ([`row_quads`], from code built without
/// `#[target_feature]`): 0 without row sums or scratch. Its u8 patches reuse the conv's i16
/// scratch (`PIXELS · span` bytes, the same as two i16 patches).
#[allow(clippy::too_many_arguments)]
pub(super) fn row<T: ConvOut>(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    b: usize,
    oy: usize,
    out_row: &mut [T],
    scratch: &mut [u8],
    k_pad: usize,
    sums: &Option<[i32; MAX_CHANNELS]>,
) -> usize {
    let Some(sums) = sums else { return 0 };
    let span = PIXELS * plan.params.groups * k_pad;
    let Some((patches, _)) = take_scratch::<u8>(scratch, span) else {
        return 0;
    };
    // SAFETY: this module is compiled only under `cfg(vnni_conv)`, which core/build.rs sets only
    // when the whole build enables the features of the selected tile (avx512f, avx512bw and
    // avx512vnni for `vnni512`; avx2 and avxvnni for `vnni256`): the target CPU has them.
    unsafe { row_quads(plan, input, b, oy, out_row, patches, k_pad, sums) }
}

/// Runs the first `PIXELS · ⌊w / PIXELS⌋` pixels of output row (b, oy) through the VNNI tile
/// and returns how many pixels it wrote. `patches` holds `PIXELS` u8 patches of `span` bytes
/// (every group's taps, each group padded to `k_pad`).
#[allow(clippy::too_many_arguments)]
#[cfg_attr(vnni512, target_feature(enable = "avx512f,avx512bw,avx512vnni"))]
#[cfg_attr(vnni256, target_feature(enable = "avx2,avxvnni"))]
pub(super) fn row_quads<T: ConvOut>(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    b: usize,
    oy: usize,
    out_row: &mut [T],
    patches: &mut [u8],
    k_pad: usize,
    sums: &[i32; MAX_CHANNELS],
) -> usize {
    let (fs, os, p) = (plan.filter, plan.output, plan.params);
    let k = fs.h * fs.w * fs.c;
    let span = p.groups * k_pad;
    let per_group = (fs.n / p.groups.max(1)).max(1);
    let offset = plan.input_zero_point + 128;
    let tiles = os.w / PIXELS;
    for t in 0..tiles {
        for j in 0..PIXELS {
            gather_u8(
                plan,
                input,
                b,
                oy,
                PIXELS * t + j,
                part_mut(patches, j * span, span),
            );
        }
        let out = part_mut(out_row, PIXELS * t * os.c, PIXELS * os.c);
        let mut px = out.chunks_exact_mut(os.c.max(1));
        let (Some(o0), Some(o1), Some(o2), Some(o3)) = (px.next(), px.next(), px.next(), px.next())
        else {
            return PIXELS * t;
        };
        let mut outs = [o0, o1, o2, o3];
        for g in 0..p.groups {
            let pg: [&[u8]; PIXELS] =
                core::array::from_fn(|j| part(patches, j * span + g * k_pad, k_pad));
            let w = part(plan.weights, g * per_group * k, per_group * k);
            let mut rows = w.chunks_exact(k.max(1));
            let mut co = g * per_group;
            let end = co + per_group;
            // Four channels at a time, then one at a time.
            while co + 4 <= end {
                let (Some(r0), Some(r1), Some(r2), Some(r3)) =
                    (rows.next(), rows.next(), rows.next(), rows.next())
                else {
                    break;
                };
                let acc = tile::<4>(pg, [r0, r1, r2, r3], k);
                store(plan, &mut outs, co, &acc, offset, sums);
                co += 4;
            }
            for r in rows.take(end - co) {
                store(plan, &mut outs, co, &tile::<1>(pg, [r], k), offset, sums);
                co += 1;
            }
        }
    }
    PIXELS * tiles
}

/// Corrects, biases and requantizes `acc[pixel][r]` into channel `co + r` of each pixel: four
/// channels × two pixels per eight-lane requantization when `R = 4`, one by one otherwise.
#[inline]
#[cfg_attr(vnni512, target_feature(enable = "avx512f,avx512bw,avx512vnni"))]
#[cfg_attr(vnni256, target_feature(enable = "avx2,avxvnni"))]
fn store<T: ConvOut, const R: usize>(
    plan: &Conv2dPlan<'_>,
    outs: &mut [&mut [T]; PIXELS],
    co: usize,
    acc: &[[i32; R]; PIXELS],
    offset: i32,
    sums: &[i32; MAX_CHANNELS],
) {
    let corrected = |r: usize, v: i32| {
        let sum = sums.get(co + r).copied().unwrap_or(0);
        v.wrapping_sub(offset.wrapping_mul(sum))
    };
    if R == 4 {
        let channels: [usize; 8] = core::array::from_fn(|l| co + l % 4);
        let (first, second) = outs.split_at_mut(2);
        for (pair, a) in [first, second].into_iter().zip(acc.chunks_exact(2)) {
            let lanes: [i32; 8] = core::array::from_fn(|l| {
                let v = a
                    .get(l / 4)
                    .and_then(|row| row.get(l % 4))
                    .copied()
                    .unwrap_or(0);
                corrected(l % 4, v)
            });
            let y = T::finish_lanes(plan, lanes, channels);
            for (j, o) in pair.iter_mut().enumerate() {
                for (r, &v) in y.iter().skip(4 * j).take(4).enumerate() {
                    if let Some(d) = o.get_mut(co + r) {
                        *d = v;
                    }
                }
            }
        }
        return;
    }
    for (o, a) in outs.iter_mut().zip(acc) {
        for (r, &v) in a.iter().enumerate() {
            if let Some(d) = o.get_mut(co + r) {
                *d = T::finish(plan, corrected(r, v), co + r);
            }
        }
    }
}

/// Gathers output pixel (b, oy, ox)'s receptive field as `x + 128` bytes (`zp + 128` where the
/// window leaves the input), in the layout of [`super::simd`]'s i16 patch (its walk).
#[inline]
fn gather_u8(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    b: usize,
    oy: usize,
    ox: usize,
    patch: &mut [u8],
) {
    let outside = (plan.input_zero_point + 128) as u8;
    super::simd::gather_into(plan, input, b, oy, ox, patch, outside, flip_sign);
}

/// `dst[i] = src[i] + 128` as u8 (`x ^ 0x80`), 32 bytes per vector op (`wide`, AVX2 here).
#[inline]
fn flip_sign(dst: &mut [u8], src: &[i8]) {
    let (d32, d_tail) = dst.as_chunks_mut::<32>();
    let (s32, s_tail) = src.as_chunks::<32>();
    let flip = wide::u8x32::splat(0x80);
    for (d, s) in d32.iter_mut().zip(s32) {
        let s: [u8; 32] = bytemuck::cast(*s);
        *d = (wide::u8x32::from(s) ^ flip).to_array();
    }
    for (d, &s) in d_tail.iter_mut().zip(s_tail) {
        *d = s as u8 ^ 0x80;
    }
}

/// `acc[p][r] = Σ_i patch_p[i] · row_r[i]` over the `k` bytes of each row (u8 × i8), one
/// vector of [`lanes::BYTES`] bytes per step.
#[inline]
#[cfg_attr(vnni512, target_feature(enable = "avx512f,avx512bw,avx512vnni"))]
#[cfg_attr(vnni256, target_feature(enable = "avx2,avxvnni"))]
fn tile<const R: usize>(patch: [&[u8]; PIXELS], rows: [&[i8]; R], k: usize) -> [[i32; R]; PIXELS] {
    let mut acc = [[lanes::zero(); R]; PIXELS];
    let mut at = 0;
    while at < k {
        let len = (k - at).min(lanes::BYTES);
        let w: [lanes::V; R] =
            core::array::from_fn(|r| lanes::load(bytemuck::cast_slice(rows[r]), at, len));
        for (a, p) in acc.iter_mut().zip(&patch) {
            let x = lanes::load(p, at, len);
            for (a, &w) in a.iter_mut().zip(&w) {
                *a = lanes::dpbusd(*a, x, w);
            }
        }
        at += lanes::BYTES;
    }
    acc.map(|a| {
        if R == 4 {
            let s = lanes::reduce4([a[0], a[1 % R], a[2 % R], a[3 % R]]);
            core::array::from_fn(|r| s[r])
        } else {
            a.map(|v| lanes::reduce4([v, lanes::zero(), lanes::zero(), lanes::zero()])[0])
        }
    })
}

/// AVX-512 VNNI: 64-byte `zmm` steps, masked loads for the row tail.
#[cfg(vnni512)]
mod lanes {
    use core::arch::x86_64::*;

    /// One vector.
    pub type V = __m512i;
    /// Bytes per vector (u8 × i8 products per `dpbusd`).
    pub const BYTES: usize = 64;

    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    pub fn zero() -> V {
        _mm512_setzero_si512()
    }

    /// 64 bytes of `s` from `at`, or the first `len < 64` of them with the rest zero (a masked
    /// load: the bytes past `len` are not read). Zero if `s` is shorter (never: the plan sized it).
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    pub fn load(s: &[u8], at: usize, len: usize) -> V {
        match s.get(at..at + len) {
            // SAFETY: `full` is 64 readable bytes (`get` checked the range).
            Some(full) if len == BYTES => unsafe { _mm512_loadu_si512(full.as_ptr().cast()) },
            // SAFETY: the mask selects the first `len < 64` bytes, all inside `part` (checked
            // by `get`); masked-off bytes are not accessed (AVX-512 fault suppression).
            Some(part) => unsafe {
                _mm512_maskz_loadu_epi8((1u64 << len) - 1, part.as_ptr().cast())
            },
            None => _mm512_setzero_si512(),
        }
    }

    /// `acc + Σ_4 u8·i8` per i32 lane.
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    pub fn dpbusd(acc: V, x: V, w: V) -> V {
        _mm512_dpbusd_epi32(acc, x, w)
    }

    /// The four horizontal sums of four vectors: pairwise unpacks fold the sixteen lanes of each
    /// into one lane of every 128-bit block, then the four blocks are added.
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    pub fn reduce4(a: [V; 4]) -> [i32; 4] {
        let t0 = _mm512_add_epi32(
            _mm512_unpacklo_epi32(a[0], a[1]),
            _mm512_unpackhi_epi32(a[0], a[1]),
        );
        let t1 = _mm512_add_epi32(
            _mm512_unpacklo_epi32(a[2], a[3]),
            _mm512_unpackhi_epi32(a[2], a[3]),
        );
        let u = _mm512_add_epi32(_mm512_unpacklo_epi64(t0, t1), _mm512_unpackhi_epi64(t0, t1));
        let h = _mm256_add_epi32(_mm512_castsi512_si256(u), _mm512_extracti64x4_epi64::<1>(u));
        let q = _mm_add_epi32(_mm256_castsi256_si128(h), _mm256_extracti128_si256::<1>(h));
        [
            _mm_extract_epi32::<0>(q),
            _mm_extract_epi32::<1>(q),
            _mm_extract_epi32::<2>(q),
            _mm_extract_epi32::<3>(q),
        ]
    }
}

/// AVX-VNNI (VEX `vpdpbusd` on `ymm`, e.g. Alder Lake and later client cores without AVX-512):
/// 32-byte steps; AVX2 has no byte-masked load, so a row tail is copied into a zeroed buffer.
#[cfg(vnni256)]
mod lanes {
    use core::arch::x86_64::*;

    /// One vector.
    pub type V = __m256i;
    /// Bytes per vector.
    pub const BYTES: usize = 32;

    #[inline]
    #[target_feature(enable = "avx2,avxvnni")]
    pub fn zero() -> V {
        _mm256_setzero_si256()
    }

    /// 32 bytes of `s` from `at`, or the first `len < 32` of them with the rest zero.
    #[inline]
    #[target_feature(enable = "avx2,avxvnni")]
    pub fn load(s: &[u8], at: usize, len: usize) -> V {
        let mut tail = [0u8; BYTES];
        let bytes: &[u8; BYTES] = match s.get(at..at + len) {
            Some(full) if len == BYTES => full.first_chunk().unwrap_or(&tail),
            Some(part) => {
                tail.iter_mut().zip(part).for_each(|(d, &b)| *d = b);
                &tail
            }
            None => &tail,
        };
        // SAFETY: `bytes` is 32 readable bytes.
        unsafe { _mm256_loadu_si256(bytes.as_ptr().cast()) }
    }

    /// `acc + Σ_4 u8·i8` per i32 lane.
    #[inline]
    #[target_feature(enable = "avx2,avxvnni")]
    pub fn dpbusd(acc: V, x: V, w: V) -> V {
        _mm256_dpbusd_avx_epi32(acc, x, w)
    }

    /// The four horizontal sums of four vectors (unpacks within the 128-bit halves, then the
    /// halves added).
    #[inline]
    #[target_feature(enable = "avx2,avxvnni")]
    pub fn reduce4(a: [V; 4]) -> [i32; 4] {
        let t0 = _mm256_add_epi32(
            _mm256_unpacklo_epi32(a[0], a[1]),
            _mm256_unpackhi_epi32(a[0], a[1]),
        );
        let t1 = _mm256_add_epi32(
            _mm256_unpacklo_epi32(a[2], a[3]),
            _mm256_unpackhi_epi32(a[2], a[3]),
        );
        let u = _mm256_add_epi32(_mm256_unpacklo_epi64(t0, t1), _mm256_unpackhi_epi64(t0, t1));
        let q = _mm_add_epi32(_mm256_castsi256_si128(u), _mm256_extracti128_si256::<1>(u));
        [
            _mm_extract_epi32::<0>(q),
            _mm_extract_epi32::<1>(q),
            _mm_extract_epi32::<2>(q),
            _mm_extract_epi32::<3>(q),
        ]
    }
}
