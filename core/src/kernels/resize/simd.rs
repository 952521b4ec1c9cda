//! `wide` fast path, bit-identical to the reference.
//!
//! Bilinear is evaluated separably, which is exact in integers: with `a = 1024 − dx`,
//! `b = 1024 − dy`, the reference's `v00·b·a + v10·dy·a + v01·b·dx + v11·dy·dx` equals
//! `b·H(y0) + dy·H(y1)` where `H(r) = a·v(r, x0) + dx·v(r, x1)` is one source row interpolated
//! horizontally (`|H| ≤ 128·1024`, the sum ≤ 2^27 as in the module bound). `H` rows are built
//! once per source row into two stack segments of [`SEGMENT`] values (pixels × channels of one
//! column strip) and reused by every output row that reads them (two or more for upsampling);
//! each output value is then two i32 multiplies over contiguous lanes, for any channel count.
//! Nearest copies channel runs.

use super::{round_20, ResizeMethod, ResizePlan};
use crate::error::Result;
use crate::kernels::simd_util::{load_i32x8, narrow_i8x16, part, part_mut};
use crate::tensor::Shape4;
use wide::{i32x8, CmpLt};

/// i32 values of one horizontally interpolated row segment (4 KiB; two live on the stack).
const SEGMENT: usize = 1024;

/// Pixels per column strip at most, so the strip's column coordinates fit a small stack table.
const STRIP_PIXELS: usize = 256;

/// One output column's horizontal source: offsets of its corners' first channel in a source
/// row (`x · c + c0`) and the fraction in 1/1024.
#[derive(Clone, Copy, Default)]
struct Column {
    lo: usize,
    hi: usize,
    dx: i32,
}

/// Fast-path resize.
pub fn eval(plan: &ResizePlan, input: &[i8], output: &mut [i8]) -> Result<()> {
    plan.check_io(input, output)?;
    match plan.method {
        ResizeMethod::Nearest => nearest(plan, input, output),
        ResizeMethod::Bilinear => bilinear(plan, input, output),
    }
    Ok(())
}

fn nearest(plan: &ResizePlan, input: &[i8], output: &mut [i8]) {
    let (is, os) = (plan.input, plan.output);
    let c = os.c;
    for b in 0..os.n {
        for y in 0..os.h {
            let iy = plan.nearest(y, is.h, os.h);
            for x in 0..os.w {
                let ix = plan.nearest(x, is.w, os.w);
                let src = part(input, is.offset(b, iy, ix, 0), c);
                // A zip, not `copy_from_slice`: no length-mismatch panic path.
                for (d, &s) in part_mut(output, os.offset(b, y, x, 0), c)
                    .iter_mut()
                    .zip(src)
                {
                    *d = s;
                }
            }
        }
    }
}

/// A column strip: channels `c0..c0 + cn` of output pixels `x0..x0 + xn`.
#[derive(Clone, Copy)]
struct Strip {
    b: usize,
    c0: usize,
    cn: usize,
    x0: usize,
    xn: usize,
}

fn bilinear(plan: &ResizePlan, input: &[i8], output: &mut [i8]) {
    let os = plan.output;
    // Channels per strip (all of them unless one pixel's channels exceed a segment), then as
    // many pixels as fill a segment. At least 1 (the plan has no zero dimension; its fields are
    // public, so the step must not rely on it).
    let cn_max = os.c.clamp(1, SEGMENT);
    let xn_max = (SEGMENT / cn_max).min(STRIP_PIXELS);
    let mut rows = [[0i32; SEGMENT]; 2];
    let mut columns = [Column::default(); STRIP_PIXELS];
    for b in 0..os.n {
        for c0 in (0..os.c).step_by(cn_max) {
            let cn = cn_max.min(os.c - c0);
            for x0 in (0..os.w).step_by(xn_max) {
                let xn = xn_max.min(os.w - x0);
                for (i, col) in columns[..xn].iter_mut().enumerate() {
                    let l = plan.lerp_x(x0 + i);
                    let dx = l.pos - (1 << 10) * l.lo as i32;
                    *col = Column {
                        lo: l.lo * os.c + c0,
                        hi: l.hi * os.c + c0,
                        dx,
                    };
                }
                let strip = Strip { b, c0, cn, x0, xn };
                let columns = columns.get(..xn).unwrap_or(&[]);
                strip_rows(plan, input, output, strip, columns, &mut rows);
            }
        }
    }
}

/// Every output row of one strip, with the two cached `H` segments.
fn strip_rows(
    plan: &ResizePlan,
    input: &[i8],
    output: &mut [i8],
    s: Strip,
    columns: &[Column],
    rows: &mut [[i32; SEGMENT]; 2],
) {
    let (is, os) = (plan.input, plan.output);
    let len = s.xn * s.cn;
    // Source row held by each segment (none yet).
    let mut held = [usize::MAX; 2];
    for y in 0..os.h {
        let ly = plan.lerp_y(y);
        let slot_lo = match held.iter().position(|&r| r == ly.lo) {
            Some(slot) => slot,
            None => {
                // Keep the segment that holds the other needed row.
                let slot = usize::from(held[0] == ly.hi);
                interpolate_row(input, is, s, ly.lo, columns, segment(rows, slot, len));
                held[slot] = ly.lo;
                slot
            }
        };
        let slot_hi = match held.iter().position(|&r| r == ly.hi) {
            Some(slot) => slot,
            None => {
                let slot = 1 - slot_lo;
                interpolate_row(input, is, s, ly.hi, columns, segment(rows, slot, len));
                held[slot] = ly.hi;
                slot
            }
        };
        let dy = ly.pos - (1 << 10) * ly.lo as i32;
        let [h_lo, h_hi] = [slot_lo, slot_hi].map(|slot| rows[slot & 1].get(..len).unwrap_or(&[]));
        if s.cn == os.c {
            // Whole pixels: the strip's output is one contiguous run.
            let out = part_mut(output, os.offset(s.b, y, s.x0, 0), len);
            blend_rows(h_lo, h_hi, dy, out);
        } else {
            for i in 0..s.xn {
                let out = part_mut(output, os.offset(s.b, y, s.x0 + i, s.c0), s.cn);
                let run = i * s.cn..(i + 1) * s.cn;
                let lo = h_lo.get(run.clone()).unwrap_or(&[]);
                blend_rows(lo, h_hi.get(run).unwrap_or(&[]), dy, out);
            }
        }
    }
}

/// The first `len` values of segment `slot` (empty if `len` exceeded a segment, which the
/// strip sizes rule out).
fn segment(rows: &mut [[i32; SEGMENT]; 2], slot: usize, len: usize) -> &mut [i32] {
    rows[slot & 1].get_mut(..len).unwrap_or(&mut [])
}

/// `H(r)` of one strip: `(1024 − dx)·v(r, x0) + dx·v(r, x1)` for each pixel's channels.
fn interpolate_row(
    input: &[i8],
    is: Shape4,
    s: Strip,
    r: usize,
    columns: &[Column],
    h: &mut [i32],
) {
    let row = part(input, is.offset(s.b, r, 0, 0), is.w * is.c);
    // Up to eight channels (then a strip is whole pixels), a fixed-size body per pixel.
    match s.cn {
        1 => interpolate_fixed::<1>(row, columns, h),
        2 => interpolate_fixed::<2>(row, columns, h),
        3 => interpolate_fixed::<3>(row, columns, h),
        4 => interpolate_fixed::<4>(row, columns, h),
        5 => interpolate_fixed::<5>(row, columns, h),
        6 => interpolate_fixed::<6>(row, columns, h),
        7 => interpolate_fixed::<7>(row, columns, h),
        8 => interpolate_fixed::<8>(row, columns, h),
        cn => {
            for (col, dst) in columns.iter().zip(h.chunks_exact_mut(cn.max(1))) {
                let (lo, hi) = (part(row, col.lo, cn), part(row, col.hi, cn));
                let (wl, wh) = ((1 << 10) - col.dx, col.dx);
                for ((d, &a), &b) in dst.iter_mut().zip(lo).zip(hi) {
                    *d = wl * a as i32 + wh * b as i32;
                }
            }
        }
    }
}

/// [`interpolate_row`] for `N` channels (a missing corner, never the case for the plan's
/// coordinates, leaves its values as they were instead of panicking).
#[inline(always)]
fn interpolate_fixed<const N: usize>(row: &[i8], columns: &[Column], h: &mut [i32]) {
    let corner = |at: usize| row.get(at..).and_then(|r| r.first_chunk::<N>());
    for (col, dst) in columns.iter().zip(h.as_chunks_mut::<N>().0) {
        if let (Some(lo), Some(hi)) = (corner(col.lo), corner(col.hi)) {
            let (wl, wh) = ((1 << 10) - col.dx, col.dx);
            for k in 0..N {
                dst[k] = wl * lo[k] as i32 + wh * hi[k] as i32;
            }
        }
    }
}

/// `round_20((1024 − dy)·H(y0) + dy·H(y1))` over a run, sixteen lanes at a time.
fn blend_rows(h_lo: &[i32], h_hi: &[i32], dy: i32, out: &mut [i8]) {
    let (wl, wh) = (i32x8::splat((1 << 10) - dy), i32x8::splat(dy));
    // Pairs of eight-lane arrays: fixed-size all the way, so no bounds checks.
    let (lo16, _) = h_lo.as_chunks::<8>().0.as_chunks::<2>();
    let (hi16, _) = h_hi.as_chunks::<8>().0.as_chunks::<2>();
    let (out16, out_tail) = out.as_chunks_mut::<16>();
    let lanes = |l: &[i32; 8], h: &[i32; 8]| round_20_x8(load_i32x8(l) * wl + load_i32x8(h) * wh);
    for ((o, [l0, l1]), [h0, h1]) in out16.iter_mut().zip(lo16).zip(hi16) {
        *o = narrow_i8x16(lanes(l0, h0), lanes(l1, h1));
    }
    let done = 16 * out16.len();
    let (wl, wh) = ((1 << 10) - dy, dy);
    let tails = h_lo
        .get(done..)
        .unwrap_or(&[])
        .iter()
        .zip(h_hi.get(done..).unwrap_or(&[]));
    for (o, (&l, &h)) in out_tail.iter_mut().zip(tails) {
        *o = round_20(wl * l + wh * h);
    }
}

/// [`round_20`] on eight lanes before its clamp (the saturating pack of [`narrow_i8x16`] is that
/// clamp). Half away from zero is the magnitude rounded half up with the sign put back
/// (`|sum| ≤ 2^27`, so the magnitude cannot overflow).
#[inline(always)]
fn round_20_x8(sum: i32x8) -> i32x8 {
    if cfg!(feature = "single-rounding") {
        (sum + i32x8::splat(1 << 19)) >> 20
    } else {
        let negative = sum.cmp_lt(i32x8::ZERO);
        let magnitude = (sum.abs() + i32x8::splat(1 << 19)) >> 20;
        (magnitude ^ negative) - negative
    }
}
