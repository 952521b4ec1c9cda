//! `wide` fast path, bit-identical to [`super::reference`]: integer sums are exact, so only the
//! order of additions changes.
//!
//! Dense and grouped convolutions gather one output pixel's receptive field, offset by the input
//! zero point, into an i16 patch (zero where the window leaves the input, which is exactly "skip
//! the tap"), padded to a multiple of 16, then take `pmaddwd`-style i16 dot products with each
//! weight row, four output channels at a time. Depthwise convolutions vectorize over channels
//! with weights transposed once per call to `[tap][channel]`.

use super::Conv2dPlan;
use crate::error::{Error, Result};
use crate::kernels::simd_util::{dot1, dot4, load_i32x8, take_scratch};
use crate::tensor::{check_scratch, Shape4};

/// (i16 elements, i32 elements) of scratch the fast path takes, or None if it needs none.
pub(crate) fn scratch_elems(
    input: Shape4,
    filter: Shape4,
    groups: usize,
) -> Option<(usize, usize)> {
    let taps = filter.h * filter.w;
    if groups == input.c && filter.c == 1 {
        // Transposed weights, accumulators and the expanded input row, all i32.
        Some((0, taps * filter.n + 2 * filter.n))
    } else {
        let k = taps * filter.c;
        Some((groups * k.div_ceil(16) * 16, 0))
    }
}

/// Fast-path convolution.
pub fn eval(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    plan.check_io(input, output)?;
    check_scratch(scratch.len(), plan.scratch_bytes)?;
    if plan.is_depthwise() {
        depthwise(plan, input, output, scratch)
    } else {
        grouped(plan, input, output, scratch)
    }
}

fn scratch_err(plan: &Conv2dPlan<'_>, have: usize) -> Error {
    Error::ScratchTooSmall {
        needed: plan.scratch_bytes,
        actual: have,
    }
}

fn grouped(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    let (is, fs, os, p) = (plan.input, plan.filter, plan.output, plan.params);
    let have = scratch.len();
    let k = fs.h * fs.w * fs.c;
    let k_pad = k.div_ceil(16) * 16;
    let (patch, _) =
        take_scratch::<i16>(scratch, p.groups * k_pad).ok_or_else(|| scratch_err(plan, have))?;
    patch.fill(0);
    let zp = plan.input_zero_point;
    let out_per_group = fs.n / p.groups;
    for b in 0..os.n {
        for oy in 0..os.h {
            for ox in 0..os.w {
                // Gather the receptive field of every group.
                for ky in 0..fs.h {
                    let iy =
                        (oy * p.stride_h + ky * p.dilation_h) as isize - p.padding.top as isize;
                    for kx in 0..fs.w {
                        let ix = (ox * p.stride_w + kx * p.dilation_w) as isize
                            - p.padding.left as isize;
                        let tap = (ky * fs.w + kx) * fs.c;
                        let inside = iy >= 0 && iy < is.h as isize && ix >= 0 && ix < is.w as isize;
                        for g in 0..p.groups {
                            let dst = &mut patch[g * k_pad + tap..g * k_pad + tap + fs.c];
                            if inside {
                                let base = is.offset(b, iy as usize, ix as usize, g * fs.c);
                                for (d, &s) in dst.iter_mut().zip(&input[base..base + fs.c]) {
                                    *d = (s as i32 - zp) as i16;
                                }
                            } else {
                                dst.fill(0);
                            }
                        }
                    }
                }
                let out_base = os.offset(b, oy, ox, 0);
                let out_px = &mut output[out_base..out_base + os.c];
                for g in 0..p.groups {
                    let pg = &patch[g * k_pad..(g + 1) * k_pad];
                    let mut co = g * out_per_group;
                    let end = co + out_per_group;
                    while co + 4 <= end {
                        let accs = dot4(
                            pg,
                            0,
                            [
                                row(plan, co, k),
                                row(plan, co + 1, k),
                                row(plan, co + 2, k),
                                row(plan, co + 3, k),
                            ],
                        );
                        for (j, acc) in accs.into_iter().enumerate() {
                            out_px[co + j] = finish(plan, acc, co + j);
                        }
                        co += 4;
                    }
                    while co < end {
                        let acc = dot1(pg, 0, row(plan, co, k));
                        out_px[co] = finish(plan, acc, co);
                        co += 1;
                    }
                }
            }
        }
    }
    Ok(())
}

#[inline(always)]
fn row<'a>(plan: &Conv2dPlan<'a>, co: usize, k: usize) -> &'a [i8] {
    &plan.weights[co * k..(co + 1) * k]
}

#[inline(always)]
fn finish(plan: &Conv2dPlan<'_>, acc: i32, co: usize) -> i8 {
    let acc = match plan.bias {
        Some(b) => acc.wrapping_add(b[co]),
        None => acc,
    };
    plan.requant.apply(acc, co)
}

fn depthwise(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    let (is, fs, os, p) = (plan.input, plan.filter, plan.output, plan.params);
    let have = scratch.len();
    let taps = fs.h * fs.w;
    let cout = fs.n;
    let mult = cout / is.c;
    let (wt, rest) =
        take_scratch::<i32>(scratch, taps * cout).ok_or_else(|| scratch_err(plan, have))?;
    let (acc, rest) = take_scratch::<i32>(rest, cout).ok_or_else(|| scratch_err(plan, have))?;
    let (xe, _) = take_scratch::<i32>(rest, cout).ok_or_else(|| scratch_err(plan, have))?;
    // [co][tap] -> [tap][co], once per call (cout·taps moves against os.h·os.w·cout·taps MACs).
    for co in 0..cout {
        for t in 0..taps {
            wt[t * cout + co] = plan.weights[co * taps + t] as i32;
        }
    }
    let zp = plan.input_zero_point;
    let full = cout / 8;
    for b in 0..os.n {
        for oy in 0..os.h {
            for ox in 0..os.w {
                acc.fill(0);
                for ky in 0..fs.h {
                    let iy =
                        (oy * p.stride_h + ky * p.dilation_h) as isize - p.padding.top as isize;
                    if iy < 0 || iy >= is.h as isize {
                        continue;
                    }
                    for kx in 0..fs.w {
                        let ix = (ox * p.stride_w + kx * p.dilation_w) as isize
                            - p.padding.left as isize;
                        if ix < 0 || ix >= is.w as isize {
                            continue;
                        }
                        let base = is.offset(b, iy as usize, ix as usize, 0);
                        let src = &input[base..base + is.c];
                        // Output channel co reads input channel co / multiplier.
                        for (co, x) in xe.iter_mut().enumerate() {
                            *x = src[co / mult] as i32 - zp;
                        }
                        let wrow = &wt[(ky * fs.w + kx) * cout..(ky * fs.w + kx + 1) * cout];
                        for j in 0..full {
                            let r = j * 8..j * 8 + 8;
                            let a = load_i32x8(&acc[r.clone()])
                                + load_i32x8(&xe[r.clone()]) * load_i32x8(&wrow[r.clone()]);
                            acc[r].copy_from_slice(&a.to_array());
                        }
                        for co in full * 8..cout {
                            acc[co] += xe[co] * wrow[co];
                        }
                    }
                }
                let out_base = os.offset(b, oy, ox, 0);
                for co in 0..cout {
                    output[out_base + co] = finish(plan, acc[co], co);
                }
            }
        }
    }
    Ok(())
}
