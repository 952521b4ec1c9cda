//! int8 modulated deformable convolution (DCNv2, `torchvision.ops.deform_conv2d` = ONNX
//! `DeformConv`), NHWC.
//!
//! Inputs: features int8 `[N, H, W, C]` (per-tensor affine, zero point `zp`); offsets **i16**
//! `[N, Ho, Wo, 2·G·K]` (symmetric, scale `s_off`; channel `(g·K + k)·2` is Δy of tap `k` of
//! offset group `g`, `+1` is Δx; `K = kh·kw`, taps row-major); optional mask **u8**
//! `[N, Ho, Wo, G·K]` holding probabilities `m/256` (the sigmoid table's output); weights int8
//! OHWI `[M, kh, kw, C / groups]`, symmetric per output channel; bias i32 at `s_x·s_w[m]`.
//!
//! Fixed point, once per output position, tap and offset group (all integer, so the reference
//! and the fast path agree bit for bit):
//! 1. Sample coordinate with [`COORD_FRAC_BITS`] = 10 fractional bits (1/1024 pixel):
//!    `y = ((oy·sh + i·dh − pad_top) << 10) + Δy`, `Δy = (q·om + 2^(os−1)) >> os` where
//!    `om / 2^os ≈ s_off·2^10` ([`OffsetScale`]) — i64, exact for every i16 offset.
//! 2. Zero when `y ≤ −1` or `y ≥ H` (same for x), as torchvision; else corners
//!    `y0 = y >> 10`, `ly = y & 1023`, weights `wy = (1024 − ly, ly)`.
//! 3. Corner weight with the mask folded in, Q15: `W = (wy·wx·m + 2^12) >> 13`, `m` the u8 mask
//!    (256 without a mask); a corner outside the image gets `W = 0` (zero padding per corner).
//! 4. Per channel, the modulated sample in input LSB with [`SAMPLE_FRAC_BITS`] = 4 fractional
//!    bits: `v = (Σ W·(x − zp) + 2^10) >> 11`, |v| ≤ 4080.
//! 5. `acc[m] = Σ_{k,c} w[m,k,c]·v[k,c] + 16·bias[m]`, then the usual per-channel requantization
//!    with `M[m] = s_x·s_w[m] / (16·s_out)` ([`requant_multipliers`]).
//!
//! Why this precision is enough (docs/quantization.md, "Deformable convolution"): a coordinate
//! error of at most 2^-11 px moves a sample by at most 255/2048 < 0.125 input LSB even across
//! the steepest int8 edge, the Q15 weights and the Q4 sample add at most 2^-5 LSB more, all far
//! below the ±0.5 LSB of the input's own quantization.
//!
//! Overflow: `|v·w| ≤ 4080·128`, so the plan requires `depth·4080·128 + 16·max|bias| < 2^31`
//! (depth = `kh·kw·C/groups` ≤ [`MAX_DEFORM_DEPTH`]). Coordinates are clamped before they are
//! narrowed, so any i16 offset, including −32768 and 32767, reads zero rather than out of bounds.

#[cfg(all(vnni512, not(feature = "single-rounding")))]
#[allow(unsafe_code)]
mod amx;
#[cfg(all(target_arch = "x86_64", target_feature = "avx2", not(vnni512)))]
#[allow(unsafe_code)]
mod avx2;
pub mod reference;
pub mod simd;
#[cfg(vnni512)]
#[allow(unsafe_code)]
mod vnni;

use super::conv::Conv2dParams;
use super::simd_util::scratch_bytes_for;
use crate::error::{Error, Result};
use crate::tensor::{check_len, check_zero_point_i8, Padding, Requant, Shape4};

/// Fractional bits of a sample coordinate (1/1024 pixel).
pub const COORD_FRAC_BITS: u32 = 10;
/// Fractional bits of a modulated sample, in input LSB.
pub const SAMPLE_FRAC_BITS: u32 = 4;
/// Largest |v|: 255 input steps with 4 fractional bits.
pub const MAX_SAMPLE: i64 = 255 << SAMPLE_FRAC_BITS;
/// Largest `kh·kw·C/groups` (so `4080·128·depth` fits i32).
pub const MAX_DEFORM_DEPTH: usize = 4096;
/// Largest kernel (taps per offset group), for the fast path's per-tap tables.
pub const MAX_DEFORM_TAPS: usize = 64;

/// Geometry of a deformable convolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DeformParams {
    /// Vertical stride.
    pub stride_h: usize,
    /// Horizontal stride.
    pub stride_w: usize,
    /// Vertical dilation.
    pub dilation_h: usize,
    /// Horizontal dilation.
    pub dilation_w: usize,
    /// Explicit padding.
    pub padding: Padding,
    /// Convolution groups.
    pub groups: usize,
    /// Offset groups: input channels in `offset_groups` runs share one set of offsets and masks.
    pub offset_groups: usize,
}

impl Default for DeformParams {
    fn default() -> Self {
        DeformParams {
            stride_h: 1,
            stride_w: 1,
            dilation_h: 1,
            dilation_w: 1,
            padding: Padding::default(),
            groups: 1,
            offset_groups: 1,
        }
    }
}

/// `s_off·2^10` as `multiplier / 2^shift`, multiplier in [2^30, 2^31).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OffsetScale {
    /// Significand.
    pub multiplier: i32,
    /// Right shift, 1..=62.
    pub shift: u32,
}

impl OffsetScale {
    /// From the i16 offsets' scale (pixels per step). Errors unless finite, positive and in
    /// `[2^-52, 2^20)` pixels per step.
    pub fn from_scale(scale: f32) -> Result<Self> {
        crate::tensor::check_scale(scale)?;
        let s = scale as f64 * (1u64 << COORD_FRAC_BITS) as f64;
        // shift = 30 − floor(log2 s), found without libm.
        let mut shift: i32 = 30;
        let mut v = s;
        while v >= 2.0 {
            v /= 2.0;
            shift -= 1;
        }
        while v < 1.0 {
            v *= 2.0;
            shift += 1;
        }
        if !(1..=62).contains(&shift) {
            return Err(Error::InvalidScale);
        }
        let m = s * (1u64 << shift) as f64;
        let m = m as i64 + ((m - (m as i64) as f64) >= 0.5) as i64;
        let (m, shift) = if m >= 1 << 31 {
            (m >> 1, shift - 1)
        } else {
            (m, shift)
        };
        if !(1..=62).contains(&shift) {
            return Err(Error::InvalidScale);
        }
        Ok(OffsetScale {
            multiplier: m as i32,
            shift: shift as u32,
        })
    }

    /// An i16 offset in 1/1024 pixel, rounded half up.
    #[inline(always)]
    pub fn apply(self, q: i16) -> i64 {
        (q as i64 * self.multiplier as i64 + (1i64 << (self.shift - 1))) >> self.shift
    }
}

/// Fills per-channel requantization arrays for a deformable conv: `M[m] = s_x·s_w[m] /
/// (16·s_out)`, the 16 undoing the samples' 4 fractional bits.
pub fn requant_multipliers(
    input_scale: f32,
    weight_scales: &[f32],
    output_scale: f32,
    multipliers: &mut [i32],
    shifts: &mut [i32],
) -> Result<()> {
    crate::tensor::check_scale(input_scale)?;
    crate::tensor::per_channel_multipliers(
        input_scale / (1u32 << SAMPLE_FRAC_BITS) as f32,
        weight_scales,
        output_scale,
        multipliers,
        shifts,
    )
}

/// A checked deformable convolution.
#[derive(Debug, Clone, Copy)]
pub struct DeformPlan<'a> {
    /// Input shape (NHWC).
    pub input: Shape4,
    /// Filter shape (OHWI).
    pub filter: Shape4,
    /// Output shape (NHWC).
    pub output: Shape4,
    /// Geometry.
    pub params: DeformParams,
    /// Input zero point.
    pub input_zero_point: i32,
    /// The offsets' scale in fixed point.
    pub offset_scale: OffsetScale,
    /// Whether `eval` takes a mask.
    pub has_mask: bool,
    /// Weights, OHWI.
    pub weights: &'a [i8],
    /// Optional bias (at `s_x·s_w`), |bias| < 2^26.
    pub bias: Option<&'a [i32]>,
    /// Output requantization (from [`requant_multipliers`]).
    pub requant: Requant<'a>,
    /// Scratch bytes `eval` needs.
    pub scratch_bytes: usize,
    /// Scratch bytes past `scratch_bytes` for the AMX tile (`deform/amx.rs`), optional: the
    /// samples of sixteen pixels as two byte planes and the weights packed for the tile
    /// ([`amx_scratch_bytes`]); without them, or without AMX, the other paths run.
    pub amx_bytes: usize,
}

/// Output pixels per AMX tile (the tile's rows).
pub(crate) const AMX_PIXELS: usize = 16;

/// [`DeformPlan::amx_bytes`]: 64 bytes to reach a cache-line boundary, the low and high bytes
/// of sixteen pixels' samples (`depth` rounded up to 64 each), and the weights packed in
/// sixteen-channel blocks of as many bytes; 0 for several groups. (The plan caps `depth` at
/// `MAX_DEFORM_DEPTH` and the output channels fit an arena: no overflow; checked anyway.)
fn amx_scratch_bytes(filter: Shape4, groups: usize) -> usize {
    let k64 = (filter.h * filter.w * filter.c).div_ceil(64) * 64;
    let rows = (2 * AMX_PIXELS).checked_add(filter.n.div_ceil(16) * 16);
    match rows.and_then(|r| r.checked_mul(k64)) {
        Some(b) if groups == 1 => b + 64,
        _ => 0,
    }
}

/// One tap's bilinear corners: flat pixel index (`y·W + x`) and Q15 weight (0 = skip).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Tap {
    /// Pixel index of each corner within the image (valid only where the weight is non-zero).
    pub pixel: [usize; 4],
    /// Q15 weights of the corners (y0x0, y0x1, y1x0, y1x1), mask folded in.
    pub weight: [i32; 4],
}

impl<'a> DeformPlan<'a> {
    /// Checks everything once.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        params: DeformParams,
        input: Shape4,
        input_zero_point: i32,
        filter: Shape4,
        weights: &'a [i8],
        bias: Option<&'a [i32]>,
        offset_scale: f32,
        has_mask: bool,
        requant: Requant<'a>,
    ) -> Result<Self> {
        input.elements()?;
        check_len(weights.len(), filter.elements()?)?;
        check_zero_point_i8(input_zero_point)?;
        let (g, og) = (params.groups, params.offset_groups);
        if g == 0
            || og == 0
            || !input.c.is_multiple_of(g)
            || !filter.n.is_multiple_of(g)
            || !input.c.is_multiple_of(og)
        {
            return Err(Error::InvalidGroups);
        }
        if filter.c * g != input.c {
            return Err(Error::ShapeMismatch);
        }
        // The sampling grid before the offsets is a convolution's.
        let (oh, ow) = Conv2dParams {
            stride_h: params.stride_h,
            stride_w: params.stride_w,
            dilation_h: params.dilation_h,
            dilation_w: params.dilation_w,
            padding: params.padding,
            groups: g,
        }
        .output_hw(input, filter.h, filter.w)?;
        let output = Shape4::new(input.n, oh, ow, filter.n);
        output.elements()?;
        let taps = filter.h * filter.w;
        let depth = taps * filter.c;
        if taps > MAX_DEFORM_TAPS || depth > MAX_DEFORM_DEPTH {
            return Err(Error::AccumulationTooDeep);
        }
        let mut max_bias: i64 = 0;
        if let Some(b) = bias {
            check_len(b.len(), filter.n)?;
            max_bias = b.iter().map(|&v| (v as i64).abs()).max().unwrap_or(0);
        }
        if depth as i64 * MAX_SAMPLE * 128 + (max_bias << SAMPLE_FRAC_BITS) > i32::MAX as i64 {
            return Err(Error::AccumulationTooDeep);
        }
        // Offsets and mask buffers must be addressable.
        Shape4::new(input.n, oh, ow, 2 * og * taps).elements()?;
        requant.validate(filter.n)?;
        let k_pad = depth.div_ceil(16) * 16;
        // One i16 patch per pixel of the fast path's tile (four: the AVX-512 tile; the portable
        // one uses two), so the size is the same on every build.
        let scratch_bytes = scratch_bytes_for::<i16>(4 * g * k_pad);
        Ok(DeformPlan {
            input,
            filter,
            output,
            params,
            input_zero_point,
            offset_scale: OffsetScale::from_scale(offset_scale)?,
            has_mask,
            weights,
            bias,
            requant,
            scratch_bytes,
            amx_bytes: amx_scratch_bytes(filter, g),
        })
    }

    /// Taps per offset group (`kh·kw`).
    pub fn taps(&self) -> usize {
        self.filter.h * self.filter.w
    }

    /// Elements of the offsets buffer.
    pub fn offsets_len(&self) -> usize {
        let o = self.output;
        o.n * o.h * o.w * 2 * self.params.offset_groups * self.taps()
    }

    /// Elements of the mask buffer.
    pub fn mask_len(&self) -> usize {
        let o = self.output;
        o.n * o.h * o.w * self.params.offset_groups * self.taps()
    }

    /// Multiply-accumulates of the weighted sum per inference (the sampling adds 4 per input
    /// channel and tap).
    pub fn macs(&self) -> u64 {
        let o = self.output;
        (o.n * o.h * o.w * o.c) as u64 * (self.taps() * self.filter.c) as u64
    }

    pub(crate) fn check_io(
        &self,
        input: &[i8],
        offsets: &[i16],
        mask: Option<&[u8]>,
        output: &[i8],
    ) -> Result<()> {
        let (i, o) = (self.input, self.output);
        check_len(input.len(), i.n * i.h * i.w * i.c)?;
        check_len(offsets.len(), self.offsets_len())?;
        match (mask, self.has_mask) {
            (Some(m), true) => check_len(m.len(), self.mask_len())?,
            (None, false) => {}
            (Some(m), false) => check_len(m.len(), 0)?,
            (None, true) => check_len(0, self.mask_len())?,
        }
        check_len(output.len(), o.n * o.h * o.w * o.c)
    }

    /// The corners and weights of tap (`i`, `j`) of offset group `og` at output (`b`, `oy`, `ox`):
    /// steps 1–3 of the module docs. The reference's form of [`DeformPlan::tap_into`].
    #[inline]
    #[allow(clippy::too_many_arguments)]
    pub fn tap(
        &self,
        offsets: &[i16],
        mask: Option<&[u8]>,
        b: usize,
        oy: usize,
        ox: usize,
        og: usize,
        i: usize,
        j: usize,
    ) -> Tap {
        let mut t = Tap::default();
        self.tap_into(offsets, mask, b, oy, ox, og, i, j, &mut t);
        t
    }

    /// [`DeformPlan::tap`] written into `t` (every field), shared by both paths: it is the
    /// definition. Written in place because the fast path builds a pixel's taps in a table:
    /// returning the 48-byte `Tap` by value and copying it in stalled on store forwarding (in
    /// `perf` on the 32→16 bench, the load after the call held a fifth of the patch builder's
    /// samples).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub fn tap_into(
        &self,
        offsets: &[i16],
        mask: Option<&[u8]>,
        b: usize,
        oy: usize,
        ox: usize,
        og: usize,
        i: usize,
        j: usize,
        t: &mut Tap,
    ) {
        const F: u32 = COORD_FRAC_BITS;
        *t = Tap::default();
        let p = self.params;
        let (h, w) = (self.input.h as i64, self.input.w as i64);
        let taps = self.taps();
        let k = i * self.filter.w + j;
        let pix = (b * self.output.h + oy) * self.output.w + ox;
        let oc = (pix * self.params.offset_groups + og) * taps + k;
        let (Some(&qy), Some(&qx)) = (offsets.get(2 * oc), offsets.get(2 * oc + 1)) else {
            // `check_io` sized the offsets: not reached.
            return;
        };
        let dy = self.offset_scale.apply(qy);
        let dx = self.offset_scale.apply(qx);
        let base_y = (oy * p.stride_h + i * p.dilation_h) as i64 - p.padding.top as i64;
        let base_x = (ox * p.stride_w + j * p.dilation_w) as i64 - p.padding.left as i64;
        let y = (base_y << F) + dy;
        let x = (base_x << F) + dx;
        let one = 1i64 << F;
        if y <= -one || y >= h << F || x <= -one || x >= w << F {
            return;
        }
        let m = match mask {
            Some(mk) => mk.get(oc).map_or(0, |&v| v as i64),
            None => 256,
        };
        let (y0, x0) = (y >> F, x >> F);
        let (ly, lx) = (y & (one - 1), x & (one - 1));
        let wy = [one - ly, ly];
        let wx = [one - lx, lx];
        for (a, wya) in wy.iter().enumerate() {
            for (c, wxc) in wx.iter().enumerate() {
                let (yy, xx) = (y0 + a as i64, x0 + c as i64);
                if yy >= 0 && yy < h && xx >= 0 && xx < w {
                    let n = 2 * a + c;
                    // (2F + 8) − 15 = 13 bits dropped, rounding half up.
                    t.weight[n] = ((wya * wxc * m + (1 << 12)) >> 13) as i32;
                    t.pixel[n] = (yy * w + xx) as usize;
                }
            }
        }
    }

    /// Step 4 for one channel: the modulated sample of channel `c` of image `b`.
    #[inline(always)]
    pub fn sample(&self, input: &[i8], b: usize, tap: &Tap, c: usize) -> i32 {
        let plane = self.input.h * self.input.w;
        let mut s: i32 = 0;
        for n in 0..4 {
            if tap.weight[n] != 0 {
                // Inside the image (`tap` made it so); a miss reads as the zero point.
                let at = (b * plane + tap.pixel[n]) * self.input.c + c;
                let x = input.get(at).map_or(self.input_zero_point, |&v| v as i32);
                s += tap.weight[n] * (x - self.input_zero_point);
            }
        }
        (s + (1 << 10)) >> 11
    }

    /// Step 5: bias, requantize, clamp.
    #[inline(always)]
    pub fn finish(&self, acc: i32, co: usize) -> i8 {
        let acc = match self.bias {
            Some(b) => acc.wrapping_add(b.get(co).copied().unwrap_or(0) << SAMPLE_FRAC_BITS),
            None => acc,
        };
        self.requant.apply(acc, co)
    }
}

/// Runs the deformable convolution on the fast path (or the reference under `force-scalar`).
pub fn eval(
    plan: &DeformPlan<'_>,
    input: &[i8],
    offsets: &[i16],
    mask: Option<&[u8]>,
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    if cfg!(feature = "force-scalar") {
        reference::eval(plan, input, offsets, mask, output)
    } else {
        simd::eval(plan, input, offsets, mask, output, scratch)
    }
}
