//! `wide` fast path: per output pixel, the contributing input pixels (zero-point offset, zero
//! where no input lands) are gathered into an i16 patch laid out like a weight row, then dotted
//! with four weight rows at a time, exactly like the dense conv path. Bit-identical to the
//! reference (exact integer sums, another order).

use super::TransposeConvPlan;
use crate::error::{Error, Result};
use crate::kernels::simd_util::{dot1, dot4, take_scratch};
use crate::tensor::check_scratch;

/// Fast-path transposed convolution.
pub fn eval(
    plan: &TransposeConvPlan<'_>,
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    plan.check_io(input, output)?;
    check_scratch(scratch.len(), plan.scratch_bytes)?;
    let (is, fs, os, p) = (plan.input, plan.filter, plan.output, plan.params);
    let k = fs.h * fs.w * fs.c;
    let have = scratch.len();
    let (patch, _) =
        take_scratch::<i16>(scratch, k.div_ceil(16) * 16).ok_or(Error::ScratchTooSmall {
            needed: plan.scratch_bytes,
            actual: have,
        })?;
    patch.fill(0);
    let finish = |acc: i32, co: usize| plan.requant.apply_biased(acc, plan.bias, co);
    for b in 0..os.n {
        for oy in 0..os.h {
            for ox in 0..os.w {
                for ky in 0..fs.h {
                    let iy = TransposeConvPlan::source(
                        oy,
                        ky,
                        p.padding.top,
                        p.stride_h,
                        p.dilation_h,
                        is.h,
                    );
                    for kx in 0..fs.w {
                        let ix = TransposeConvPlan::source(
                            ox,
                            kx,
                            p.padding.left,
                            p.stride_w,
                            p.dilation_w,
                            is.w,
                        );
                        let tap = (ky * fs.w + kx) * fs.c;
                        let dst = &mut patch[tap..tap + fs.c];
                        match (iy, ix) {
                            (Some(iy), Some(ix)) => {
                                let base = is.offset(b, iy, ix, 0);
                                for (d, &s) in dst.iter_mut().zip(&input[base..base + fs.c]) {
                                    *d = (s as i32 - plan.input_zero_point) as i16;
                                }
                            }
                            _ => dst.fill(0),
                        }
                    }
                }
                let ob = os.offset(b, oy, ox, 0);
                let out = &mut output[ob..ob + os.c];
                let w = plan.weights;
                let mut co = 0;
                while co + 4 <= os.c {
                    let rows = [
                        &w[co * k..(co + 1) * k],
                        &w[(co + 1) * k..(co + 2) * k],
                        &w[(co + 2) * k..(co + 3) * k],
                        &w[(co + 3) * k..(co + 4) * k],
                    ];
                    for (j, acc) in dot4(patch, 0, rows).into_iter().enumerate() {
                        out[co + j] = finish(acc, co + j);
                    }
                    co += 4;
                }
                while co < os.c {
                    out[co] = finish(dot1(patch, 0, &w[co * k..(co + 1) * k]), co);
                    co += 1;
                }
            }
        }
    }
    Ok(())
}
