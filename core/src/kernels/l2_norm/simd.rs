//! `wide` fast path, bit-identical to [`super::reference`]: the sums of squares of eight
//! adjacent columns accumulate in i32 lanes (exact while `len ≤ 33 025`; longer axes fall back
//! to i64 per column), then the shared per-element formula.

use super::L2NormPlan;
use crate::error::{Error, Result};
use crate::kernels::simd_util::widen_i8x8_at;
use crate::tensor::check_len;
use wide::i32x8;

/// Fast-path L2 normalization.
pub fn eval(plan: &L2NormPlan, input: &[i8], output: &mut [i8]) -> Result<()> {
    check_len(input.len(), plan.elements())?;
    check_len(output.len(), plan.elements())?;
    if plan.len > 33_025 {
        return super::reference::eval(plan, input, output);
    }
    let (len, inner, zp) = (plan.len, plan.inner, plan.input_zero_point);
    let zp8 = i32x8::splat(zp);
    // The plan and the length checks keep every index inside both buffers; the fallible
    // look-ups make that visible to the panic-free build.
    let get = |at: usize| {
        input
            .get(at)
            .map(|&v| v as i32 - zp)
            .ok_or(Error::ShapeMismatch)
    };
    let mut inv = [0i64; 8];
    for o in 0..plan.outer {
        let base = o * len * inner;
        let mut i = 0;
        while i < inner {
            let lanes = (inner - i).min(8);
            if lanes == 8 {
                let mut p = i32x8::ZERO;
                for k in 0..len {
                    let a = widen_i8x8_at(input, base + k * inner + i) - zp8;
                    p += a * a;
                }
                for (v, &s) in inv.iter_mut().zip(p.to_array().iter()) {
                    *v = L2NormPlan::inverse_norm(s as i64);
                }
            } else {
                for (l, v) in inv.iter_mut().enumerate().take(lanes) {
                    let mut p: i64 = 0;
                    for k in 0..len {
                        let a = get(base + k * inner + i + l)? as i64;
                        p += a * a;
                    }
                    *v = L2NormPlan::inverse_norm(p);
                }
            }
            for k in 0..len {
                let row = base + k * inner + i;
                let out = output
                    .get_mut(row..row + lanes)
                    .ok_or(Error::ShapeMismatch)?;
                for ((y, l), &v) in out.iter_mut().zip(0..).zip(&inv) {
                    *y = L2NormPlan::output(get(row + l)?, v);
                }
            }
            i += lanes;
        }
    }
    Ok(())
}
