//! `wide` fast path, bit-identical to [`super::reference`]: integer sums are exact, so only the
//! order of additions changes.
//!
//! Dense and grouped convolutions gather one output pixel's receptive field, offset by the input
//! zero point, into an i16 patch (zero where the window leaves the input, which is exactly "skip
//! the tap"), padded to a multiple of 16, then take `pmaddwd`-style i16 dot products with each
//! weight row, four output channels at a time. Depthwise convolutions vectorize over channels
//! with weights transposed once per call to `[tap][channel]`.

use super::{Conv2dPlan, ConvOut};
use crate::error::{Error, Result};
use crate::kernels::simd_util::{
    dot1, dot4, dot4x2, load_i32x8, requant_x8, take_scratch, widen_i8x8_to_i32,
};
use crate::tensor::{check_scratch, Shape4};
use wide::{i16x8, i32x8};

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
        // Two output pixels' patches (the micro-kernel runs pixel pairs).
        Some((2 * groups * k.div_ceil(16) * 16, 0))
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
    if plan.is_depthwise()
        && plan.filter.n == plan.input.c
        && plan.filter.h * plan.filter.w <= MAX_DW_TAPS
    {
        depthwise_m1(plan, input, output, scratch)
    } else if plan.is_depthwise() {
        depthwise(plan, input, output, scratch)
    } else {
        grouped(plan, input, output, scratch)
    }
}

/// The dense/grouped fast path into either output type (depthwise plans are refused: i16
/// depthwise runs the reference).
pub fn eval_grouped_generic<T: ConvOut>(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    output: &mut [T],
    scratch: &mut [u8],
) -> Result<()> {
    plan.check_io(input, output)?;
    check_scratch(scratch.len(), plan.scratch_bytes)?;
    if plan.is_depthwise() {
        return super::reference::eval_generic(plan, input, output);
    }
    grouped(plan, input, output, scratch)
}

fn scratch_err(plan: &Conv2dPlan<'_>, have: usize) -> Error {
    Error::ScratchTooSmall {
        needed: plan.scratch_bytes,
        actual: have,
    }
}

fn grouped<T: ConvOut>(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    output: &mut [T],
    scratch: &mut [u8],
) -> Result<()> {
    let (fs, os, p) = (plan.filter, plan.output, plan.params);
    let have = scratch.len();
    let k = fs.h * fs.w * fs.c;
    let k_pad = k.div_ceil(16) * 16;
    let span = p.groups * k_pad;
    let (patches, _) =
        take_scratch::<i16>(scratch, 2 * span).ok_or_else(|| scratch_err(plan, have))?;
    patches.fill(0);
    let (pa, pb) = patches.split_at_mut(span);
    let out_per_group = fs.n / p.groups;
    for b in 0..os.n {
        for oy in 0..os.h {
            let mut ox = 0;
            while ox < os.w {
                let pair = ox + 1 < os.w;
                gather(plan, input, b, oy, ox, pa);
                if pair {
                    gather(plan, input, b, oy, ox + 1, pb);
                }
                let o0 = os.offset(b, oy, ox, 0);
                for g in 0..p.groups {
                    let pg0 = &pa[g * k_pad..(g + 1) * k_pad];
                    let pg1 = &pb[g * k_pad..(g + 1) * k_pad];
                    let mut co = g * out_per_group;
                    let end = co + out_per_group;
                    while co + 4 <= end {
                        let rows = [
                            row(plan, co, k),
                            row(plan, co + 1, k),
                            row(plan, co + 2, k),
                            row(plan, co + 3, k),
                        ];
                        if pair {
                            let accs = dot4x2(pg0, pg1, 0, rows);
                            for j in 0..4 {
                                output[o0 + co + j] = T::finish(plan, accs[0][j], co + j);
                                output[o0 + os.c + co + j] = T::finish(plan, accs[1][j], co + j);
                            }
                        } else {
                            let accs = dot4(pg0, 0, rows);
                            for j in 0..4 {
                                output[o0 + co + j] = T::finish(plan, accs[j], co + j);
                            }
                        }
                        co += 4;
                    }
                    while co < end {
                        let r = row(plan, co, k);
                        output[o0 + co] = T::finish(plan, dot1(pg0, 0, r), co);
                        if pair {
                            output[o0 + os.c + co] = T::finish(plan, dot1(pg1, 0, r), co);
                        }
                        co += 1;
                    }
                }
                ox += if pair { 2 } else { 1 };
            }
        }
    }
    Ok(())
}

/// Gathers output pixel (b, oy, ox)'s receptive field of every group into `patch`
/// (`[group][tap][channel]`, each group padded to 16), offset by the input zero point; taps
/// outside the input are zero.
#[inline(always)]
fn gather(plan: &Conv2dPlan<'_>, input: &[i8], b: usize, oy: usize, ox: usize, patch: &mut [i16]) {
    let (is, fs, p) = (plan.input, plan.filter, plan.params);
    let k_pad = (fs.h * fs.w * fs.c).div_ceil(16) * 16;
    let zp = plan.input_zero_point;
    for ky in 0..fs.h {
        let iy = (oy * p.stride_h + ky * p.dilation_h) as isize - p.padding.top as isize;
        for kx in 0..fs.w {
            let ix = (ox * p.stride_w + kx * p.dilation_w) as isize - p.padding.left as isize;
            let tap = (ky * fs.w + kx) * fs.c;
            let inside = iy >= 0 && iy < is.h as isize && ix >= 0 && ix < is.w as isize;
            if inside {
                // One contiguous run of all groups' channels.
                let base = is.offset(b, iy as usize, ix as usize, 0);
                let src = &input[base..base + is.c];
                for g in 0..p.groups {
                    let dst = &mut patch[g * k_pad + tap..g * k_pad + tap + fs.c];
                    for (d, &s) in dst.iter_mut().zip(&src[g * fs.c..(g + 1) * fs.c]) {
                        *d = (s as i32 - zp) as i16;
                    }
                }
            } else {
                for g in 0..p.groups {
                    patch[g * k_pad + tap..g * k_pad + tap + fs.c].fill(0);
                }
            }
        }
    }
}

#[inline(always)]
fn row<'a>(plan: &Conv2dPlan<'a>, co: usize, k: usize) -> &'a [i8] {
    &plan.weights[co * k..(co + 1) * k]
}

#[inline(always)]
fn finish(plan: &Conv2dPlan<'_>, acc: i32, co: usize) -> i8 {
    plan.requant.apply_biased(acc, plan.bias, co)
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
                        let wrow = &wt[(ky * fs.w + kx) * cout..(ky * fs.w + kx + 1) * cout];
                        if mult == 1 {
                            // Output channel co reads input channel co: no expansion needed.
                            let zpv = i32x8::splat(zp);
                            for j in 0..full {
                                let r = j * 8..j * 8 + 8;
                                let a = load_i32x8(&acc[r.clone()])
                                    + (widen_i8x8_to_i32(&src[r.clone()]) - zpv)
                                        * load_i32x8(&wrow[r.clone()]);
                                acc[r].copy_from_slice(&a.to_array());
                            }
                            for co in full * 8..cout {
                                acc[co] += (src[co] as i32 - zp) * wrow[co];
                            }
                            continue;
                        }
                        // Output channel ic·mult + j reads input channel ic.
                        for (ic, chunk) in xe.chunks_exact_mut(mult).enumerate() {
                            chunk.fill(src[ic] as i32 - zp);
                        }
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

/// Largest kernel the register-resident depthwise path takes (its tap list lives on the stack).
const MAX_DW_TAPS: usize = 64;

/// Depthwise with channel multiplier 1: eight channels stay in one register across all taps;
/// `(x − zp)` and the weights are i16 (|x − zp| ≤ 255, |w| ≤ 128) and multiply with a widening
/// i16 → i32 product, exact.
fn depthwise_m1(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    let (is, fs, os, p) = (plan.input, plan.filter, plan.output, plan.params);
    let have = scratch.len();
    let taps = fs.h * fs.w;
    let c = fs.n;
    let (wt, _) = take_scratch::<i16>(scratch, taps * c).ok_or_else(|| scratch_err(plan, have))?;
    for co in 0..c {
        for t in 0..taps {
            wt[t * c + co] = plan.weights[co * taps + t] as i16;
        }
    }
    let zp = plan.input_zero_point;
    let full = c / 8;
    for b in 0..os.n {
        for oy in 0..os.h {
            let iy0 = (oy * p.stride_h) as isize - p.padding.top as isize;
            for ox in 0..os.w {
                let ix0 = (ox * p.stride_w) as isize - p.padding.left as isize;
                let ob = os.offset(b, oy, ox, 0);
                // The in-bounds taps of this pixel: (tap index, input offset).
                let mut tap_list = [(0usize, 0usize); MAX_DW_TAPS];
                let mut n_taps = 0;
                for ky in 0..fs.h {
                    let iy = iy0 + (ky * p.dilation_h) as isize;
                    if iy < 0 || iy >= is.h as isize {
                        continue;
                    }
                    for kx in 0..fs.w {
                        let ix = ix0 + (kx * p.dilation_w) as isize;
                        if ix >= 0 && ix < is.w as isize {
                            tap_list[n_taps] =
                                (ky * fs.w + kx, is.offset(b, iy as usize, ix as usize, 0));
                            n_taps += 1;
                        }
                    }
                }
                let tap_list = &tap_list[..n_taps];
                for j in 0..full {
                    let mut acc = i32x8::ZERO;
                    for &(t, base) in tap_list {
                        let mut xa = [0i16; 8];
                        for (d, &s) in xa.iter_mut().zip(&input[base + j * 8..base + j * 8 + 8]) {
                            *d = s as i16 - zp as i16;
                        }
                        let mut wa = [0i16; 8];
                        wa.copy_from_slice(&wt[t * c + j * 8..t * c + j * 8 + 8]);
                        acc += i16x8::from(xa).mul_widen(i16x8::from(wa));
                    }
                    if let Some(bias) = plan.bias {
                        let mut ba = [0i32; 8];
                        ba.copy_from_slice(&bias[j * 8..j * 8 + 8]);
                        acc += i32x8::from(ba);
                    }
                    output[ob + j * 8..ob + j * 8 + 8].copy_from_slice(&requant_x8(
                        &plan.requant,
                        acc,
                        j * 8,
                    ));
                }
                for co in full * 8..c {
                    let mut acc = 0i32;
                    for &(t, base) in tap_list {
                        acc += (input[base + co] as i32 - zp) * wt[t * c + co] as i32;
                    }
                    output[ob + co] = finish(plan, acc, co);
                }
            }
        }
    }
    Ok(())
}
