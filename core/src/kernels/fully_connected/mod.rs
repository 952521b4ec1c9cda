//! int8 fully connected and batched matmul (TFLite `FULLY_CONNECTED` / `BATCH_MATMUL`).
//!
//! `acc[b, u] = bias[u] + Σ_d (x[b, d] − zp_x) · (w[u, d] − zp_w)`, then
//! `out = clamp(zp_out + M[u]·acc, act_min, act_max)` with per-tensor (one entry) or per-channel
//! (one per unit) multipliers. Weights are rows `[units, depth]` (TFLite's layout); `zp_w` is 0 for
//! the symmetric weights the compiler produces and non-zero for the right-hand side of an
//! activation × activation matmul.
//!
//! Overflow: `|x − zp_x| ≤ 255` and `|w − zp_w| ≤ 255` bound one product by 65 025; the depth is
//! capped at [`MAX_ACCUMULATION_DEPTH`](super::MAX_ACCUMULATION_DEPTH) when `zp_w == 0` (products
//! ≤ 32 640) and at [`MAX_DEPTH_ASYMMETRIC`] otherwise (33 025 · 65 025 < 2^31).

pub mod reference;
pub mod simd;

use super::simd_util::scratch_bytes_for;
use super::MAX_ACCUMULATION_DEPTH;
use crate::error::{Error, Result};
use crate::tensor::{check_len, check_zero_point_i8, Requant};

/// Deepest accumulation when both operands carry a zero point.
pub const MAX_DEPTH_ASYMMETRIC: usize = 33_025;

/// The shape of one (batched) product: `batches` independent `[rows, depth] × [units, depth]ᵀ`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MatMulShape {
    /// Independent products (1 for a fully connected layer).
    pub batches: usize,
    /// Left-hand rows per batch (the FC batch).
    pub rows: usize,
    /// Shared inner dimension.
    pub depth: usize,
    /// Right-hand rows per batch (output units / columns).
    pub units: usize,
}

impl MatMulShape {
    fn check(&self) -> Result<()> {
        if self.batches == 0 || self.rows == 0 || self.depth == 0 || self.units == 0 {
            return Err(Error::ZeroDimension);
        }
        let lim = i32::MAX as usize / 4;
        for e in [self.lhs_len(), self.rhs_len(), self.out_len()] {
            if e.is_none_or(|e| e > lim) {
                return Err(Error::SizeOverflow);
            }
        }
        Ok(())
    }
    fn lhs_len(&self) -> Option<usize> {
        self.batches.checked_mul(self.rows)?.checked_mul(self.depth)
    }
    fn rhs_len(&self) -> Option<usize> {
        self.batches
            .checked_mul(self.units)?
            .checked_mul(self.depth)
    }
    fn out_len(&self) -> Option<usize> {
        self.batches.checked_mul(self.rows)?.checked_mul(self.units)
    }
}

/// A checked (batched) matmul. For a fully connected layer the right-hand side is the constant
/// weight matrix, bound here; for an activation × activation product pass it to [`eval_matmul`].
#[derive(Debug, Clone, Copy)]
pub struct MatMulPlan<'a> {
    /// Shape.
    pub shape: MatMulShape,
    /// Left-hand zero point.
    pub lhs_zero_point: i32,
    /// Right-hand zero point (0 for symmetric weights).
    pub rhs_zero_point: i32,
    /// Constant right-hand side `[batches, units, depth]` (FC weights), if bound.
    pub weights: Option<&'a [i8]>,
    /// Optional bias per unit.
    pub bias: Option<&'a [i32]>,
    /// Requantization, per tensor or per unit.
    pub requant: Requant<'a>,
    /// Scratch bytes `eval` needs.
    pub scratch_bytes: usize,
}

impl<'a> MatMulPlan<'a> {
    /// Plans a fully connected layer: `input [rows, depth]`, `weights [units, depth]`.
    #[allow(clippy::too_many_arguments)] // mirrors TFLite's FullyConnectedParams one to one
    pub fn fully_connected(
        rows: usize,
        depth: usize,
        units: usize,
        input_zero_point: i32,
        weights: &'a [i8],
        weight_zero_point: i32,
        bias: Option<&'a [i32]>,
        requant: Requant<'a>,
    ) -> Result<Self> {
        let shape = MatMulShape {
            batches: 1,
            rows,
            depth,
            units,
        };
        let plan = Self::matmul(shape, input_zero_point, weight_zero_point, bias, requant)?;
        check_len(weights.len(), units * depth)?;
        Ok(MatMulPlan {
            weights: Some(weights),
            ..plan
        })
    }

    /// Plans a batched activation × activation matmul; the right-hand side comes at eval.
    pub fn matmul(
        shape: MatMulShape,
        lhs_zero_point: i32,
        rhs_zero_point: i32,
        bias: Option<&'a [i32]>,
        requant: Requant<'a>,
    ) -> Result<Self> {
        shape.check()?;
        check_zero_point_i8(lhs_zero_point)?;
        check_zero_point_i8(rhs_zero_point)?;
        let max_depth = if rhs_zero_point == 0 {
            MAX_ACCUMULATION_DEPTH
        } else {
            MAX_DEPTH_ASYMMETRIC
        };
        if shape.depth > max_depth {
            return Err(Error::AccumulationTooDeep);
        }
        if let Some(b) = bias {
            check_len(b.len(), shape.units)?;
        }
        requant.validate(shape.units)?;
        let scratch_bytes = scratch_bytes_for::<i16>(shape.depth.div_ceil(16) * 16);
        Ok(MatMulPlan {
            shape,
            lhs_zero_point,
            rhs_zero_point,
            weights: None,
            bias,
            requant,
            scratch_bytes,
        })
    }

    /// Multiply-accumulates per call.
    pub fn macs(&self) -> u64 {
        let s = self.shape;
        (s.batches * s.rows * s.units) as u64 * s.depth as u64
    }

    pub(crate) fn check_io(&self, lhs: &[i8], rhs: &[i8], out: &[i8]) -> Result<()> {
        let s = self.shape;
        check_len(lhs.len(), s.batches * s.rows * s.depth)?;
        check_len(rhs.len(), s.batches * s.units * s.depth)?;
        check_len(out.len(), s.batches * s.rows * s.units)
    }

    /// Scratch bytes at which [`eval`] also takes the 1×1-convolution route of VNNI and AVX2
    /// builds (`simd::eval_fc`; a few hundred bytes): at least [`MatMulPlan::scratch_bytes`].
    /// The route is opportunistic — `scratch_bytes` stays the contract, so plans embedded in
    /// other ops and arenas sized before the route existed keep working — and bit-identical.
    pub fn fast_scratch_bytes(&self) -> usize {
        simd::as_conv(self)
            .map_or(0, |c| c.scratch_bytes)
            .max(self.scratch_bytes)
    }

    pub(crate) fn bound_weights(&self) -> Result<&'a [i8]> {
        self.weights.ok_or(Error::ShapeMismatch)
    }
}

/// Runs a fully connected layer planned with [`MatMulPlan::fully_connected`].
pub fn eval(
    plan: &MatMulPlan<'_>,
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    let w = plan.bound_weights()?;
    if cfg!(feature = "force-scalar") {
        return reference::eval_matmul(plan, input, w, output);
    }
    simd::eval_fc(plan, input, w, output, scratch)
}

/// Runs a batched matmul with the right-hand side given as `[batches, units, depth]` rows.
pub fn eval_matmul(
    plan: &MatMulPlan<'_>,
    lhs: &[i8],
    rhs: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    if cfg!(feature = "force-scalar") {
        reference::eval_matmul(plan, lhs, rhs, output)
    } else {
        simd::eval_matmul(plan, lhs, rhs, output, scratch)
    }
}
