//! int8 max and average pooling (TFLite `MAX_POOL_2D` / `AVERAGE_POOL_2D`): input and output
//! share quantization; the window counts only taps inside the input.
//!
//! Average: `acc = Σ x` over the in-bounds taps, `out = clamp(round_half_away(acc / count))`
//! computed as TFLite does: `(acc ± count/2) / count` with truncating division.
//! Max: the largest in-bounds value, clamped. Plans reject padding of a whole window
//! (`pad ≥ filter`), which is the only way a window could see no input (TFLite fails at eval
//! there). Overflow: `count · 128 ≤ 2^31` for any window whose element count fits (checked).

pub mod reference;
pub mod simd;

use crate::error::{Error, Result};
use crate::tensor::{check_activation_range, check_len, conv_output_size, Padding, Shape4};

/// Max or average.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoolKind {
    /// Maximum over the window.
    Max,
    /// Rounded mean over the in-bounds taps.
    Average,
}

/// Geometry of a pooling window.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PoolParams {
    /// Max or average.
    pub kind: PoolKind,
    /// Window height.
    pub filter_h: usize,
    /// Window width.
    pub filter_w: usize,
    /// Vertical stride.
    pub stride_h: usize,
    /// Horizontal stride.
    pub stride_w: usize,
    /// Explicit padding.
    pub padding: Padding,
}

/// A checked pooling op.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PoolPlan {
    /// Input shape.
    pub input: Shape4,
    /// Output shape.
    pub output: Shape4,
    /// Geometry.
    pub params: PoolParams,
    /// Lower clamp.
    pub act_min: i32,
    /// Upper clamp.
    pub act_max: i32,
}

impl PoolPlan {
    /// Checks the geometry and the clamp.
    pub fn new(params: PoolParams, input: Shape4, act_min: i32, act_max: i32) -> Result<Self> {
        input.elements()?;
        check_activation_range(act_min, act_max)?;
        let p = params.padding;
        let oh = conv_output_size(
            input.h,
            p.top,
            p.bottom,
            params.filter_h,
            params.stride_h,
            1,
        )?;
        let ow = conv_output_size(
            input.w,
            p.left,
            p.right,
            params.filter_w,
            params.stride_w,
            1,
        )?;
        if p.top >= params.filter_h
            || p.bottom >= params.filter_h
            || p.left >= params.filter_w
            || p.right >= params.filter_w
        {
            return Err(Error::InvalidPadding);
        }
        if params
            .filter_h
            .checked_mul(params.filter_w)
            .is_none_or(|n| n > (1 << 24))
        {
            return Err(Error::AccumulationTooDeep);
        }
        let output = Shape4::new(input.n, oh, ow, input.c);
        output.elements()?;
        Ok(PoolPlan {
            input,
            output,
            params,
            act_min,
            act_max,
        })
    }

    /// In-bounds window `[y0, y1) × [x0, x1)` of output pixel (oy, ox), in input coordinates.
    #[inline]
    pub(crate) fn window(&self, oy: usize, ox: usize) -> (usize, usize, usize, usize) {
        let p = self.params;
        let oy0 = (oy * p.stride_h) as isize - p.padding.top as isize;
        let ox0 = (ox * p.stride_w) as isize - p.padding.left as isize;
        let y0 = oy0.max(0) as usize;
        let x0 = ox0.max(0) as usize;
        let y1 = ((oy0 + p.filter_h as isize).min(self.input.h as isize)) as usize;
        let x1 = ((ox0 + p.filter_w as isize).min(self.input.w as isize)) as usize;
        (y0, y1, x0, x1)
    }

    /// TFLite's rounded average.
    #[inline]
    pub(crate) fn average(&self, acc: i32, count: i32) -> i8 {
        // TFLite's rounding division; `checked_div` (windows are never empty, and |acc| is at
        // most 128·count) keeps a division panic out of the build.
        let half = count / 2;
        let avg = if acc > 0 { acc + half } else { acc - half };
        let avg = avg.checked_div(count).unwrap_or(0);
        avg.max(self.act_min).min(self.act_max) as i8
    }

    pub(crate) fn check_io(&self, input: &[i8], output: &[i8]) -> Result<()> {
        let n = |s: Shape4| s.n * s.h * s.w * s.c;
        check_len(input.len(), n(self.input))?;
        check_len(output.len(), n(self.output))
    }
}

/// Runs the pooling op (fast path, or reference under `force-scalar`).
pub fn eval(plan: &PoolPlan, input: &[i8], output: &mut [i8]) -> Result<()> {
    if cfg!(feature = "force-scalar") {
        reference::eval(plan, input, output)
    } else {
        simd::eval(plan, input, output)
    }
}
