//! `wide` fast path. Per output pixel only the kernel taps that land on an input pixel
//! contribute (one tap in `stride_h · stride_w` on average; exactly one when stride = kernel, the
//! X-FF up-projection): for each such tap the input pixel's channels, offset by the zero point,
//! form an i16 patch that is dotted (`pmaddwd`, four output channels at a time) with that tap's
//! slice of every weight row, accumulating in i32. Bit-identical to the reference (exact integer
//! sums, another order), and no multiply is spent on the taps that miss, which a dense
//! `kh·kw·in` patch would fill with zeros.

use super::TransposeConvPlan;
use crate::error::{Error, Result};
use crate::kernels::simd_util::{dot_rows, part, part_mut, take_scratch};
use crate::tensor::check_scratch;

/// (i16 patch elements, i32 accumulator elements) of scratch the fast path takes.
pub(crate) fn scratch_elems(in_channels: usize, out_channels: usize) -> (usize, usize) {
    (in_channels.div_ceil(16).max(1) * 16, out_channels)
}

/// Fast-path transposed convolution.
///
/// Every access goes through `run`, `chunks_exact` or `take_scratch` on lengths the plan has
/// checked, so no input reaches a panic (`firmware/panic_never.sh` proves it for the build).
pub fn eval(
    plan: &TransposeConvPlan<'_>,
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    plan.check_io(input, output)?;
    check_scratch(scratch.len(), plan.scratch_bytes)?;
    let (is, fs, os, p) = (plan.input, plan.filter, plan.output, plan.params);
    let (cin, cout) = (fs.c, fs.n);
    let k = fs.h * fs.w * cin;
    if k == 0 {
        return Err(Error::ZeroDimension);
    }
    let have = scratch.len();
    let too_small = Error::ScratchTooSmall {
        needed: plan.scratch_bytes,
        actual: have,
    };
    let (patch_len, acc_len) = scratch_elems(cin, cout);
    let (patch, rest) = take_scratch::<i16>(scratch, patch_len).ok_or(too_small)?;
    let (acc, _) = take_scratch::<i32>(rest, acc_len).ok_or(too_small)?;
    // Lanes past `cin` stay zero for the whole call.
    patch.fill(0);
    let zp = plan.input_zero_point;
    for b in 0..os.n {
        for oy in 0..os.h {
            for ox in 0..os.w {
                acc.fill(0);
                for ky in 0..fs.h {
                    let top = (p.padding.top, p.stride_h, p.dilation_h, is.h);
                    let Some(iy) = TransposeConvPlan::source(oy, ky, top.0, top.1, top.2, top.3)
                    else {
                        continue;
                    };
                    for kx in 0..fs.w {
                        let left = (p.padding.left, p.stride_w, p.dilation_w, is.w);
                        let Some(ix) =
                            TransposeConvPlan::source(ox, kx, left.0, left.1, left.2, left.3)
                        else {
                            continue;
                        };
                        let src = part(input, is.offset(b, iy, ix, 0), cin);
                        for (d, &s) in patch.iter_mut().zip(src) {
                            *d = (s as i32 - zp) as i16;
                        }
                        // This tap's `cin` weights in every output channel's row.
                        let tap = (ky * fs.w + kx) * cin;
                        let rows = plan.weights.chunks_exact(k).map(|r| part(r, tap, cin));
                        dot_rows(patch, 0, rows, acc, |a, dot, _| *a += dot);
                    }
                }
                let out = part_mut(output, os.offset(b, oy, ox, 0), cout);
                for (co, (o, &a)) in out.iter_mut().zip(acc.iter()).enumerate() {
                    *o = plan.requant.apply_biased(a, plan.bias, co);
                }
            }
        }
    }
    Ok(())
}
