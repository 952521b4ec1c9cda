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
    chunk_at, dot1, dot4x2, dot_rows, load_i32x8, part, part_mut, requant_x8, take_scratch,
    widen_i8x8_to_i32,
};
use crate::tensor::{check_scratch, Shape4};
use wide::{i16x16, i16x8, i32x8};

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
        // Two output pixels' patches (the micro-kernel runs pixel pairs).
        Some((2 * groups * padded16(taps * filter.c), 0))
    }
}

/// A patch length: `k` rounded up to a multiple of 16, and at least 16 (a chunk size the
/// optimizer can see is non-zero; plans reject `k = 0` anyway).
#[inline(always)]
pub(super) fn padded16(k: usize) -> usize {
    k.div_ceil(16).max(1).saturating_mul(16)
}

/// Fast-path convolution.
///
/// Every access below goes through chunks, `get` or the `simd_util` chunk helpers, so no input
/// can reach a panic: the plan has checked every length, and if one were wrong the loops would
/// stop early instead of reading out of bounds (`firmware/panic_never.sh` proves it for the build).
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
        // AVX-512 builds: sixteen channels per `vpdpwssd` (`depthwise512.rs`).
        #[cfg(all(vnni512, not(feature = "single-rounding")))]
        if super::depthwise512::eval(plan, input, output, scratch) {
            return Ok(());
        }
        // AVX2 builds: eight channels per `vpmaddwd` (`depthwise_avx2.rs`).
        #[cfg(avx2_conv)]
        if super::depthwise_avx2::eval(plan, input, output, scratch) {
            return Ok(());
        }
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
    let k = fs.h * fs.w * fs.c;
    let out_per_group = fs.n.checked_div(p.groups).unwrap_or(0);
    if k == 0 || out_per_group == 0 || os.c == 0 {
        return Err(Error::ZeroDimension);
    }
    let k_pad = padded16(k);
    // AVX2 builds without VNNI: the `vpmaddwd` tile over packed weights (`avx2.rs`).
    #[cfg(avx2_conv)]
    if super::avx2::eval(plan, input, output) {
        return Ok(());
    }
    #[cfg(not(vnni_conv))]
    return rows(plan, input, output, scratch, k_pad);
    // The VNNI tile's epilogue tables (builds with `cfg(vnni_conv)` only), once per call,
    // filled where they lie.
    #[cfg(vnni_conv)]
    {
        let mut tables = super::vnni::Epilogue::uninit();
        // Whether the broadcast tile may read its patches from row windows: the caller gave
        // the windows' optional scratch, and the output is int8 rows of whole tiles.
        let with_windows = plan.scratch_bytes.saturating_add(plan.window_bytes);
        let windows = plan.window_bytes > 0
            && scratch.len() >= with_windows
            && T::TYPE == super::ConvOutput::I8
            && os.w >= super::vnni::PIXELS
            && !cfg!(feature = "single-rounding");
        // Packed weights larger than the tiles' stack buffer go past the windows, where the
        // caller gave that scratch too (`Conv2dPlan::packed_bytes`).
        let packed_scratch =
            windows && plan.packed_bytes > 0 && scratch.len() - with_windows >= plan.packed_bytes;
        let scratch = if packed_scratch {
            // (`windows` says the scratch holds `with_windows` bytes.)
            let (rows_scratch, packed) = scratch.split_at_mut(with_windows.min(scratch.len()));
            tables.use_scratch(packed);
            rows_scratch
        } else {
            scratch
        };
        let int8_out = T::TYPE == super::ConvOutput::I8;
        if !super::vnni::prepare(&mut tables, plan, k, windows, int8_out) {
            return rows(plan, input, output, scratch, k_pad, None);
        }
        // Passes over the output channels: one, unless the VNNI broadcast tile's packed
        // weights hold only a group of them at a time (`vnni::next_pass`); each pass runs every
        // row, the tile writing its group's channels. Pixels the tile leaves to the portable
        // path get all their channels in every pass (the same bytes each time).
        loop {
            rows(plan, input, output, scratch, k_pad, Some(&tables))?;
            if !super::vnni::next_pass(&mut tables, plan, k) {
                return Ok(());
            }
        }
    }
}

/// Every output row of one pass of [`grouped`]: the VNNI tile (when built) takes pixel quads
/// or longer tiles, then pixel pairs, then the odd last pixel. Patch positions past `k` are
/// never read, so the scratch needs no clearing and the two paths can share it.
fn rows<T: ConvOut>(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    output: &mut [T],
    scratch: &mut [u8],
    k_pad: usize,
    #[cfg(vnni_conv)] epilogue: Option<&super::vnni::Epilogue>,
) -> Result<()> {
    let (fs, os, p) = (plan.filter, plan.output, plan.params);
    let k = fs.h * fs.w * fs.c;
    let have = scratch.len();
    let span = p.groups * k_pad;
    let pixel_rows = output.chunks_exact_mut((os.w * os.c).max(1));
    for (r, out_row) in pixel_rows.take(os.n * os.h).enumerate() {
        let (b, oy) = (r / os.h.max(1), r % os.h.max(1));
        #[cfg(vnni_conv)]
        let done = super::vnni::row(plan, input, b, oy, out_row, scratch, k_pad, epilogue);
        #[cfg(not(vnni_conv))]
        let done = 0;
        let (patches, _) =
            take_scratch::<i16>(scratch, 2 * span).ok_or_else(|| scratch_err(plan, have))?;
        let (pa, pb) = patches
            .split_at_mut_checked(span)
            .ok_or_else(|| scratch_err(plan, have))?;
        let rest = part_mut(out_row, done * os.c, (os.w - done.min(os.w)) * os.c);
        let mut pairs = rest.chunks_exact_mut((2 * os.c).max(1));
        for (i, pair) in pairs.by_ref().enumerate() {
            let (o0, o1) = pair.split_at_mut(os.c.min(pair.len()));
            gather(plan, input, b, oy, done + 2 * i, pa);
            gather(plan, input, b, oy, done + 2 * i + 1, pb);
            pixel_pair(plan, k, pa, pb, o0, o1);
        }
        let last = pairs.into_remainder();
        if !last.is_empty() {
            gather(plan, input, b, oy, os.w - 1, pa);
            pixel_one(plan, k, pa, last);
        }
    }
    Ok(())
}

/// Output channels of two pixels from their patches: four weight rows at a time against both
/// patches (`dot4x2`), then the channels left over one row at a time.
#[inline(always)]
fn pixel_pair<T: ConvOut>(
    plan: &Conv2dPlan<'_>,
    k: usize,
    pa: &[i16],
    pb: &[i16],
    o0: &mut [T],
    o1: &mut [T],
) {
    let groups = groups_of(plan, k, pa, o0).zip(groups_of(plan, k, pb, o1));
    for ((pg0, w, og0, co0), (pg1, _, og1, _)) in groups {
        let mut rows = w.chunks_exact(k.max(1));
        let (q0, t0) = og0.as_chunks_mut::<4>();
        let (q1, t1) = og1.as_chunks_mut::<4>();
        let quads = q0.len();
        for (qi, (d0, d1)) in q0.iter_mut().zip(q1).enumerate() {
            let (Some(r0), Some(r1), Some(r2), Some(r3)) =
                (rows.next(), rows.next(), rows.next(), rows.next())
            else {
                break;
            };
            let accs = dot4x2(pg0, pg1, 0, [r0, r1, r2, r3]);
            let co = co0 + 4 * qi;
            for j in 0..4 {
                d0[j] = T::finish(plan, accs[0][j], co + j);
                d1[j] = T::finish(plan, accs[1][j], co + j);
            }
        }
        for (j, ((d0, d1), r)) in t0.iter_mut().zip(t1).zip(rows).enumerate() {
            let co = co0 + 4 * quads + j;
            *d0 = T::finish(plan, dot1(pg0, 0, r), co);
            *d1 = T::finish(plan, dot1(pg1, 0, r), co);
        }
    }
}

/// [`pixel_pair`] for one pixel.
#[inline(always)]
fn pixel_one<T: ConvOut>(plan: &Conv2dPlan<'_>, k: usize, pa: &[i16], o: &mut [T]) {
    for (pg, w, og, co0) in groups_of(plan, k, pa, o) {
        dot_rows(pg, 0, w.chunks_exact(k.max(1)), og, |d, acc, u| {
            *d = T::finish(plan, acc, co0 + u)
        });
    }
}

/// Per group: (its patch, its weight rows, its output channels, its first channel index).
#[inline(always)]
fn groups_of<'p, 'o, 'w, T>(
    plan: &Conv2dPlan<'w>,
    k: usize,
    patch: &'p [i16],
    out: &'o mut [T],
) -> impl Iterator<Item = (&'p [i16], &'w [i8], &'o mut [T], usize)> + use<'p, 'o, 'w, T> {
    let per_group = (plan.filter.n / plan.params.groups.max(1)).max(1);
    let (kp, span, weights) = (padded16(k), per_group * k, plan.weights);
    // Enumerated rather than zipped: a zip of chunk iterators divides by the chunk size in a
    // function LLVM may not inline, which would leave a division-by-zero panic path.
    out.chunks_exact_mut(per_group)
        .enumerate()
        .map(move |(g, og)| {
            let w = part(weights, g * span, span);
            (part(patch, g * kp, kp), w, og, g * per_group)
        })
}

/// Gathers output pixel (b, oy, ox)'s receptive field of every group into `patch`
/// (`[group][tap][channel]`, each group padded to 16), offset by the input zero point; taps
/// outside the input are zero.
#[inline(always)]
pub(super) fn gather(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    b: usize,
    oy: usize,
    ox: usize,
    patch: &mut [i16],
) {
    let zp = plan.input_zero_point;
    gather_into(plan, input, b, oy, ox, patch, 0, |dst, src| {
        for (d, &s) in dst.iter_mut().zip(src) {
            *d = (s as i32 - zp) as i16;
        }
    });
}

/// The patch walk shared by the i16 patches here and the VNNI tile's u8 patches: every tap of
/// output pixel (b, oy, ox), `convert` writing a run of input channels into the patch and
/// `outside` filling the taps where the window leaves the input. Accesses go through `part` /
/// `part_mut` (in bounds by the scratch sizing, panic-free either way).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn gather_into<E: Copy>(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    b: usize,
    oy: usize,
    ox: usize,
    patch: &mut [E],
    outside: E,
    convert: impl Fn(&mut [E], &[i8]),
) {
    let (is, fs, p) = (plan.input, plan.filter, plan.params);
    let k_pad = padded16(fs.h * fs.w * fs.c);
    let cg = fs.c;
    let ix0 = (ox * p.stride_w) as isize - p.padding.left as isize;
    // With one group and no horizontal dilation, a kernel row whose taps are all inside the
    // input is one contiguous run of `kw · cin` bytes in both the input (NHWC) and the patch.
    let whole_rows = p.groups == 1 && p.dilation_w == 1;
    let row_inside = ix0 >= 0 && ix0 as usize + fs.w <= is.w;
    for ky in 0..fs.h {
        let iy = (oy * p.stride_h + ky * p.dilation_h) as isize - p.padding.top as isize;
        let iy_inside = iy >= 0 && iy < is.h as isize;
        if whole_rows && (row_inside || !iy_inside) {
            let dst = part_mut(patch, ky * fs.w * cg, fs.w * cg);
            if iy_inside {
                convert(
                    dst,
                    part(input, is.offset(b, iy as usize, ix0 as usize, 0), fs.w * cg),
                );
            } else {
                dst.fill(outside);
            }
            continue;
        }
        for kx in 0..fs.w {
            let ix = ix0 + (kx * p.dilation_w) as isize;
            let tap = (ky * fs.w + kx) * cg;
            if iy_inside && ix >= 0 && ix < is.w as isize {
                // One contiguous run of all groups' channels.
                let src = part(input, is.offset(b, iy as usize, ix as usize, 0), is.c);
                for g in 0..p.groups {
                    convert(part_mut(patch, g * k_pad + tap, cg), part(src, g * cg, cg));
                }
            } else {
                for g in 0..p.groups {
                    part_mut(patch, g * k_pad + tap, cg).fill(outside);
                }
            }
        }
    }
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
    if taps == 0 || is.c == 0 || cout == 0 {
        return Err(Error::ZeroDimension);
    }
    let mult = (cout / is.c).max(1);
    let (wt, rest) =
        take_scratch::<i32>(scratch, taps * cout).ok_or_else(|| scratch_err(plan, have))?;
    let (acc, rest) = take_scratch::<i32>(rest, cout).ok_or_else(|| scratch_err(plan, have))?;
    let (xe, _) = take_scratch::<i32>(rest, cout).ok_or_else(|| scratch_err(plan, have))?;
    // [co][tap] -> [tap][co], once per call (cout·taps moves against os.h·os.w·cout·taps MACs).
    for (co, taps_of_co) in plan.weights.chunks_exact(taps).enumerate() {
        for (wt_tap, &w) in wt.chunks_exact_mut(cout).zip(taps_of_co) {
            if let Some(d) = wt_tap.get_mut(co) {
                *d = w as i32;
            }
        }
    }
    let zp = plan.input_zero_point;
    let zpv = i32x8::splat(zp);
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
                        let src = part(input, is.offset(b, iy as usize, ix as usize, 0), is.c);
                        let wrow = part(wt, (ky * fs.w + kx) * cout, cout);
                        let (a8, a_tail) = acc.as_chunks_mut::<8>();
                        let (w8, w_tail) = wrow.as_chunks::<8>();
                        if mult == 1 {
                            // Output channel co reads input channel co: no expansion needed.
                            let (s8, s_tail) = src.as_chunks::<8>();
                            for ((a, s), w) in a8.iter_mut().zip(s8).zip(w8) {
                                let sum =
                                    load_i32x8(a) + (widen_i8x8_to_i32(s) - zpv) * load_i32x8(w);
                                *a = sum.to_array();
                            }
                            for ((a, &s), &w) in a_tail.iter_mut().zip(s_tail).zip(w_tail) {
                                *a += (s as i32 - zp) * w;
                            }
                            continue;
                        }
                        // Output channel ic·mult + j reads input channel ic.
                        for (chunk, &s) in xe.chunks_exact_mut(mult).zip(src) {
                            chunk.fill(s as i32 - zp);
                        }
                        let (x8, x_tail) = xe.as_chunks::<8>();
                        for ((a, x), w) in a8.iter_mut().zip(x8).zip(w8) {
                            *a = (load_i32x8(a) + load_i32x8(x) * load_i32x8(w)).to_array();
                        }
                        for ((a, &x), &w) in a_tail.iter_mut().zip(x_tail).zip(w_tail) {
                            *a += x * w;
                        }
                    }
                }
                let out = part_mut(output, os.offset(b, oy, ox, 0), cout);
                for (co, (o, &a)) in out.iter_mut().zip(acc.iter()).enumerate() {
                    *o = finish(plan, a, co);
                }
            }
        }
    }
    Ok(())
}

/// Sign-extends eight int8 values to i16 lanes (one 16-lane widen of the zero-extended bytes,
/// which compiles to a vector sign extension instead of eight scalar inserts).
#[inline(always)]
fn widen8_i16(x: &[i8; 8]) -> i16x8 {
    let mut a = [0i8; 16];
    a[..8].copy_from_slice(x);
    let [lo, _]: [i16x8; 2] = bytemuck::cast(i16x16::from_i8x16(wide::i8x16::from(a)));
    lo
}

/// Largest kernel the register-resident depthwise paths take (their tap list lives on the
/// stack).
pub(super) const MAX_DW_TAPS: usize = 64;

/// The in-bounds taps of the output pixel of batch `b` whose window starts at input `(iy0,
/// ix0)` (possibly outside): `(tap index, the input pixel's first channel)`, in `list`.
pub(super) fn in_bounds_taps<'l>(
    plan: &Conv2dPlan<'_>,
    b: usize,
    (iy0, ix0): (isize, isize),
    list: &'l mut [(usize, usize); MAX_DW_TAPS],
) -> &'l [(usize, usize)] {
    let (is, fs, p) = (plan.input, plan.filter, plan.params);
    let mut n_taps = 0;
    for ky in 0..fs.h {
        let iy = iy0 + (ky * p.dilation_h) as isize;
        if iy < 0 || iy >= is.h as isize {
            continue;
        }
        for kx in 0..fs.w {
            let ix = ix0 + (kx * p.dilation_w) as isize;
            if ix >= 0 && ix < is.w as isize {
                if let Some(slot) = list.get_mut(n_taps) {
                    *slot = (ky * fs.w + kx, is.offset(b, iy as usize, ix as usize, 0));
                    n_taps += 1;
                }
            }
        }
    }
    list.get(..n_taps).unwrap_or(&[])
}

/// The pixel walk of the register-resident depthwise paths (`depthwise512.rs`,
/// `depthwise_avx2.rs`): for every output pixel, `per_pixel(taps, origin, out)` with its
/// in-bounds taps as `(tap index, input offset from origin)` and its `c` output channels. A
/// pixel whose window lies inside the input takes one list built for the call (building each
/// pixel's list tap by tap was a third of the AVX-512 path's samples); a border pixel's list
/// holds absolute offsets, with origin 0.
#[cfg_attr(
    not(any(all(vnni512, not(feature = "single-rounding")), avx2_conv)),
    allow(dead_code)
)]
#[inline(always)]
pub(super) fn depthwise_walk(
    plan: &Conv2dPlan<'_>,
    output: &mut [i8],
    mut per_pixel: impl FnMut(&[(usize, usize)], usize, &mut [i8]),
) {
    let (is, fs, os, p) = (plan.input, plan.filter, plan.output, plan.params);
    let c = fs.n;
    let mut all_taps = [(0usize, 0usize); MAX_DW_TAPS];
    for (t, slot) in all_taps.iter_mut().enumerate().take(fs.h * fs.w) {
        let (ky, kx) = (t / fs.w.max(1), t % fs.w.max(1));
        *slot = (t, (ky * p.dilation_h * is.w + kx * p.dilation_w) * is.c);
    }
    let all_taps = all_taps.get(..fs.h * fs.w).unwrap_or(&[]);
    let span = |k: usize, d: usize| (k - 1) * d + 1;
    let (span_h, span_w) = (span(fs.h, p.dilation_h), span(fs.w, p.dilation_w));
    let mut tap_list = [(0usize, 0usize); MAX_DW_TAPS];
    for b in 0..os.n {
        for oy in 0..os.h {
            let iy0 = (oy * p.stride_h) as isize - p.padding.top as isize;
            for ox in 0..os.w {
                let ix0 = (ox * p.stride_w) as isize - p.padding.left as isize;
                let inside = iy0 >= 0
                    && ix0 >= 0
                    && iy0 as usize + span_h <= is.h
                    && ix0 as usize + span_w <= is.w;
                let (taps_here, origin) = if inside {
                    (all_taps, is.offset(b, iy0 as usize, ix0 as usize, 0))
                } else {
                    (in_bounds_taps(plan, b, (iy0, ix0), &mut tap_list), 0)
                };
                per_pixel(
                    taps_here,
                    origin,
                    part_mut(output, os.offset(b, oy, ox, 0), c),
                );
            }
        }
    }
}

/// The register-resident depthwise paths' weights, `[tap][channel]` i32 taken off the front of
/// `scratch` (the plan's `scratch_bytes` holds them), each lane the weight's zero-extended i16
/// (`w as u16`: the `vpdpwssd` / `vpmaddwd` pair `(w, 0)`); `None` where the path does not
/// take the plan: more than `max_channels` channels or [`MAX_DW_TAPS`] taps, or a scratch too
/// small.
#[cfg_attr(
    not(any(all(vnni512, not(feature = "single-rounding")), avx2_conv)),
    allow(dead_code)
)]
pub(super) fn depthwise_weights_i32<'s>(
    plan: &Conv2dPlan<'_>,
    max_channels: usize,
    scratch: &'s mut [u8],
) -> Option<&'s mut [i32]> {
    let (fs, c) = (plan.filter, plan.filter.n);
    let taps = fs.h * fs.w;
    if c > max_channels || taps > MAX_DW_TAPS || taps == 0 || c == 0 {
        return None;
    }
    let (wt, _) = take_scratch::<i32>(scratch, taps * c)?;
    for (co, taps_of_co) in plan.weights.chunks_exact(taps).enumerate() {
        for (t, &w) in taps_of_co.iter().enumerate() {
            if let Some(d) = wt.get_mut(t * c + co) {
                *d = (w as i16 as u16) as i32;
            }
        }
    }
    Some(wt)
}

/// Channels `c0 .. c0 + out.len()` of one pixel one by one, the reference's arithmetic: the
/// register-resident depthwise paths' last channels past their vectors. `wt` is their
/// `[tap][channel]` i32 weights, each the weight's zero-extended i16.
#[cfg_attr(
    not(any(all(vnni512, not(feature = "single-rounding")), avx2_conv)),
    allow(dead_code)
)]
#[inline(always)]
pub(super) fn depthwise_tail(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    wt: &[i32],
    (taps, origin): (&[(usize, usize)], usize),
    c0: usize,
    out: &mut [i8],
) {
    let (c, zp) = (plan.filter.n, plan.input_zero_point);
    for (i, o) in out.iter_mut().enumerate() {
        let co = c0 + i;
        let mut acc = 0i32;
        for &(tap, rel) in taps {
            let x = input.get(origin + rel + co);
            if let (Some(&x), Some(&w)) = (x, wt.get(tap * c + co)) {
                // (`w` is the weight's zero-extended i16: back to its value.)
                acc += (x as i32 - zp) * (w as u16 as i16) as i32;
            }
        }
        *o = plan.requant.apply_biased(acc, plan.bias, co);
    }
}

/// Depthwise with channel multiplier 1: eight channels stay in one register across all taps;
/// `(x − zp)` and the weights are i16 (|x − zp| ≤ 255, |w| ≤ 128) and multiply with a widening
/// i16 → i32 product, exact.
fn depthwise_m1(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    let (fs, os, p) = (plan.filter, plan.output, plan.params);
    let have = scratch.len();
    let taps = fs.h * fs.w;
    let c = fs.n;
    if taps == 0 || c == 0 {
        return Err(Error::ZeroDimension);
    }
    let (wt, _) = take_scratch::<i16>(scratch, taps * c).ok_or_else(|| scratch_err(plan, have))?;
    for (co, taps_of_co) in plan.weights.chunks_exact(taps).enumerate() {
        for (wt_tap, &w) in wt.chunks_exact_mut(c).zip(taps_of_co) {
            if let Some(d) = wt_tap.get_mut(co) {
                *d = w as i16;
            }
        }
    }
    let zp = plan.input_zero_point;
    let zp16 = i16x8::splat(zp as i16);
    // The in-bounds taps of a pixel: (tap index, input offset); one array for the whole call.
    let mut tap_list = [(0usize, 0usize); MAX_DW_TAPS];
    for b in 0..os.n {
        for oy in 0..os.h {
            let iy0 = (oy * p.stride_h) as isize - p.padding.top as isize;
            for ox in 0..os.w {
                let ix0 = (ox * p.stride_w) as isize - p.padding.left as isize;
                let taps_here = in_bounds_taps(plan, b, (iy0, ix0), &mut tap_list);
                let out = part_mut(output, os.offset(b, oy, ox, 0), c);
                let (o8, o_tail) = out.as_chunks_mut::<8>();
                for (j, o) in o8.iter_mut().enumerate() {
                    let mut acc = i32x8::ZERO;
                    for &(t, base) in taps_here {
                        let x = chunk_at::<8, i8>(input, base + j * 8);
                        let w = chunk_at::<8, i16>(wt, t * c + j * 8);
                        if let (Some(x), Some(w)) = (x, w) {
                            acc += (widen8_i16(x) - zp16).mul_widen(i16x8::from(*w));
                        }
                    }
                    if let Some(bias) = plan.bias.and_then(|b| chunk_at::<8, _>(b, j * 8)) {
                        acc += i32x8::from(*bias);
                    }
                    *o = requant_x8(&plan.requant, acc, j * 8);
                }
                let c0 = 8 * o8.len();
                for (i, o) in o_tail.iter_mut().enumerate() {
                    let co = c0 + i;
                    let mut acc = 0i32;
                    for &(t, base) in taps_here {
                        if let (Some(&x), Some(&w)) = (input.get(base + co), wt.get(t * c + co)) {
                            acc += (x as i32 - zp) * w as i32;
                        }
                    }
                    *o = finish(plan, acc, co);
                }
            }
        }
    }
    Ok(())
}
