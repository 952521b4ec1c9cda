//! int8 slice: a box of an NHWC tensor copied out, step 1 on every axis (ONNX `Slice` with unit
//! steps, `Split`, PyTorch's `chunk` and `narrow`). Input and output share quantization, so the
//! copy is exact: no value is requantized.
//!
//! `y[n, h, w, c] = x[n + b_n, h + b_h, w + b_w, c + b_c]` for every index of `y`, with the
//! box `begin + out ≤ in` on every axis checked when the plan is made. Tensors of lower rank are
//! right-aligned in the 4-D view (a `[rows, features]` tensor is `[1, 1, rows, features]`).
//!
//! [`reference`] is the element-by-element specification; [`eval`] copies each run of `out.c`
//! contiguous bytes at once, the same bytes (tested against the reference).

pub mod reference;

use crate::error::{Error, Result};
use crate::tensor::{check_len, Shape4};

/// A checked slice.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SlicePlan {
    /// Input shape.
    pub input: Shape4,
    /// Output shape: the box's extent on every axis.
    pub output: Shape4,
    /// The box's first index in the input, `[n, h, w, c]`.
    pub begin: [usize; 4],
}

fn axes(s: Shape4) -> [usize; 4] {
    [s.n, s.h, s.w, s.c]
}

impl SlicePlan {
    /// Checks that the box `begin .. begin + output` lies inside `input` on every axis and that
    /// no dimension is zero.
    pub fn new(input: Shape4, begin: [usize; 4], output: Shape4) -> Result<Self> {
        input.elements()?;
        output.elements()?;
        for ((&b, &o), &i) in begin.iter().zip(&axes(output)).zip(&axes(input)) {
            if o == 0 || i == 0 {
                return Err(Error::ZeroDimension);
            }
            if b.checked_add(o).is_none_or(|end| end > i) {
                return Err(Error::ShapeMismatch);
            }
        }
        Ok(SlicePlan {
            input,
            output,
            begin,
        })
    }

    /// The input index of the first element of output row `(n, h, w)`.
    fn row_start(&self, n: usize, h: usize, w: usize) -> usize {
        let (i, b) = (self.input, self.begin);
        (((n + b[0]) * i.h + h + b[1]) * i.w + w + b[2]) * i.c + b[3]
    }
}

/// Runs the slice: one copy of `output.c` bytes per output row.
pub fn eval(plan: &SlicePlan, x: &[i8], y: &mut [i8]) -> Result<()> {
    check_len(x.len(), plan.input.elements()?)?;
    check_len(y.len(), plan.output.elements()?)?;
    let o = plan.output;
    let mut rows = y.chunks_exact_mut(o.c);
    for n in 0..o.n {
        for h in 0..o.h {
            for w in 0..o.w {
                let start = plan.row_start(n, h, w);
                // The plan keeps every row inside `x`, and `y` has exactly `n·h·w` rows; the
                // fallible look-ups only make that visible to the panic-free build.
                let src = x.get(start..start + o.c).ok_or(Error::ShapeMismatch)?;
                rows.next()
                    .ok_or(Error::ShapeMismatch)?
                    .copy_from_slice(src);
            }
        }
    }
    Ok(())
}
