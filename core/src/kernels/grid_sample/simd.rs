//! `wide` fast path: channels in eight i32 lanes per tap. Bit-identical to the reference.

use super::{GridSamplePlan, GridTap};
use crate::error::Result;
use crate::kernels::simd_util::widen_i8x8_to_i32;
use wide::i32x8;

/// Fast-path grid sample.
pub fn eval(plan: &GridSamplePlan<'_>, input: &[i8], output: &mut [i8]) -> Result<()> {
    plan.check_io(input, output)?;
    let (is, os) = (plan.input, plan.output);
    let plane = is.h * is.w;
    let c = os.c;
    let full = c / 8;
    let zp = plan.input_zero_point;
    for b in 0..os.n {
        for (p, tap) in plan.taps.iter().enumerate() {
            let ob = (b * os.h * os.w + p) * c;
            let out = &mut output[ob..ob + c];
            for j in 0..full {
                let mut acc = i32x8::ZERO;
                for k in 0..4 {
                    if tap.index[k] == GridTap::OUTSIDE {
                        continue;
                    }
                    let base = (b * plane + tap.index[k] as usize) * is.c + j * 8;
                    acc += (widen_i8x8_to_i32(&input[base..base + 8]) - i32x8::splat(zp))
                        * i32x8::splat(tap.weight[k] as i32);
                }
                for (d, &v) in out[j * 8..j * 8 + 8].iter_mut().zip(&acc.to_array()) {
                    *d = plan.finish(v);
                }
            }
            for ch in full * 8..c {
                let mut acc = 0i32;
                for k in 0..4 {
                    if tap.index[k] != GridTap::OUTSIDE {
                        let x = input[(b * plane + tap.index[k] as usize) * is.c + ch] as i32;
                        acc += tap.weight[k] as i32 * (x - zp);
                    }
                }
                out[ch] = plan.finish(acc);
            }
        }
    }
    Ok(())
}
