//! int8 transposed 2-D convolution (TFLite `TRANSPOSE_CONV`, ONNX `ConvTranspose` with
//! `group = 1`): the X-Align fusers' deconvolution block.
//!
//! Output size: `out = (in − 1)·stride − pad_before − pad_after + dilation·(k − 1) + 1 +
//! output_padding` (ONNX's formula; TFLite passes the output shape, which is the same thing with
//! the bottom/right padding implied). Each output gathers
//! `acc[oy, ox, co] = bias[co] + Σ (x[iy, ix, ci] − zp_in) · w[co, ky, kx, ci]` over the taps with
//! `oy + pad_top − ky·dil = iy·stride` for an input row `iy` inside the input (same for x), which
//! is TFLite's scatter `out[iy·s − pad + ky] += …` read backwards; then per-channel requantization
//! as in conv. Weights OHWI `[out, kh, kw, in]` (TFLite's layout; ONNX's `[in, out, kh, kw]`
//! transposes to it).
//!
//! Overflow: at most `kh·kw·in` products reach one output, capped at
//! [`MAX_ACCUMULATION_DEPTH`](super::MAX_ACCUMULATION_DEPTH).

pub mod reference;
pub mod simd;

use super::simd_util::scratch_bytes_for;
use super::MAX_ACCUMULATION_DEPTH;
use crate::error::{Error, Result};
use crate::tensor::{check_len, check_zero_point_i8, Padding, Requant, Shape4};

/// Geometry of a transposed convolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TransposeConvParams {
    /// Vertical stride.
    pub stride_h: usize,
    /// Horizontal stride.
    pub stride_w: usize,
    /// Vertical dilation.
    pub dilation_h: usize,
    /// Horizontal dilation.
    pub dilation_w: usize,
    /// Padding removed from the full output.
    pub padding: Padding,
    /// Extra rows at the bottom of the output.
    pub output_padding_h: usize,
    /// Extra columns at the right of the output.
    pub output_padding_w: usize,
}

impl Default for TransposeConvParams {
    fn default() -> Self {
        TransposeConvParams {
            stride_h: 1,
            stride_w: 1,
            dilation_h: 1,
            dilation_w: 1,
            padding: Padding::default(),
            output_padding_h: 0,
            output_padding_w: 0,
        }
    }
}

fn output_size(
    input: usize,
    kernel: usize,
    stride: usize,
    dilation: usize,
    pad_before: usize,
    pad_after: usize,
    output_padding: usize,
) -> Result<usize> {
    if stride == 0 || dilation == 0 || kernel == 0 {
        return Err(Error::InvalidStride);
    }
    if output_padding >= stride.max(dilation) {
        return Err(Error::InvalidPadding);
    }
    let lim = i32::MAX as i64 / 2;
    let full = (input as i64 - 1) * stride as i64
        + dilation as i64 * (kernel as i64 - 1)
        + 1
        + output_padding as i64;
    let pads = pad_before as i64 + pad_after as i64;
    if input as i64 > lim || full > lim || pads > lim {
        return Err(Error::SizeOverflow);
    }
    let out = full - pads;
    if out <= 0 {
        return Err(Error::InvalidPadding);
    }
    Ok(out as usize)
}

/// A checked transposed convolution.
#[derive(Debug, Clone, Copy)]
pub struct TransposeConvPlan<'a> {
    /// Input shape (NHWC).
    pub input: Shape4,
    /// Filter shape (OHWI).
    pub filter: Shape4,
    /// Output shape (NHWC).
    pub output: Shape4,
    /// Geometry.
    pub params: TransposeConvParams,
    /// Input zero point.
    pub input_zero_point: i32,
    /// Weights, OHWI.
    pub weights: &'a [i8],
    /// Optional bias.
    pub bias: Option<&'a [i32]>,
    /// Requantization.
    pub requant: Requant<'a>,
    /// Scratch bytes `eval` needs.
    pub scratch_bytes: usize,
}

impl<'a> TransposeConvPlan<'a> {
    /// Checks shapes and quantization once.
    pub fn new(
        params: TransposeConvParams,
        input: Shape4,
        input_zero_point: i32,
        filter: Shape4,
        weights: &'a [i8],
        bias: Option<&'a [i32]>,
        requant: Requant<'a>,
    ) -> Result<Self> {
        input.elements()?;
        check_len(weights.len(), filter.elements()?)?;
        check_zero_point_i8(input_zero_point)?;
        if filter.c != input.c {
            return Err(Error::ShapeMismatch);
        }
        let p = params.padding;
        let oh = output_size(
            input.h,
            filter.h,
            params.stride_h,
            params.dilation_h,
            p.top,
            p.bottom,
            params.output_padding_h,
        )?;
        let ow = output_size(
            input.w,
            filter.w,
            params.stride_w,
            params.dilation_w,
            p.left,
            p.right,
            params.output_padding_w,
        )?;
        let output = Shape4::new(input.n, oh, ow, filter.n);
        output.elements()?;
        if filter.h * filter.w * filter.c > MAX_ACCUMULATION_DEPTH {
            return Err(Error::AccumulationTooDeep);
        }
        if let Some(b) = bias {
            check_len(b.len(), filter.n)?;
        }
        requant.validate(filter.n)?;
        let (patch, acc) = simd::scratch_elems(filter.c, filter.n);
        let scratch_bytes = scratch_bytes_for::<i16>(patch) + scratch_bytes_for::<i32>(acc);
        Ok(TransposeConvPlan {
            input,
            filter,
            output,
            params,
            input_zero_point,
            weights,
            bias,
            requant,
            scratch_bytes,
        })
    }

    /// Input coordinate feeding output coordinate `o` through kernel tap `k`, if any.
    #[inline]
    pub(crate) fn source(
        o: usize,
        k: usize,
        pad: usize,
        stride: usize,
        dilation: usize,
        size: usize,
    ) -> Option<usize> {
        let t = o as isize + pad as isize - (k * dilation) as isize;
        // Plans have stride ≥ 1; `max(1)` lets the optimizer drop the division-by-zero panic.
        let stride = stride.max(1) as isize;
        if t < 0 || t % stride != 0 {
            return None;
        }
        let i = (t / stride) as usize;
        (i < size).then_some(i)
    }

    /// Multiply-accumulates per inference (counting only taps that land in the output).
    pub fn macs(&self) -> u64 {
        let i = self.input;
        (i.n * i.h * i.w * i.c) as u64 * (self.filter.n * self.filter.h * self.filter.w) as u64
    }

    pub(crate) fn check_io(&self, input: &[i8], output: &[i8]) -> Result<()> {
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

/// Runs the transposed convolution (fast path, or reference under `force-scalar`).
pub fn eval(
    plan: &TransposeConvPlan<'_>,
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
