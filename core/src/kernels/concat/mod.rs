//! int8 concatenation along any NHWC axis with per-input requantization.
//!
//! TFLite's int8 concat requires every input to share the output's quantization; X-Align's fusers
//! concatenate camera, LiDAR and pose features with different scales, so each input carries its
//! own map. An input whose (scale, zero point) equals the output's is copied; any other goes
//! through a 256-entry table built at plan time:
//! `lut[q] = clamp(zp_out + round_half_away((q − zp_in) · s_in / s_out))` in f64 — TFLite's
//! `ConcatenationWithScaling` formula, exact to ½ LSB (the fixed-point MBQM would double-round,
//! up to 1 LSB off); no float at eval. Up to [`MAX_INPUTS`] inputs.

pub mod reference;
pub mod simd;

/// 64-byte table look-ups (module docs there).
#[cfg(avx512_vbmi)]
#[allow(unsafe_code)]
mod avx512;

/// 32-byte table look-ups (module docs there).
#[cfg(all(target_arch = "x86_64", target_feature = "avx2", not(avx512_vbmi)))]
#[allow(unsafe_code)]
mod avx2;

use crate::error::{Error, Result};
use crate::fixed::round_half_away;
use crate::tensor::{check_len, QuantParams, Shape4};

/// Inputs one concat can take (the fixed capacity keeps the plan allocation-free).
pub const MAX_INPUTS: usize = 8;

/// The NHWC axis to concatenate along.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    /// Batch.
    N,
    /// Height.
    H,
    /// Width.
    W,
    /// Channels.
    C,
}

/// A checked concat.
#[derive(Debug, Clone)]
pub struct ConcatPlan {
    /// Input shapes.
    pub inputs: [Shape4; MAX_INPUTS],
    /// Number of inputs.
    pub count: usize,
    /// Output shape.
    pub output: Shape4,
    /// Axis.
    pub axis: Axis,
    /// Per-input map, `None` for a plain copy.
    pub tables: [Option<[i8; 256]>; MAX_INPUTS],
}

fn dims(s: Shape4) -> [usize; 4] {
    [s.n, s.h, s.w, s.c]
}

fn axis_index(a: Axis) -> usize {
    match a {
        Axis::N => 0,
        Axis::H => 1,
        Axis::W => 2,
        Axis::C => 3,
    }
}

impl ConcatPlan {
    /// Checks that all non-axis dims agree and builds the requantization tables.
    pub fn new(
        axis: Axis,
        inputs: &[(Shape4, QuantParams)],
        output_q: QuantParams,
    ) -> Result<Self> {
        if inputs.is_empty() {
            return Err(Error::ZeroDimension);
        }
        if inputs.len() > MAX_INPUTS {
            return Err(Error::TooManyInputs);
        }
        let output_q = QuantParams::new(output_q.scale, output_q.zero_point)?;
        let ax = axis_index(axis);
        let first = dims(inputs[0].0);
        let mut total = 0usize;
        let mut shapes = [Shape4::default(); MAX_INPUTS];
        let mut tables = [None; MAX_INPUTS];
        for (i, &(s, q)) in inputs.iter().enumerate() {
            s.elements()?;
            let q = QuantParams::new(q.scale, q.zero_point)?;
            let d = dims(s);
            if (0..4).any(|k| k != ax && d[k] != first[k]) {
                return Err(Error::ShapeMismatch);
            }
            total = total.checked_add(d[ax]).ok_or(Error::SizeOverflow)?;
            shapes[i] = s;
            if q != output_q {
                let ratio = q.scale as f64 / output_q.scale as f64;
                let mut t = [0i8; 256];
                for (v, e) in t.iter_mut().enumerate() {
                    let x = v as u8 as i8 as i32;
                    let y = round_half_away((x - q.zero_point) as f64 * ratio) as i32;
                    *e = y.saturating_add(output_q.zero_point).clamp(-128, 127) as i8;
                }
                tables[i] = Some(t);
            }
        }
        let mut od = first;
        od[ax] = total;
        let output = Shape4::new(od[0], od[1], od[2], od[3]);
        output.elements()?;
        Ok(ConcatPlan {
            inputs: shapes,
            count: inputs.len(),
            output,
            axis,
            tables,
        })
    }

    /// (outer count, inner block length) of input `i`: the output is `outer` repetitions of the
    /// inputs' blocks in order.
    pub(crate) fn blocks(&self, i: usize) -> (usize, usize) {
        let ax = axis_index(self.axis);
        // `i` < count ≤ the input array (checked by `new`); `get` keeps this panic-free.
        let d = self.inputs.get(i).map_or([0; 4], |&s| dims(s));
        let outer: usize = d[..ax].iter().product();
        let inner: usize = d[ax..].iter().product();
        (outer, inner)
    }

    pub(crate) fn check_io(&self, inputs: &[&[i8]], output: &[i8]) -> Result<()> {
        if inputs.len() != self.count {
            return Err(Error::ShapeMismatch);
        }
        for (i, x) in inputs.iter().enumerate() {
            let (o, n) = self.blocks(i);
            check_len(x.len(), o * n)?;
        }
        let s = self.output;
        check_len(output.len(), s.n * s.h * s.w * s.c)
    }
}

/// Runs the concat (block copies, or element-wise reference under `force-scalar`).
pub fn eval(plan: &ConcatPlan, inputs: &[&[i8]], output: &mut [i8]) -> Result<()> {
    if cfg!(feature = "force-scalar") {
        reference::eval(plan, inputs, output)
    } else {
        simd::eval(plan, inputs, output)
    }
}
