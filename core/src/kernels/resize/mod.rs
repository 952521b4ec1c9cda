//! int8 resize, nearest and bilinear, with TFLite's integer semantics (`RESIZE_NEAREST_NEIGHBOR`,
//! `RESIZE_BILINEAR` → `reference_ops::ResizeBilinearInteger`). Input and output share
//! quantization, so the kernel interpolates raw int8 values.
//!
//! Bilinear: the scale is `round(2^10 · in / out)` (`(in − 1)/(out − 1)` with align-corners), the
//! source coordinate `y·scale` (plus `scale/2 − 2^9` with half-pixel centers) in 1/1024 pixel,
//! corners `y0 = max(⌊src / 1024⌋, 0)` (C truncation), `y1 = min(⌈src / 1024⌉, in − 1)`; the four
//! products in 1/2^20 are summed and rounded half away from zero (half up with
//! `single-rounding`).
//!
//! TFLite sums the four products in i64. We keep i32 by one change that leaves every sum the
//! same integer: where both corners of an axis are one pixel (`y0 = y1`: the borders, and the
//! edge clamped to `in − 1`) the source coordinate is pinned to that pixel, so its fraction is
//! 0; the split of a weight between two equal values does not change the sum. Without the pin
//! the fraction at a clamped edge is unbounded for hostile scales (64 → 131071 columns: the
//! scale rounds to 1/1024, the fraction reaches 66558 and one product 8.7·10⁹). With it every
//! fraction is in [0, 1024), every weight in [0, 1024] and `|sum| ≤ 128 · 2^20 = 2^27`.
//!
//! Nearest: TFLite's `GetNearestNeighbor`, evaluated in f32 exactly as TFLite does (index
//! arithmetic only; no value passes through float).
//!
//! ONNX `Resize` maps onto it: `asymmetric` = neither flag (with `nearest_mode = floor`),
//! `half_pixel` = half-pixel centers, `align_corners` = align-corners; `pytorch_half_pixel`
//! equals `half_pixel` whenever the output size exceeds 1.

pub mod reference;
pub mod simd;

use crate::error::{Error, Result};
use crate::tensor::{check_len, Shape4};

/// Interpolation method.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResizeMethod {
    /// Nearest neighbour.
    Nearest,
    /// Bilinear.
    Bilinear,
}

/// A checked resize.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ResizePlan {
    /// Input shape.
    pub input: Shape4,
    /// Output shape (same batch and channels).
    pub output: Shape4,
    /// Method.
    pub method: ResizeMethod,
    /// Corner pixels of input and output align.
    pub align_corners: bool,
    /// Pixel centres at +0.5.
    pub half_pixel_centers: bool,
    scale_h10: i32,
    scale_w10: i32,
}

/// One output coordinate's bilinear source: lower and upper index and the 1/1024 position.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Lerp {
    pub lo: usize,
    pub hi: usize,
    pub pos: i32,
}

impl ResizePlan {
    /// Checks sizes and flags (TFLite rejects align-corners together with half-pixel centers).
    pub fn new(
        input: Shape4,
        out_h: usize,
        out_w: usize,
        method: ResizeMethod,
        align_corners: bool,
        half_pixel_centers: bool,
    ) -> Result<Self> {
        input.elements()?;
        let output = Shape4::new(input.n, out_h, out_w, input.c);
        output.elements()?;
        if align_corners && half_pixel_centers {
            return Err(Error::InvalidPadding);
        }
        // Keep 1024 · size (and y · scale) inside i32.
        let lim = 1 << 20;
        if input.h > lim || input.w > lim || out_h > lim || out_w > lim {
            return Err(Error::SizeOverflow);
        }
        let scale = |i: usize, o: usize| -> i32 {
            let (i, o) = (i as i64, o as i64);
            if align_corners && o > 1 {
                (((1 << 10) * (i - 1) + (o - 1) / 2) / (o - 1)) as i32
            } else {
                (((1 << 10) * i + o / 2) / o) as i32
            }
        };
        Ok(ResizePlan {
            input,
            output,
            method,
            align_corners,
            half_pixel_centers,
            scale_h10: scale(input.h, out_h),
            scale_w10: scale(input.w, out_w),
        })
    }

    /// TFLite's `ComputeInterpolationValuesInteger`.
    #[inline]
    pub(crate) fn lerp(&self, value: usize, scale_10: i32, size: usize) -> Lerp {
        let v = value as i64 * scale_10 as i64;
        let pos = if self.half_pixel_centers {
            v + (scale_10 / 2) as i64 - (1 << 9)
        } else {
            v
        };
        let lo = ((pos / 1024).max(0) as usize).min(size - 1); // truncating, like C
        let hi = ((pos + 1023) / 1024).min(size as i64 - 1).max(0) as usize;
        // Equal corners: the fraction is pinned to 0 (module docs: exact, and no i32 overflow).
        let pos = if lo == hi { 1024 * lo as i64 } else { pos };
        Lerp {
            lo,
            hi,
            pos: pos as i32,
        }
    }

    pub(crate) fn lerp_y(&self, y: usize) -> Lerp {
        self.lerp(y, self.scale_h10, self.input.h)
    }

    pub(crate) fn lerp_x(&self, x: usize) -> Lerp {
        self.lerp(x, self.scale_w10, self.input.w)
    }

    /// TFLite's `GetNearestNeighbor` (in f32, as TFLite computes it).
    #[inline]
    pub(crate) fn nearest(&self, value: usize, in_size: usize, out_size: usize) -> usize {
        let scale = if self.align_corners && out_size > 1 {
            (in_size - 1) as f32 / (out_size - 1) as f32
        } else {
            in_size as f32 / out_size as f32
        };
        let offset = if self.half_pixel_centers { 0.5f32 } else { 0.0 };
        let v = (value as f32 + offset) * scale;
        let idx = if self.align_corners {
            libm::roundf(v)
        } else {
            libm::floorf(v)
        };
        // Saturating float→int cast, then the same min/max TFLite applies.
        (idx as i64).min(in_size as i64 - 1).max(0) as usize
    }

    /// The interpolated value of one channel (TFLite's formula in i32, which it fits).
    #[inline]
    pub(crate) fn bilinear_value(v00: i8, v10: i8, v01: i8, v11: i8, ly: Lerp, lx: Lerp) -> i8 {
        let dy = ly.pos - (1 << 10) * ly.lo as i32;
        let dx = lx.pos - (1 << 10) * lx.lo as i32;
        let sum = v00 as i32 * ((1 << 10) - dy) * ((1 << 10) - dx)
            + v10 as i32 * dy * ((1 << 10) - dx)
            + v01 as i32 * ((1 << 10) - dy) * dx
            + v11 as i32 * dy * dx;
        round_20(sum)
    }

    pub(crate) fn check_io(&self, input: &[i8], output: &[i8]) -> Result<()> {
        let n = |s: Shape4| s.n * s.h * s.w * s.c;
        check_len(input.len(), n(self.input))?;
        check_len(output.len(), n(self.output))
    }
}

/// Rounds a value in 1/2^20 to an integer as TFLite does, clamped to int8 (never reached).
#[inline]
pub(crate) fn round_20(sum: i32) -> i8 {
    let r = if cfg!(feature = "single-rounding") {
        (sum + (1 << 19)) >> 20
    } else {
        let round = if sum > 0 { 1 << 19 } else { -(1 << 19) };
        (sum + round) / (1 << 20)
    };
    r.clamp(-128, 127) as i8
}

/// Runs the resize (fast path, or reference under `force-scalar`).
pub fn eval(plan: &ResizePlan, input: &[i8], output: &mut [i8]) -> Result<()> {
    if cfg!(feature = "force-scalar") {
        reference::eval(plan, input, output)
    } else {
        simd::eval(plan, input, output)
    }
}
