//! int8 2-D convolution (TFLite `CONV_2D` / `DEPTHWISE_CONV_2D` semantics, grouped in between).
//!
//! Activations NHWC int8 per-tensor affine; weights OHWI `[out, kh, kw, in / groups]` int8,
//! symmetric per output channel; bias i32 at `input_scale · weight_scale[c]`.
//!
//! `acc[co] = bias[co] + Σ_{ky,kx,ci} (x[iy, ix, g·Cg + ci] − zp_in) · w[co, ky, kx, ci]` over the
//! taps inside the input (outside taps contribute nothing, i.e. padding with the input zero
//! point, as TFLite does), then `out = clamp(zp_out + M[co]·acc, act_min, act_max)`.
//! Depthwise convolution is `groups == in_channels` with `in / groups == 1`; its channel
//! multiplier is `out / in` (TFLite's `[1, kh, kw, out]` depthwise weights transpose to
//! `[out, kh, kw, 1]`).
//!
//! Output type: int8 ([`Conv2dPlan::new`], [`eval`]) or i16 ([`Conv2dPlan::new_i16`],
//! [`eval_i16`]) — the same accumulator and the same MultiplyByQuantizedMultiplier, clamped to the
//! i16 range instead of int8. The deformable block's offset conv uses i16, because offsets of
//! tens of pixels need more than 8 bits (docs/quantization.md, "Deformable convolution").
//!
//! Overflow: the accumulation depth `kh·kw·(in / groups)` is capped at
//! [`MAX_ACCUMULATION_DEPTH`](super::MAX_ACCUMULATION_DEPTH), so the product sum fits in i32.

#[cfg(all(vnni512, not(feature = "single-rounding")))]
#[allow(unsafe_code)]
pub mod amx;
/// The AMX tile path's switch on builds without it (no AVX-512 VNNI tile, or single
/// rounding): always off.
#[cfg(not(all(vnni512, not(feature = "single-rounding"))))]
pub mod amx {
    /// Always `false`: this build has no AMX path.
    ///
    /// # Safety
    /// None needed here; `unsafe` to match the AMX build's contract (the caller has the OS's
    /// permission for the tile state).
    #[allow(unsafe_code)]
    // SAFETY: an `unsafe fn` only to match the AMX build's contract; nothing unsafe happens.
    pub unsafe fn enable() -> bool {
        false
    }

    /// Nothing to turn off.
    pub fn disable() {}

    /// Always `false`.
    pub fn enabled() -> bool {
        false
    }
}
#[cfg(avx2_conv)]
#[allow(unsafe_code)]
mod avx2;
#[cfg(all(vnni512, not(feature = "single-rounding")))]
#[allow(unsafe_code)]
mod depthwise512;
#[cfg(avx2_conv)]
#[allow(unsafe_code)]
mod depthwise_avx2;
pub mod reference;
pub mod simd;
#[cfg(vnni_conv)]
#[allow(unsafe_code)]
pub(crate) mod vnni;
#[cfg(avx2_conv)]
#[allow(unsafe_code)]
mod winograd;

use super::simd_util::scratch_bytes_for;
use super::MAX_ACCUMULATION_DEPTH;
use crate::error::{Error, Result};
use crate::tensor::{check_len, check_zero_point_i8, conv_output_size, Padding, Requant, Shape4};

/// Geometry of a convolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Conv2dParams {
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
    /// Channel groups (1 = dense, in_channels = depthwise).
    pub groups: usize,
}

impl Default for Conv2dParams {
    fn default() -> Self {
        Conv2dParams {
            stride_h: 1,
            stride_w: 1,
            dilation_h: 1,
            dilation_w: 1,
            padding: Padding::default(),
            groups: 1,
        }
    }
}

/// Element type a plan writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConvOutput {
    /// int8, the default.
    I8,
    /// i16 (requantized straight from the i32 accumulators).
    I16,
}

impl Conv2dParams {
    /// Output height and width of a `kh × kw` kernel over `input` with this geometry
    /// (`(in + pads − dil·(k − 1) − 1) / stride + 1`, checked; shared by the deformable conv).
    pub fn output_hw(&self, input: Shape4, kh: usize, kw: usize) -> Result<(usize, usize)> {
        let p = self.padding;
        let oh = conv_output_size(input.h, p.top, p.bottom, kh, self.stride_h, self.dilation_h)?;
        let ow = conv_output_size(input.w, p.left, p.right, kw, self.stride_w, self.dilation_w)?;
        Ok((oh, ow))
    }
}

/// A checked convolution: shapes, borrowed weights, bias and requantization.
#[derive(Debug, Clone, Copy)]
pub struct Conv2dPlan<'a> {
    /// Input shape (NHWC).
    pub input: Shape4,
    /// Filter shape (OHWI).
    pub filter: Shape4,
    /// Output shape (NHWC).
    pub output: Shape4,
    /// Geometry.
    pub params: Conv2dParams,
    /// Input zero point.
    pub input_zero_point: i32,
    /// Weights, OHWI.
    pub weights: &'a [i8],
    /// Optional bias, one per output channel.
    pub bias: Option<&'a [i32]>,
    /// Output requantization.
    pub requant: Requant<'a>,
    /// Scratch bytes `eval` needs.
    pub scratch_bytes: usize,
    /// Scratch bytes past `scratch_bytes` that let AVX-512 builds read patches in place from
    /// row windows ([`RowWindows`]) instead of gathering them: optional (with only
    /// `scratch_bytes` the same results come from the gather), so a model's arena does not grow
    /// for targets that cannot use them; 0 where the geometry does not allow windows.
    pub window_bytes: usize,
    /// Scratch bytes past `scratch_bytes + window_bytes` where AVX-512 builds pack the weights
    /// when they are larger than the tiles' stack buffer ([`INLINE_PACKED_BYTES`]: 3×3 over
    /// more than 56 channels into 256, say): optional too (with less the call runs in passes
    /// over groups of output channels, building every row's windows once per pass); 0 where
    /// the weights fit that buffer or the plan has several groups.
    pub packed_bytes: usize,
    /// What `eval` writes: int8 ([`eval`]) or i16 ([`eval_i16`]).
    pub output_type: ConvOutput,
}

impl<'a> Conv2dPlan<'a> {
    /// Checks everything once. `requant` holds TFLite-style per-channel (or per-tensor) multiplier
    /// and shift arrays, e.g. from [`crate::tensor::per_channel_multipliers`].
    pub fn new(
        params: Conv2dParams,
        input: Shape4,
        input_zero_point: i32,
        filter: Shape4,
        weights: &'a [i8],
        bias: Option<&'a [i32]>,
        requant: Requant<'a>,
    ) -> Result<Self> {
        Self::build(
            params,
            input,
            input_zero_point,
            filter,
            weights,
            bias,
            requant,
            ConvOutput::I8,
        )
    }

    /// Like [`Conv2dPlan::new`] for an i16 output: `requant` is checked against the i16 range.
    pub fn new_i16(
        params: Conv2dParams,
        input: Shape4,
        input_zero_point: i32,
        filter: Shape4,
        weights: &'a [i8],
        bias: Option<&'a [i32]>,
        requant: Requant<'a>,
    ) -> Result<Self> {
        Self::build(
            params,
            input,
            input_zero_point,
            filter,
            weights,
            bias,
            requant,
            ConvOutput::I16,
        )
    }

    #[allow(clippy::too_many_arguments)]
    fn build(
        params: Conv2dParams,
        input: Shape4,
        input_zero_point: i32,
        filter: Shape4,
        weights: &'a [i8],
        bias: Option<&'a [i32]>,
        requant: Requant<'a>,
        output_type: ConvOutput,
    ) -> Result<Self> {
        input.elements()?;
        check_len(weights.len(), filter.elements()?)?;
        check_zero_point_i8(input_zero_point)?;
        let groups = params.groups;
        if groups == 0 || !input.c.is_multiple_of(groups) || !filter.n.is_multiple_of(groups) {
            return Err(Error::InvalidGroups);
        }
        if filter.c * groups != input.c {
            return Err(Error::ShapeMismatch);
        }
        let (oh, ow) = params.output_hw(input, filter.h, filter.w)?;
        let output = Shape4::new(input.n, oh, ow, filter.n);
        output.elements()?;
        if filter.h * filter.w * filter.c > MAX_ACCUMULATION_DEPTH {
            return Err(Error::AccumulationTooDeep);
        }
        if let Some(b) = bias {
            check_len(b.len(), filter.n)?;
        }
        match output_type {
            ConvOutput::I8 => requant.validate(filter.n)?,
            ConvOutput::I16 => requant.validate_i16(filter.n)?,
        }
        let scratch_bytes = simd::scratch_elems(input, filter, groups).map_or(0, |(i16s, i32s)| {
            scratch_bytes_for::<i16>(i16s) + scratch_bytes_for::<i32>(i32s)
        });
        let window_bytes = match row_windows(input, filter, &params) {
            Some(w) => w.stride.checked_mul(filter.h).ok_or(Error::SizeOverflow)?,
            None => 0,
        };
        let packed_bytes = packed_weight_bytes(filter, groups);
        Ok(Conv2dPlan {
            input,
            filter,
            output,
            params,
            input_zero_point,
            weights,
            bias,
            requant,
            scratch_bytes,
            window_bytes,
            packed_bytes,
            output_type,
        })
    }

    /// True when this is a depthwise convolution (one input channel per group).
    pub fn is_depthwise(&self) -> bool {
        self.params.groups == self.input.c && self.filter.c == 1
    }

    /// Multiply-accumulates per inference (for throughput figures).
    pub fn macs(&self) -> u64 {
        let o = self.output;
        (o.n * o.h * o.w * o.c) as u64 * (self.filter.h * self.filter.w * self.filter.c) as u64
    }

    pub(crate) fn check_io<T: ConvOut>(&self, input: &[i8], output: &[T]) -> Result<()> {
        if T::TYPE != self.output_type {
            return Err(Error::OutputTypeMismatch);
        }
        check_len(
            input.len(),
            self.input.n * self.input.h * self.input.w * self.input.c,
        )?;
        check_len(
            output.len(),
            self.output.n * self.output.h * self.output.w * self.output.c,
        )
    }
}

/// An output element type of the convolution: how an accumulator becomes one.
pub trait ConvOut: Copy + Default + bytemuck::Pod {
    /// The plan output type that writes this element.
    const TYPE: ConvOutput;
    /// Bias, requantize and clamp output channel `c`.
    fn finish(plan: &Conv2dPlan<'_>, acc: i32, c: usize) -> Self;

    /// The output element of a value already requantized and clamped to the plan's range.
    fn from_requantized(v: i32) -> Self;

    /// Requantizes eight accumulators whose bias is already added, lane `l` with multiplier
    /// `m[l]` and shift `s[l]` (the channel's, from contiguous per-call tables): the same
    /// [`crate::fixed::requantize`] as [`ConvOut::finish`], bit-identical.
    #[inline(always)]
    fn finish_prepared(
        plan: &Conv2dPlan<'_>,
        biased: wide::i32x8,
        m: [i32; 8],
        s: [i32; 8],
    ) -> [Self; 8] {
        let (a, rq) = (biased.to_array(), &plan.requant);
        core::array::from_fn(|l| {
            Self::from_requantized(crate::fixed::requantize(
                a[l],
                m[l],
                s[l],
                rq.output_zero_point,
                rq.act_min,
                rq.act_max,
            ))
        })
    }
}

impl ConvOut for i8 {
    const TYPE: ConvOutput = ConvOutput::I8;
    #[inline(always)]
    fn finish(plan: &Conv2dPlan<'_>, acc: i32, c: usize) -> i8 {
        plan.requant.apply_biased(acc, plan.bias, c)
    }

    #[inline(always)]
    fn from_requantized(v: i32) -> i8 {
        v as i8
    }

    /// Eight lanes of vector arithmetic (`requant_vec`).
    #[inline(always)]
    fn finish_prepared(
        plan: &Conv2dPlan<'_>,
        biased: wide::i32x8,
        m: [i32; 8],
        s: [i32; 8],
    ) -> [i8; 8] {
        super::simd_util::requant_vec(&plan.requant, biased, m, s)
    }
}

impl ConvOut for i16 {
    const TYPE: ConvOutput = ConvOutput::I16;
    #[inline(always)]
    fn finish(plan: &Conv2dPlan<'_>, acc: i32, c: usize) -> i16 {
        plan.requant.apply_biased_i16(acc, plan.bias, c)
    }

    #[inline(always)]
    fn from_requantized(v: i32) -> i16 {
        v as i16
    }
}

/// Runs an i16-output convolution ([`Conv2dPlan::new_i16`]) on the fast path (or the reference
/// under `force-scalar`). Depthwise i16 plans run the reference loops.
pub fn eval_i16(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    output: &mut [i16],
    scratch: &mut [u8],
) -> Result<()> {
    if cfg!(feature = "force-scalar") || plan.is_depthwise() {
        reference::eval_generic(plan, input, output)
    } else {
        simd::eval_grouped_generic(plan, input, output, scratch)
    }
}

/// Runs the convolution on the fast path (or the reference under `force-scalar`).
pub fn eval(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    if cfg!(feature = "force-scalar") {
        reference::eval(plan, input, output)
    } else {
        simd::eval(plan, input, output, scratch)
    }
}

/// The input rows one output row of a conv reads (in segments of [`WINDOW_PIXELS`] output
/// pixels), as `x + 128` bytes with the horizontal
/// padding written out (`zp + 128`) and 64 bytes of slack: [`RowWindows::stride`] bytes per
/// kernel row. From them the AVX-512 broadcast tile and the AMX tile read every pixel's patch
/// dwords in place (pixel `ox`, kernel row `ky`: `kw·cin` contiguous bytes from
/// `ox·stride_w·cin`), instead of gathering a patch per pixel. That needs one group and no
/// horizontal dilation (`None` otherwise). Kernel rows that are not whole dwords (`kw·cin` not a multiple of 4) are
/// padded to them in the packed weights, so that no weight dword spans two rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct RowWindows {
    /// Bytes per kernel row's window: the columns one segment of [`WINDOW_PIXELS`] output
    /// pixels reads (at most `w + left + right`), times `cin`, plus 64.
    pub stride: usize,
}

pub(crate) fn row_windows(
    input: Shape4,
    filter: Shape4,
    params: &Conv2dParams,
) -> Option<RowWindows> {
    // Every conv with one group and no horizontal dilation, 1×1 included. A 1×1 conv's patches
    // do not overlap: its windows are the same bytes as its patches, and on the VNNI tile they
    // pay only by sparing the per-pixel gather (the shipped model's 48 → 6 head: 283 → 174 µs;
    // 1×1 256 → 256 at 128×128 the same either way, 5.8–6.2 against 5.7–6.3 ms). The AMX
    // tile reads its patches only from windows, so there they are what lets it run at all.
    if params.groups != 1 || params.dilation_w != 1 {
        return None;
    }
    let padded = input
        .w
        .checked_add(params.padding.left)?
        .checked_add(params.padding.right)?;
    // One segment of `WINDOW_PIXELS` output pixels reads `(S − 1)·stride_w + kw` columns.
    let span = (WINDOW_PIXELS - 1)
        .checked_mul(params.stride_w)?
        .checked_add(filter.w)?;
    let stride = padded.min(span).checked_mul(input.c)?.checked_add(64)?;
    Some(RowWindows { stride })
}

/// Bytes of packed weights the AVX-512 tiles hold on the stack (beside the epilogue tables);
/// larger packings take [`Conv2dPlan::packed_bytes`] of the caller's scratch, or run in passes.
pub const INLINE_PACKED_BYTES: usize = 128 * 1024;

/// [`Conv2dPlan::packed_bytes`]: the AVX-512 tiles' packing of `filter` (sixteen-channel
/// blocks of `⌈k/4⌉` dwords, or `kh·⌈kw·cin/4⌉` where kernel rows are padded to whole dwords:
/// the larger) and 64 bytes to reach a cache-line boundary, where that is more than
/// [`INLINE_PACKED_BYTES`] and there is one group; else 0. (`k` ≤ `MAX_ACCUMULATION_DEPTH`
/// and at most 2^24 output channels fit an arena, so no product here overflows in practice;
/// checked anyway, 0 on overflow.)
fn packed_weight_bytes(filter: Shape4, groups: usize) -> usize {
    let row = filter.w * filter.c;
    let k4 = (row * filter.h).div_ceil(4).max(filter.h * row.div_ceil(4));
    let bytes = filter
        .n
        .div_ceil(16)
        .checked_mul(k4)
        .and_then(|b| b.checked_mul(64));
    match bytes {
        Some(b) if groups == 1 && b > INLINE_PACKED_BYTES => b + 64,
        _ => 0,
    }
}

/// Output pixels per row-window segment: the windows cover this many pixels at a time, so
/// that with the packed weights they stay in L1 on wide rows (3×3 64→64 at 176 wide: whole-row
/// windows took 34 KiB next to 36 KiB of weights and gained nothing).
pub(crate) const WINDOW_PIXELS: usize = 32;
