//! int8 constant padding of an NHWC tensor (ONNX `Pad` with mode `constant`, PyTorch's `F.pad`):
//! `y` is `x` placed at offset `before` inside a box filled with one constant, on every axis of
//! the 4-D view. Input and output share quantization, so the copy is exact; the fill is the
//! constant in output steps (ONNX's default 0.0 is the zero point).
//!
//! `y[n, h, w, c] = x[n − b_n, h − b_h, w − b_w, c − b_c]` where that index is inside `x`, else
//! `fill`; `out = before + in + after` on every axis, checked when the plan is made (overflow
//! included). Tensors of lower rank are right-aligned in the 4-D view.
//!
//! [`reference`] is the element-by-element specification; [`eval`] fills once and copies each
//! run of `in.c` contiguous bytes, the same bytes (tested against the reference).

pub mod reference;

use crate::error::{Error, Result};
use crate::tensor::{check_len, Shape4};

/// A checked pad.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PadPlan {
    /// Input shape.
    pub input: Shape4,
    /// Output shape.
    pub output: Shape4,
    /// Elements added before the input on each axis, `[n, h, w, c]`.
    pub before: [usize; 4],
    /// The fill value.
    pub fill: i8,
}

fn axes(s: Shape4) -> [usize; 4] {
    [s.n, s.h, s.w, s.c]
}

impl PadPlan {
    /// Checks `before + input ≤ output` on every axis (the rest is padding after) and that no
    /// dimension is zero.
    pub fn new(input: Shape4, before: [usize; 4], output: Shape4, fill: i8) -> Result<Self> {
        input.elements()?;
        output.elements()?;
        for ((&b, &i), &o) in before.iter().zip(&axes(input)).zip(&axes(output)) {
            if o == 0 || i == 0 {
                return Err(Error::ZeroDimension);
            }
            if b.checked_add(i).is_none_or(|end| end > o) {
                return Err(Error::ShapeMismatch);
            }
        }
        Ok(PadPlan {
            input,
            output,
            before,
            fill,
        })
    }

    /// The output index of the first element of input row `(n, h, w)`.
    fn row_start(&self, n: usize, h: usize, w: usize) -> usize {
        let (o, b) = (self.output, self.before);
        (((n + b[0]) * o.h + h + b[1]) * o.w + w + b[2]) * o.c + b[3]
    }
}

/// Runs the pad: the fill, then one copy of `input.c` bytes per input row.
pub fn eval(plan: &PadPlan, x: &[i8], y: &mut [i8]) -> Result<()> {
    check_len(x.len(), plan.input.elements()?)?;
    check_len(y.len(), plan.output.elements()?)?;
    y.fill(plan.fill);
    let i = plan.input;
    let mut rows = x.chunks_exact(i.c.max(1));
    for n in 0..i.n {
        for h in 0..i.h {
            for w in 0..i.w {
                let start = plan.row_start(n, h, w);
                // The plan keeps every row inside `y`; the fallible look-ups make that visible
                // to the panic-free build.
                let dst = y.get_mut(start..start + i.c).ok_or(Error::ShapeMismatch)?;
                dst.copy_from_slice(rows.next().ok_or(Error::ShapeMismatch)?);
            }
        }
    }
    Ok(())
}
