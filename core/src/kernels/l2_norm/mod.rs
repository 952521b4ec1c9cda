//! int8 L2 normalization along one axis (cross-covariance attention normalizes q and k along
//! tokens): the tensor is `[outer, len, inner]` and every `(outer, inner)` column of `len`
//! values is divided by its Euclidean norm.
//!
//! Integers only: `a = x − zp`, `P = Σ a²` (≤ 65 025·len, i64), `inv = round(2^46 / √P)` from a
//! u128 integer square root, `y = clamp((a·inv·127 + 2^45) >> 46)` — output scale **1/127**,
//! zero point 0, so `y/127 ∈ [−1, 1]` is the normalized value and products of two normalized
//! vectors are cosines at scale 1/127². A zero column (`P = 0`, PyTorch's `max(‖x‖, ε)` branch)
//! outputs 0. Error: `inv` is within 2^−20 relative, so `y` is within 1 LSB of
//! `round(127·a/‖a‖)`.

pub mod reference;
pub mod simd;

use crate::error::{Error, Result};
use crate::tensor::{check_len, check_zero_point_i8};

/// Longest normalized axis (`65 025·len` stays far inside i64; `a·inv·127 < 2^61`).
pub const MAX_LEN: usize = 1 << 20;

/// A checked L2 normalization.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct L2NormPlan {
    /// Product of the axes before the normalized one.
    pub outer: usize,
    /// The normalized axis.
    pub len: usize,
    /// Product of the axes after it.
    pub inner: usize,
    /// Input zero point.
    pub input_zero_point: i32,
}

impl L2NormPlan {
    /// Checks the shape and zero point.
    pub fn new(outer: usize, len: usize, inner: usize, input_zero_point: i32) -> Result<Self> {
        if outer == 0 || len == 0 || inner == 0 {
            return Err(Error::ZeroDimension);
        }
        if len > MAX_LEN {
            return Err(Error::AccumulationTooDeep);
        }
        outer
            .checked_mul(len)
            .and_then(|v| v.checked_mul(inner))
            .filter(|&n| n <= i32::MAX as usize / 4)
            .ok_or(Error::SizeOverflow)?;
        check_zero_point_i8(input_zero_point)?;
        Ok(L2NormPlan {
            outer,
            len,
            inner,
            input_zero_point,
        })
    }

    /// Elements in and out.
    pub fn elements(&self) -> usize {
        self.outer * self.len * self.inner
    }

    /// `round(2^46 / √P)`, 0 for `P = 0`.
    #[inline]
    pub fn inverse_norm(p: i64) -> i64 {
        crate::fixed_math::inverse_sqrt_q46(p.max(0) as u64)
    }

    /// One output from its centered input and the column's `inv`.
    #[inline(always)]
    pub fn output(a: i32, inv: i64) -> i8 {
        ((a as i64 * inv * 127 + (1i64 << 45)) >> 46).clamp(-127, 127) as i8
    }
}

/// Runs the normalization (fast path, or the reference under `force-scalar`).
pub fn eval(plan: &L2NormPlan, input: &[i8], output: &mut [i8]) -> Result<()> {
    check_len(input.len(), plan.elements())?;
    check_len(output.len(), plan.elements())?;
    if cfg!(feature = "force-scalar") {
        reference::eval(plan, input, output)
    } else {
        simd::eval(plan, input, output)
    }
}
