//! int8 add and mul of two tensors with 4-D broadcasting (each dim equal, or 1 on one side), with
//! TFLite's int8 requantization rules (`reference_integer_ops::Add` / `Mul`).
//!
//! Add: `x_i' = MBQM((x_i − zp_i) · 2^left_shift, M_i)` for both inputs (`left_shift = 20`,
//! `M_i = s_i / (2·max(s_1, s_2))`), `out = clamp(zp_o + MBQM(x_1' + x_2', M_o))` with
//! `M_o = 2·max(s_1, s_2) / (2^20 · s_o)`. Mul: `out = clamp(zp_o + MBQM((x_1 − zp_1)(x_2 − zp_2),
//! s_1·s_2 / s_o))`. Overflow: `255 · 2^20 < 2^28`, and the two rescaled addends are each below
//! `2^28` in magnitude, so no intermediate overflows; a product is at most 65 025 before the
//! multiplier's left shift, which wraps as TFLite's int32 `x * (1 << shift)` does.

pub mod reference;
pub mod simd;

/// Sixteen-lane add and mul (module docs there); double rounding only, as `avx512_util`'s `mbqm`.
#[cfg(avx512_elementwise)]
#[allow(unsafe_code)]
mod avx512;

use crate::error::{Error, Result};
use crate::fixed::{
    quantize_multiplier, quantize_multiplier_smaller_than_one, validate_multiplier,
};
use crate::tensor::{check_activation_range, check_len, check_scale, check_zero_point_i8, Shape4};

/// TFLite's int8 add parameters (`ArithmeticParams` for add).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AddParams {
    /// `−zp_1`.
    pub input1_offset: i32,
    /// `−zp_2`.
    pub input2_offset: i32,
    /// Pre-shift of both inputs (20 for int8).
    pub left_shift: i32,
    /// Input 1 rescale.
    pub input1_multiplier: i32,
    /// Input 1 shift (≤ 0).
    pub input1_shift: i32,
    /// Input 2 rescale.
    pub input2_multiplier: i32,
    /// Input 2 shift (≤ 0).
    pub input2_shift: i32,
    /// Output rescale.
    pub output_multiplier: i32,
    /// Output shift.
    pub output_shift: i32,
    /// `zp_o`.
    pub output_offset: i32,
}

impl AddParams {
    /// Derives the parameters from scales and zero points, as TFLite's `Prepare` does.
    pub fn from_scales(s1: f32, zp1: i32, s2: f32, zp2: i32, so: f32, zpo: i32) -> Result<Self> {
        for s in [s1, s2, so] {
            check_scale(s)?;
        }
        let left_shift = 20;
        let twice_max = 2.0 * (s1.max(s2) as f64);
        let m1 = quantize_multiplier_smaller_than_one(s1 as f64 / twice_max)?;
        let m2 = quantize_multiplier_smaller_than_one(s2 as f64 / twice_max)?;
        let mo = quantize_multiplier_smaller_than_one(
            twice_max / ((1 << left_shift) as f64 * so as f64),
        )?;
        Ok(AddParams {
            input1_offset: -zp1,
            input2_offset: -zp2,
            left_shift,
            input1_multiplier: m1.multiplier,
            input1_shift: m1.shift,
            input2_multiplier: m2.multiplier,
            input2_shift: m2.shift,
            output_multiplier: mo.multiplier,
            output_shift: mo.shift,
            output_offset: zpo,
        })
    }
}

/// TFLite's int8 mul parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MulParams {
    /// `−zp_1`.
    pub input1_offset: i32,
    /// `−zp_2`.
    pub input2_offset: i32,
    /// Output rescale.
    pub output_multiplier: i32,
    /// Output shift.
    pub output_shift: i32,
    /// `zp_o`.
    pub output_offset: i32,
}

impl MulParams {
    /// Derives the parameters from scales and zero points, as TFLite's `Prepare` does.
    pub fn from_scales(s1: f32, zp1: i32, s2: f32, zp2: i32, so: f32, zpo: i32) -> Result<Self> {
        for s in [s1, s2, so] {
            check_scale(s)?;
        }
        let m = quantize_multiplier(s1 as f64 * s2 as f64 / so as f64)?;
        Ok(MulParams {
            input1_offset: -zp1,
            input2_offset: -zp2,
            output_multiplier: m.multiplier,
            output_shift: m.shift,
            output_offset: zpo,
        })
    }
}

/// Which binary op.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BinaryOp {
    /// Addition.
    Add(AddParams),
    /// Multiplication.
    Mul(MulParams),
}

/// A checked binary op with broadcasting.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BinaryPlan {
    /// First input shape.
    pub a: Shape4,
    /// Second input shape.
    pub b: Shape4,
    /// Broadcast output shape.
    pub output: Shape4,
    /// The op and its parameters.
    pub op: BinaryOp,
    /// Lower clamp.
    pub act_min: i32,
    /// Upper clamp.
    pub act_max: i32,
}

fn broadcast_dim(a: usize, b: usize) -> Result<usize> {
    match (a, b) {
        _ if a == b => Ok(a),
        (1, _) => Ok(b),
        (_, 1) => Ok(a),
        _ => Err(Error::IncompatibleBroadcast),
    }
}

fn check_offset(o: i32) -> Result<()> {
    check_zero_point_i8(-o)
}

impl BinaryPlan {
    /// Checks shapes (each dim equal or 1), zero points, multipliers and the clamp.
    pub fn new(op: BinaryOp, a: Shape4, b: Shape4, act_min: i32, act_max: i32) -> Result<Self> {
        a.elements()?;
        b.elements()?;
        let output = Shape4::new(
            broadcast_dim(a.n, b.n)?,
            broadcast_dim(a.h, b.h)?,
            broadcast_dim(a.w, b.w)?,
            broadcast_dim(a.c, b.c)?,
        );
        output.elements()?;
        check_activation_range(act_min, act_max)?;
        match op {
            BinaryOp::Add(p) => {
                check_offset(p.input1_offset)?;
                check_offset(p.input2_offset)?;
                check_zero_point_i8(p.output_offset)?;
                if !(0..=20).contains(&p.left_shift) {
                    return Err(Error::InvalidMultiplier);
                }
                validate_multiplier(p.input1_multiplier, p.input1_shift)?;
                validate_multiplier(p.input2_multiplier, p.input2_shift)?;
                validate_multiplier(p.output_multiplier, p.output_shift)?;
                if p.input1_shift > 0 || p.input2_shift > 0 {
                    return Err(Error::InvalidMultiplier);
                }
            }
            BinaryOp::Mul(p) => {
                check_offset(p.input1_offset)?;
                check_offset(p.input2_offset)?;
                check_zero_point_i8(p.output_offset)?;
                validate_multiplier(p.output_multiplier, p.output_shift)?;
            }
        }
        Ok(BinaryPlan {
            a,
            b,
            output,
            op,
            act_min,
            act_max,
        })
    }

    pub(crate) fn check_io(&self, a: &[i8], b: &[i8], out: &[i8]) -> Result<()> {
        let n = |s: Shape4| s.n * s.h * s.w * s.c;
        check_len(a.len(), n(self.a))?;
        check_len(b.len(), n(self.b))?;
        check_len(out.len(), n(self.output))
    }

    /// The scalar element function shared by both paths (the specification of one element).
    #[inline]
    pub fn element(&self, x1: i8, x2: i8) -> i8 {
        use crate::fixed::{
            multiply_by_quantized_multiplier as mbqm,
            multiply_by_quantized_multiplier_smaller_than_one as mbqm1,
        };
        let raw = match self.op {
            BinaryOp::Add(p) => {
                let a = (p.input1_offset + x1 as i32) * (1 << p.left_shift);
                let b = (p.input2_offset + x2 as i32) * (1 << p.left_shift);
                let a = mbqm1(a, p.input1_multiplier, p.input1_shift);
                let b = mbqm1(b, p.input2_multiplier, p.input2_shift);
                mbqm1(a + b, p.output_multiplier, p.output_shift).wrapping_add(p.output_offset)
            }
            BinaryOp::Mul(p) => {
                let prod = (p.input1_offset + x1 as i32) * (p.input2_offset + x2 as i32);
                mbqm(prod, p.output_multiplier, p.output_shift).wrapping_add(p.output_offset)
            }
        };
        // max/min, not clamp: clamp asserts min <= max (a panic path); plans guarantee it.
        raw.max(self.act_min).min(self.act_max) as i8
    }
}

/// Runs the op (fast path, or reference under `force-scalar`).
pub fn eval(plan: &BinaryPlan, a: &[i8], b: &[i8], output: &mut [i8]) -> Result<()> {
    if cfg!(feature = "force-scalar") {
        reference::eval(plan, a, b, output)
    } else {
        simd::eval(plan, a, b, output)
    }
}
