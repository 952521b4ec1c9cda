//! int8 grid sample over a plan-time constant grid (PyTorch `grid_sample` / ONNX `GridSample`,
//! zero padding): BEVFusion's transform from the BEV feature grid to the output grid in the
//! segmentation head.
//!
//! The grid `[out_h, out_w, 2]` holds normalized `(x, y)` in `[−1, 1]`; it is unnormalized as
//! PyTorch does in f32 (`((g + 1) / 2)·(size − 1)` with align-corners, `((g + 1)·size − 1) / 2`
//! without) once, at plan time, into a caller-provided table of [`GridTap`]s: four corner pixel
//! indices (or [`GridTap::OUTSIDE`]) with bilinear weights in Q14 (each rounded to 1/16384; the
//! rounding moves an output by at most `4 · 2^-15 · 255` ≈ 0.03 input LSB before
//! requantization). Nearest picks the corner with PyTorch's round-half-to-even. At eval:
//! `acc = Σ_k w_k · (x_k − zp_in)` (≤ 4 · 16384 · 255 < 2^24), `out = clamp(zp_out + M·acc)`
//! with `M = s_in / (2^14 · s_out)`. A corner outside the input reads zero (real 0), never out of
//! bounds; a non-finite grid value is an error at plan time.
//! The same grid serves every batch element.

pub mod reference;
pub mod simd;

use crate::error::{Error, Result};
use crate::fixed::quantize_multiplier;
use crate::tensor::{check_len, check_scale, check_zero_point_i8, QuantParams, Shape4};

/// Interpolation mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SampleMode {
    /// Bilinear over the four neighbours.
    Bilinear,
    /// Nearest neighbour (round half to even, as PyTorch).
    Nearest,
}

/// One output pixel's precomputed sampling taps (24 bytes, no padding: a model file stores the
/// table as constant data and reads it in place).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub struct GridTap {
    /// Flat pixel index (y·W + x) of each corner, or [`GridTap::OUTSIDE`].
    pub index: [u32; 4],
    /// Q14 weight of each corner (0 for outside corners).
    pub weight: [i16; 4],
}

impl GridTap {
    /// Marks a corner outside the input.
    pub const OUTSIDE: u32 = u32::MAX;
}

/// A checked grid sample bound to its tap table.
#[derive(Debug, Clone, Copy)]
pub struct GridSamplePlan<'a> {
    /// Input shape.
    pub input: Shape4,
    /// Output shape.
    pub output: Shape4,
    /// The taps, one per output pixel.
    pub taps: &'a [GridTap],
    /// Input zero point.
    pub input_zero_point: i32,
    /// Output zero point.
    pub output_zero_point: i32,
    multiplier: i32,
    shift: i32,
}

/// Unnormalizes one grid coordinate as PyTorch does (f32).
fn unnormalize(g: f32, size: usize, align_corners: bool) -> f32 {
    let s = size as f32;
    if align_corners {
        (g + 1.0) / 2.0 * (s - 1.0)
    } else {
        ((g + 1.0) * s - 1.0) / 2.0
    }
}

impl<'a> GridSamplePlan<'a> {
    /// Entries a tap table needs for an output of `out_h × out_w`.
    pub const fn table_len(out_h: usize, out_w: usize) -> usize {
        out_h * out_w
    }

    /// Builds the tap table from the grid and checks the quantization.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        input: Shape4,
        input_q: QuantParams,
        output_q: QuantParams,
        grid: &[f32],
        out_h: usize,
        out_w: usize,
        mode: SampleMode,
        align_corners: bool,
        table: &'a mut [GridTap],
    ) -> Result<Self> {
        input.elements()?;
        let output = Shape4::new(input.n, out_h, out_w, input.c);
        output.elements()?;
        if input.h * input.w >= u32::MAX as usize {
            return Err(Error::SizeOverflow);
        }
        check_len(grid.len(), out_h * out_w * 2)?;
        let needed = out_h * out_w;
        if table.len() < needed {
            return Err(Error::TableTooSmall {
                needed,
                actual: table.len(),
            });
        }
        check_scale(input_q.scale)?;
        check_scale(output_q.scale)?;
        check_zero_point_i8(input_q.zero_point)?;
        check_zero_point_i8(output_q.zero_point)?;
        let m = quantize_multiplier(input_q.scale as f64 / (16384.0 * output_q.scale as f64))?;
        if grid.iter().any(|g| !g.is_finite()) {
            return Err(Error::NonFiniteCoordinate);
        }
        let (h, w) = (input.h as i64, input.w as i64);
        let corner = |y: i64, x: i64| -> u32 {
            if y >= 0 && y < h && x >= 0 && x < w {
                (y * w + x) as u32
            } else {
                GridTap::OUTSIDE
            }
        };
        for (t, g) in table[..needed].iter_mut().zip(grid.chunks_exact(2)) {
            let fx = unnormalize(g[0], input.w, align_corners);
            let fy = unnormalize(g[1], input.h, align_corners);
            // Clamp far-away coordinates so the casts below stay exact; anything beyond
            // ±2^24 is outside every input anyway.
            let fx = fx.clamp(-16_777_216.0, 16_777_216.0);
            let fy = fy.clamp(-16_777_216.0, 16_777_216.0);
            *t = match mode {
                SampleMode::Nearest => {
                    let (x, y) = (libm::rintf(fx) as i64, libm::rintf(fy) as i64);
                    let i = corner(y, x);
                    let wgt = if i == GridTap::OUTSIDE { 0 } else { 1 << 14 };
                    GridTap {
                        index: [i, GridTap::OUTSIDE, GridTap::OUTSIDE, GridTap::OUTSIDE],
                        weight: [wgt, 0, 0, 0],
                    }
                }
                SampleMode::Bilinear => {
                    let (x0, y0) = (libm::floorf(fx), libm::floorf(fy));
                    let (ax, ay) = ((fx - x0) as f64, (fy - y0) as f64);
                    let (x0, y0) = (x0 as i64, y0 as i64);
                    let cs = [
                        (y0, x0, (1.0 - ay) * (1.0 - ax)),
                        (y0, x0 + 1, (1.0 - ay) * ax),
                        (y0 + 1, x0, ay * (1.0 - ax)),
                        (y0 + 1, x0 + 1, ay * ax),
                    ];
                    let mut tap = GridTap::default();
                    for (k, &(y, x, wf)) in cs.iter().enumerate() {
                        let i = corner(y, x);
                        tap.index[k] = i;
                        tap.weight[k] = if i == GridTap::OUTSIDE {
                            0
                        } else {
                            crate::fixed::round_half_away(wf * 16384.0) as i16
                        };
                    }
                    tap
                }
            };
        }
        Ok(GridSamplePlan {
            input,
            output,
            taps: &table[..needed],
            input_zero_point: input_q.zero_point,
            output_zero_point: output_q.zero_point,
            multiplier: m.multiplier,
            shift: m.shift,
        })
    }

    /// Binds an already built tap table (e.g. from a model file), checking every tap: each
    /// corner index inside the `H·W` plane or [`GridTap::OUTSIDE`], each weight within ±2^14
    /// (so `Σ w·(x − zp)` stays below 2^24). A bad tap is `CorruptGeometryTable { index }`.
    pub fn from_taps(
        input: Shape4,
        input_q: QuantParams,
        output_q: QuantParams,
        out_h: usize,
        out_w: usize,
        taps: &'a [GridTap],
    ) -> Result<Self> {
        input.elements()?;
        let output = Shape4::new(input.n, out_h, out_w, input.c);
        output.elements()?;
        check_len(taps.len(), out_h * out_w)?;
        check_scale(input_q.scale)?;
        check_scale(output_q.scale)?;
        check_zero_point_i8(input_q.zero_point)?;
        check_zero_point_i8(output_q.zero_point)?;
        let m = quantize_multiplier(input_q.scale as f64 / (16384.0 * output_q.scale as f64))?;
        let plane = input.h * input.w;
        for (i, t) in taps.iter().enumerate() {
            let ok = t.index.iter().zip(&t.weight).all(|(&ix, &w)| {
                (ix == GridTap::OUTSIDE || (ix as usize) < plane) && (-16384..=16384).contains(&w)
            });
            if !ok {
                return Err(Error::CorruptGeometryTable { index: i });
            }
        }
        Ok(GridSamplePlan {
            input,
            output,
            taps,
            input_zero_point: input_q.zero_point,
            output_zero_point: output_q.zero_point,
            multiplier: m.multiplier,
            shift: m.shift,
        })
    }

    /// Requantizes one accumulator.
    #[inline]
    pub(crate) fn finish(&self, acc: i32) -> i8 {
        crate::fixed::requantize(
            acc,
            self.multiplier,
            self.shift,
            self.output_zero_point,
            -128,
            127,
        ) as i8
    }

    pub(crate) fn check_io(&self, input: &[i8], output: &[i8]) -> Result<()> {
        let n = |s: Shape4| s.n * s.h * s.w * s.c;
        check_len(input.len(), n(self.input))?;
        check_len(output.len(), n(self.output))
    }
}

/// Runs the grid sample (fast path, or reference under `force-scalar`).
pub fn eval(plan: &GridSamplePlan<'_>, input: &[i8], output: &mut [i8]) -> Result<()> {
    if cfg!(feature = "force-scalar") {
        reference::eval(plan, input, output)
    } else {
        simd::eval(plan, input, output)
    }
}
