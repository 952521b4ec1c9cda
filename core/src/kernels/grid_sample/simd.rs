//! `wide` fast path: channels in eight i32 lanes per tap. Bit-identical to the reference.

use super::{GridSamplePlan, GridTap};
use crate::error::Result;
use crate::kernels::simd_util::{part_mut, widen_i8x8_at};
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
            let out = part_mut(output, (b * os.h * os.w + p) * c, c);
            let (o8, o_tail) = out.as_chunks_mut::<8>();
            // Corner k of the tap starts at this input offset (None: outside, contributes 0).
            let corner = |k: usize| -> Option<usize> {
                let i = *tap.index.get(k)?;
                (i != GridTap::OUTSIDE).then(|| (b * plane + i as usize) * is.c)
            };
            for (j, o) in o8.iter_mut().enumerate() {
                let mut acc = i32x8::ZERO;
                for (k, &w) in tap.weight.iter().enumerate() {
                    if let Some(base) = corner(k) {
                        acc += (widen_i8x8_at(input, base + j * 8) - i32x8::splat(zp))
                            * i32x8::splat(w as i32);
                    }
                }
                *o = acc.to_array().map(|v| plan.finish(v));
            }
            for (i, o) in o_tail.iter_mut().enumerate() {
                let ch = full * 8 + i;
                let mut acc = 0i32;
                for (k, &w) in tap.weight.iter().enumerate() {
                    if let Some(&x) = corner(k).and_then(|base| input.get(base + ch)) {
                        acc += w as i32 * (x as i32 - zp);
                    }
                }
                *o = plan.finish(acc);
            }
        }
    }
    Ok(())
}
