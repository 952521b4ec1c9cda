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
    #[cfg(any(vnni_conv, avx2_conv))]
    if phases::applies(plan) {
        if let Some(done) = phases::eval(plan, input, output, scratch) {
            return done;
        }
    }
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

/// Stride = kernel, no padding, no dilation (the X-FF up-projection) on VNNI and AVX2 builds:
/// every output pixel takes exactly one tap, so each kernel phase `(ky, kx)` is a 1×1
/// convolution of all input pixels with that tap's `[cout][cin]` weights, written to the output
/// pixels `(y·sh + ky, x·sw + kx)`. Run on the conv kernel's VNNI or AVX2 tiles through a stack
/// buffer of [`phases::OUT_BYTES`] output bytes at a time; the same sum, bias and
/// requantization as the reference, bit-identical (tested). Opportunistic: without scratch for
/// the 1×1 conv the portable path above runs.
#[cfg(any(vnni_conv, avx2_conv))]
mod phases {
    use super::TransposeConvPlan;
    use crate::error::Result;
    use crate::kernels::conv::{self, Conv2dParams, Conv2dPlan};
    use crate::kernels::simd_util::{part, part_mut};
    use crate::tensor::Shape4;

    /// Output bytes of one 1×1 conv call (a run of input pixels × cout).
    pub const OUT_BYTES: usize = 32 * 1024;
    /// Weight bytes of one phase (`cout · cin`).
    const WEIGHT_BYTES: usize = 16 * 1024;

    pub fn applies(plan: &TransposeConvPlan<'_>) -> bool {
        let (fs, p) = (plan.filter, plan.params);
        let pad = p.padding;
        p.stride_h == fs.h
            && p.stride_w == fs.w
            && p.dilation_h == 1
            && p.dilation_w == 1
            && pad.top + pad.bottom + pad.left + pad.right == 0
            && p.output_padding_h == 0
            && p.output_padding_w == 0
            && plan.output.h == plan.input.h * fs.h
            && plan.output.w == plan.input.w * fs.w
            && fs.n * fs.c <= WEIGHT_BYTES
            && fs.n <= OUT_BYTES
    }

    /// `None` when a phase's conv plan or scratch does not fit (the caller runs its own loop).
    pub fn eval(
        plan: &TransposeConvPlan<'_>,
        input: &[i8],
        output: &mut [i8],
        scratch: &mut [u8],
    ) -> Option<Result<()>> {
        let (is, fs, os) = (plan.input, plan.filter, plan.output);
        let (cin, cout) = (fs.c, fs.n);
        let k = fs.h * fs.w * cin;
        let pixels = is.n * is.h * is.w;
        let run = (OUT_BYTES / cout.max(1)).max(1);
        let mut w = [0i8; WEIGHT_BYTES];
        let mut out = [0i8; OUT_BYTES];
        for ky in 0..fs.h {
            for kx in 0..fs.w {
                // This tap's cin weights of every output channel, contiguous.
                let tap = (ky * fs.w + kx) * cin;
                for (co, dst) in w.chunks_exact_mut(cin.max(1)).take(cout).enumerate() {
                    dst.copy_from_slice(part(plan.weights, co * k + tap, cin).get(..cin)?);
                }
                let mut first = 0;
                while first < pixels {
                    let n = run.min(pixels - first);
                    let cp = Conv2dPlan::new(
                        Conv2dParams::default(),
                        Shape4::new(1, 1, n, cin),
                        plan.input_zero_point,
                        Shape4::new(cout, 1, 1, cin),
                        w.get(..cout * cin)?,
                        plan.bias,
                        plan.requant,
                    )
                    .ok()?;
                    if scratch.len() < cp.scratch_bytes {
                        return None;
                    }
                    let src = part(input, first * cin, n * cin);
                    let dst = out.get_mut(..n * cout)?;
                    if let Err(e) = conv::simd::eval(&cp, src, dst, scratch) {
                        return Some(Err(e));
                    }
                    // Input pixel (b, y, x) of `first`, then stepped along (no division per
                    // pixel: three of them were most of this copy's time).
                    let (h, w) = (is.h.max(1), is.w.max(1));
                    let (mut b, mut y, mut x) = (first / (h * w), (first / w) % h, first % w);
                    for px in dst.chunks_exact(cout.max(1)) {
                        let o = os.offset(b, y * fs.h + ky, x * fs.w + kx, 0);
                        for (d, &v) in part_mut(output, o, cout).iter_mut().zip(px) {
                            *d = v;
                        }
                        x += 1;
                        if x == w {
                            x = 0;
                            y += 1;
                            if y == h {
                                y = 0;
                                b += 1;
                            }
                        }
                    }
                    first += n;
                }
            }
        }
        Some(Ok(()))
    }
}
