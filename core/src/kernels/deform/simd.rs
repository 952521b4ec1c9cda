//! `wide` fast path, bit-identical to [`super::reference`]: the taps are computed once per output
//! pixel and offset group instead of once per use, the modulated samples of eight channels at a
//! time (i32 lanes, the same integer formula), written into an i16 patch laid out like a weight
//! row (`[tap][channel]`), and the weighted sums are the conv kernel's `pmaddwd` dot products,
//! two output pixels by four output channels at a time. Integer sums are exact, so only the
//! order of additions differs.

use super::{DeformPlan, Tap, MAX_DEFORM_TAPS};
use crate::error::{Error, Result};
use crate::kernels::simd_util::{dot1, dot4, dot4x2, take_scratch, widen_i8x8_at};
use crate::tensor::check_scratch;
use wide::i32x8;

/// Fast-path deformable convolution.
pub fn eval(
    plan: &DeformPlan<'_>,
    input: &[i8],
    offsets: &[i16],
    mask: Option<&[u8]>,
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    plan.check_io(input, offsets, mask, output)?;
    check_scratch(scratch.len(), plan.scratch_bytes)?;
    let (fs, os, p) = (plan.filter, plan.output, plan.params);
    let k = plan.taps() * fs.c;
    let k_pad = k.div_ceil(16) * 16;
    let span = p.groups * k_pad;
    let have = scratch.len();
    let (patches, _) = take_scratch::<i16>(scratch, 2 * span).ok_or(Error::ScratchTooSmall {
        needed: plan.scratch_bytes,
        actual: have,
    })?;
    patches.fill(0);
    let (pa, pb) = patches.split_at_mut(span);
    let out_per_group = fs.n / p.groups;
    for b in 0..os.n {
        for oy in 0..os.h {
            let mut ox = 0;
            while ox < os.w {
                let pair = ox + 1 < os.w;
                build_patch(plan, input, offsets, mask, b, oy, ox, pa);
                if pair {
                    build_patch(plan, input, offsets, mask, b, oy, ox + 1, pb);
                }
                let o0 = os.offset(b, oy, ox, 0);
                for g in 0..p.groups {
                    let pg0 = &pa[g * k_pad..(g + 1) * k_pad];
                    let pg1 = &pb[g * k_pad..(g + 1) * k_pad];
                    let row = |co: usize| &plan.weights[co * k..(co + 1) * k];
                    let mut co = g * out_per_group;
                    let end = co + out_per_group;
                    while co + 4 <= end {
                        let rows = [row(co), row(co + 1), row(co + 2), row(co + 3)];
                        if pair {
                            let accs = dot4x2(pg0, pg1, 0, rows);
                            for j in 0..4 {
                                output[o0 + co + j] = plan.finish(accs[0][j], co + j);
                                output[o0 + os.c + co + j] = plan.finish(accs[1][j], co + j);
                            }
                        } else {
                            let accs = dot4(pg0, 0, rows);
                            for j in 0..4 {
                                output[o0 + co + j] = plan.finish(accs[j], co + j);
                            }
                        }
                        co += 4;
                    }
                    while co < end {
                        let r = row(co);
                        output[o0 + co] = plan.finish(dot1(pg0, 0, r), co);
                        if pair {
                            output[o0 + os.c + co] = plan.finish(dot1(pg1, 0, r), co);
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

/// Writes every modulated sample of one output pixel into `patch`: group `g`'s segment starts at
/// `g·k_pad`, and inside it tap `t`, channel `ci` sits at `t·Cg + ci` (the OHWI row order).
#[allow(clippy::too_many_arguments)]
fn build_patch(
    plan: &DeformPlan<'_>,
    input: &[i8],
    offsets: &[i16],
    mask: Option<&[u8]>,
    b: usize,
    oy: usize,
    ox: usize,
    patch: &mut [i16],
) {
    let (is, fs, p) = (plan.input, plan.filter, plan.params);
    let taps = plan.taps();
    let cg = fs.c;
    let k_pad = (taps * cg).div_ceil(16) * 16;
    let cpo = is.c / p.offset_groups;
    let plane = is.h * is.w;
    let zp = i32x8::splat(plan.input_zero_point);
    let half = i32x8::splat(1 << 10);
    let mut tab = [Tap::default(); MAX_DEFORM_TAPS];
    for og in 0..p.offset_groups {
        for i in 0..fs.h {
            for j in 0..fs.w {
                tab[i * fs.w + j] = plan.tap(offsets, mask, b, oy, ox, og, i, j);
            }
        }
        // Channels of this offset group, split where a conv group ends.
        let mut c = og * cpo;
        let c_end = c + cpo;
        while c < c_end {
            let g = c / cg;
            let run_end = c_end.min((g + 1) * cg);
            for (t, tap) in tab.iter().enumerate().take(taps) {
                let dst = &mut patch[g * k_pad + t * cg..];
                let corners: [&[i8]; 4] =
                    core::array::from_fn(|n| &input[(b * plane + tap.pixel[n]) * is.c..]);
                let mut cc = c;
                if tap.weight == [0; 4] {
                    dst[c - g * cg..run_end - g * cg].fill(0);
                    continue;
                }
                while cc + 8 <= run_end {
                    let mut s = i32x8::ZERO;
                    for (corner, &wt) in corners.iter().zip(&tap.weight) {
                        if wt != 0 {
                            let x = widen_i8x8_at(corner, cc) - zp;
                            s += x * i32x8::splat(wt);
                        }
                    }
                    let v: i32x8 = (s + half) >> 11;
                    let v = v.to_array();
                    for (l, &e) in v.iter().enumerate() {
                        dst[cc - g * cg + l] = e as i16;
                    }
                    cc += 8;
                }
                while cc < run_end {
                    dst[cc - g * cg] = plan.sample(input, b, tap, cc) as i16;
                    cc += 1;
                }
            }
            c = run_end;
        }
    }
}
