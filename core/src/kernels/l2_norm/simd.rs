//! `wide` fast path, bit-identical to [`super::reference`]: the sums of squares of eight
//! adjacent columns accumulate in i32 lanes (exact while `len ≤ 33 025`; longer axes fall back
//! to i64 per column), then the shared per-element formula.

use super::L2NormPlan;
use crate::error::Result;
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
                    let p: i64 = (0..len)
                        .map(|k| {
                            let a = (input[base + k * inner + i + l] as i32 - zp) as i64;
                            a * a
                        })
                        .sum();
                    *v = L2NormPlan::inverse_norm(p);
                }
            }
            for k in 0..len {
                let row = base + k * inner + i;
                for l in 0..lanes {
                    output[row + l] = L2NormPlan::output(input[row + l] as i32 - zp, inv[l]);
                }
            }
            i += lanes;
        }
    }
    Ok(())
}
