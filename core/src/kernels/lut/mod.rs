//! int8 activations by 256-entry lookup tables built at plan time: sigmoid, tanh, GELU (erf
//! form), SiLU, hard-swish, and ReLU-family clamps.
//!
//! `lut[q] = clamp(zp_out + round_half_away(f(s_in · (q − zp_in)) / s_out), −128, 127)`, with
//! `f` evaluated in f64 (libm) once at plan time; eval is one byte lookup per element and touches
//! no float. The table is exact to ½ output LSB by construction (the rounding of the f64 value);
//! TFLite's own int8 logistic/tanh use fixed-point polynomials and may differ from it by 1 LSB.

pub mod reference;
pub mod simd;

use crate::error::Result;
use crate::fixed::round_half_away;
use crate::tensor::{check_len, QuantParams};

/// The function a table holds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LutFunction {
    /// `1 / (1 + e^−x)`.
    Sigmoid,
    /// `tanh x`.
    Tanh,
    /// `x · Φ(x) = x/2 · (1 + erf(x / √2))` (PyTorch's default GELU).
    Gelu,
    /// GELU's tanh approximation (`approximate="tanh"`).
    GeluTanh,
    /// `x · sigmoid(x)`.
    Silu,
    /// `x · relu6(x + 3) / 6`.
    HardSwish,
    /// `clamp(x, lo, hi)` in real units (ReLU = (0, ∞)).
    Clamp(f32, f32),
}

impl LutFunction {
    /// Evaluates the function in f64.
    pub fn apply(self, x: f64) -> f64 {
        match self {
            LutFunction::Sigmoid => 1.0 / (1.0 + libm::exp(-x)),
            LutFunction::Tanh => libm::tanh(x),
            LutFunction::Gelu => 0.5 * x * (1.0 + libm::erf(x / core::f64::consts::SQRT_2)),
            LutFunction::GeluTanh => {
                let k = libm::sqrt(2.0 / core::f64::consts::PI);
                0.5 * x * (1.0 + libm::tanh(k * (x + 0.044715 * x * x * x)))
            }
            LutFunction::Silu => x / (1.0 + libm::exp(-x)),
            LutFunction::HardSwish => x * (x + 3.0).clamp(0.0, 6.0) / 6.0,
            LutFunction::Clamp(lo, hi) => x.max(lo as f64).min(hi as f64),
        }
    }
}

/// A 256-entry int8 → int8 table.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LutPlan {
    /// `table[q as u8]` is the output for input `q`.
    pub table: [i8; 256],
}

impl LutPlan {
    /// Builds the table for `f` between the given quantizations.
    pub fn new(f: LutFunction, input: QuantParams, output: QuantParams) -> Result<Self> {
        let x = Self::inputs(input)?;
        let mut y = [0f64; 256];
        for (y, &x) in y.iter_mut().zip(&x) {
            *y = f.apply(x);
        }
        Self::from_reals(&y, output)
    }

    /// The real value each table entry stands for: entry `i` is the int8 `q = i as i8`, the real
    /// `s_in · (q − zp_in)` in f64.
    pub fn inputs(input: QuantParams) -> Result<[f64; 256]> {
        let input = QuantParams::new(input.scale, input.zero_point)?;
        let mut x = [0f64; 256];
        for (i, e) in x.iter_mut().enumerate() {
            let q = i as u8 as i8 as i32;
            *e = input.scale as f64 * (q - input.zero_point) as f64;
        }
        Ok(x)
    }

    /// The table whose entry `i` quantizes the real `y[i]` (the function's value at
    /// `inputs(..)[i]`, computed anywhere: a [`LutFunction`], or the host's f32 reference engine
    /// on a chain of elementwise ops). The rule is the one of the module doc: round half away
    /// from zero, then clamp to int8. A NaN becomes the real 0 (the output zero point), and ±∞
    /// saturates.
    pub fn from_reals(y: &[f64; 256], output: QuantParams) -> Result<Self> {
        let output = QuantParams::new(output.scale, output.zero_point)?;
        let mut table = [0i8; 256];
        for (e, &y) in table.iter_mut().zip(y) {
            let y = y / output.scale as f64;
            let y = if y.is_nan() { 0.0 } else { y.clamp(-1e6, 1e6) };
            *e = (round_half_away(y) as i32 + output.zero_point).clamp(-128, 127) as i8;
        }
        Ok(LutPlan { table })
    }

    /// A plan from a table computed elsewhere (e.g. replayed from a model file).
    pub const fn from_table(table: [i8; 256]) -> Self {
        LutPlan { table }
    }
}

/// Applies the table (fast path, or reference under `force-scalar`).
pub fn eval(plan: &LutPlan, input: &[i8], output: &mut [i8]) -> Result<()> {
    check_len(output.len(), input.len())?;
    if cfg!(feature = "force-scalar") {
        reference::eval(plan, input, output)
    } else {
        simd::eval(plan, input, output)
    }
}

/// Applies the table and writes `q + 128` as u8: the unsigned form of a table whose output zero
/// point is −128 — a sigmoid table with output scale 1/256 then yields the deformable conv's
/// u8 mask `m`, probability `m/256`.
pub fn eval_u8(plan: &LutPlan, input: &[i8], output: &mut [u8]) -> Result<()> {
    check_len(output.len(), input.len())?;
    for (o, &q) in output.iter_mut().zip(input) {
        *o = (plan.table[q as u8 as usize] as u8) ^ 0x80;
    }
    Ok(())
}
