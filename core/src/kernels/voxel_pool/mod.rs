//! int8 LSS voxel pooling ("BEV pooling"): camera depth probabilities × context features summed
//! into BEV cells over a precomputed interval table ([`geometry`]), with no frustum feature
//! tensor (BEVPoolv2's point) and each output written once (BEVFusion's interval reduction).
//!
//! Inputs: depth probabilities **u8** `[cameras, fH, fW, D]` (scale `s_d`, zero point `z_d`,
//! normally 0: the depth softmax's output; TFLite's int8 softmax output `q` is `q + 128` here),
//! context int8 `[cameras, fH, fW, C]` (`s_c`, `z_c`). Output int8 `[nx, ny, nz·C]`, channel
//! `iz·C + c` (see [`geometry`] for the layout), `s_o`, `z_o`.
//!
//! Arithmetic (the specification, [`reference::eval`]): for the cell of interval `I`,
//! `acc[c] = Σ_{e ∈ I} (d_e − z_d)·(x_{pixel(e), c} − z_c)` exactly (as i64), saturated to i32,
//! then `out = clamp(z_o + MultiplyByQuantizedMultiplier(acc, M), −128, 127)` with
//! `M = s_d·s_c / s_o` quantized as TFLite's `QuantizeMultiplier`; a cell no point reaches is
//! `z_o` (real 0).
//!
//! Overflow: one product is at most `255·255 = 65 025` in magnitude, so a cell of up to
//! [`MAX_I32_INTERVAL`] = 33 025 points sums exactly in i32 (the fast path's accumulator). Longer
//! intervals (a degenerate calibration that funnels many rays into one cell) are summed in i64
//! and saturated; the plan then requires `M ≥ 2^-23`, so that any sum beyond i32 already
//! requantizes to −128 or 127 and the saturation changes nothing. With the nuScenes setup the
//! fullest cell holds a few hundred points.

#[cfg(all(target_arch = "x86_64", target_feature = "avx2", not(vnni512)))]
#[allow(unsafe_code)]
mod avx2;
pub mod geometry;
pub mod reference;
pub mod simd;
#[cfg(vnni512)]
#[allow(unsafe_code)]
mod vnni;

use super::simd_util::scratch_bytes_for;
use crate::error::{Error, Result};
use crate::fixed::{quantize_multiplier, QuantizedMultiplier};
use crate::tensor::{check_len, check_scale, QuantParams};
use geometry::{GeometryTable, TableShape};

/// Longest interval whose sum is exact in i32: `33 025 · 65 025 < 2^31`.
pub const MAX_I32_INTERVAL: usize = (i32::MAX as usize) / (255 * 255);

/// Smallest real multiplier accepted when some interval is longer than [`MAX_I32_INTERVAL`].
pub const MIN_MULTIPLIER_FOR_LONG_INTERVALS: f64 = 1.0 / (1u64 << 23) as f64;

/// Quantization of the u8 depth probabilities: `p = scale·(q − zero_point)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthQuant {
    /// Real value of one step (1/256 for a softmax output).
    pub scale: f32,
    /// 0..=255 (0 for a softmax output).
    pub zero_point: i32,
}

/// What the pooling computes on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VoxelPoolParams {
    /// Context channels `C`.
    pub channels: usize,
    /// Depth probabilities.
    pub depth: DepthQuant,
    /// Context features.
    pub context: QuantParams,
    /// Pooled BEV output.
    pub output: QuantParams,
}

/// A checked voxel pooling over tables of one shape.
#[derive(Debug, Clone, Copy)]
pub struct VoxelPoolPlan {
    /// Parameters as given.
    pub params: VoxelPoolParams,
    /// The table shape the plan accepts.
    pub shape: TableShape,
    /// Cells per z level times levels (`nx·ny·nz`), as the table's.
    pub cells: usize,
    /// Longest interval accepted at eval (the planning table's).
    pub max_interval: usize,
    /// `M = s_d·s_c/s_o`.
    pub multiplier: QuantizedMultiplier,
    /// Scratch bytes the fast path needs: the gathered (row, weight) list of one cell, and i64
    /// sums for long cells.
    pub scratch_bytes: usize,
}

impl VoxelPoolPlan {
    /// Plans pooling for tables shaped like `table` with intervals no longer than its longest.
    pub fn new(params: VoxelPoolParams, table: &GeometryTable<'_>) -> Result<Self> {
        if params.channels == 0 {
            return Err(Error::ZeroDimension);
        }
        check_scale(params.depth.scale)?;
        if !(0..=255).contains(&params.depth.zero_point) {
            return Err(Error::InvalidZeroPoint);
        }
        QuantParams::new(params.context.scale, params.context.zero_point)?;
        QuantParams::new(params.output.scale, params.output.zero_point)?;
        let shape = table.shape();
        let out_len = shape
            .cells
            .checked_mul(params.channels)
            .ok_or(Error::SizeOverflow)?;
        let ctx_len = shape
            .pixels
            .checked_mul(params.channels)
            .ok_or(Error::SizeOverflow)?;
        shape
            .pixels
            .checked_mul(shape.depth_bins)
            .ok_or(Error::SizeOverflow)?;
        if out_len > i32::MAX as usize || ctx_len > i32::MAX as usize {
            return Err(Error::SizeOverflow);
        }
        let real =
            params.depth.scale as f64 * params.context.scale as f64 / params.output.scale as f64;
        let multiplier = quantize_multiplier(real)?;
        if table.max_interval() > MAX_I32_INTERVAL && real < MIN_MULTIPLIER_FOR_LONG_INTERVALS {
            return Err(Error::AccumulationTooDeep);
        }
        // Fast path: the gathered (row, weight) list of one cell, and i64 sums for long cells.
        let list = table.max_interval().min(MAX_I32_INTERVAL);
        let scratch_bytes = scratch_bytes_for::<u32>(list)
            + scratch_bytes_for::<i16>(list)
            + scratch_bytes_for::<i64>(params.channels);
        Ok(VoxelPoolPlan {
            params,
            shape,
            cells: shape.cells,
            max_interval: table.max_interval(),
            multiplier,
            scratch_bytes,
        })
    }

    /// Output elements `cells·C`.
    pub fn output_len(&self) -> usize {
        self.cells * self.params.channels
    }

    /// Multiply-accumulates of one pooling over `table` (`kept points · C`).
    pub fn macs(&self, table: &GeometryTable<'_>) -> u64 {
        table.entries().len() as u64 * self.params.channels as u64
    }

    pub(crate) fn check_io(
        &self,
        table: &GeometryTable<'_>,
        depth: &[u8],
        context: &[i8],
        output: &[i8],
    ) -> Result<()> {
        if table.shape() != self.shape || table.max_interval() > self.max_interval {
            return Err(Error::ShapeMismatch);
        }
        check_len(depth.len(), self.shape.pixels * self.shape.depth_bins)?;
        check_len(context.len(), self.shape.pixels * self.params.channels)?;
        check_len(output.len(), self.output_len())
    }

    /// The one requantization of a cell sum (i64 sums saturate to i32 first).
    #[inline]
    pub(crate) fn requantize(&self, acc: i64) -> i8 {
        let acc = acc.clamp(i32::MIN as i64, i32::MAX as i64) as i32;
        crate::fixed::requantize(
            acc,
            self.multiplier.multiplier,
            self.multiplier.shift,
            self.params.output.zero_point,
            -128,
            127,
        ) as i8
    }
}

/// Pools `depth × context` into the BEV `output` (every element written).
pub fn eval(
    plan: &VoxelPoolPlan,
    table: &GeometryTable<'_>,
    depth: &[u8],
    context: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    if cfg!(feature = "force-scalar") {
        reference::eval(plan, table, depth, context, output)
    } else {
        simd::eval(plan, table, depth, context, output, scratch)
    }
}
