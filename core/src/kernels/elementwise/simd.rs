//! `wide` fast path: the output is walked in runs (the whole tensor where nothing broadcasts,
//! else channel rows); where both inputs are contiguous along the run eight lanes run the
//! fixed-point pipeline at once with [`mbqm_x8`]; a side broadcast along channels is splatted;
//! the run's tail runs the scalar element.
//!
//! Add: each input's rescaled addend `MBQM((x − zp)·2^20, M_i)` depends on one int8 value, so
//! the 256 of each side are computed once per call by the scalar element's own functions and
//! looked up; only the output `MBQM` runs per element (one multiply of three).

use super::{AddParams, BinaryOp, BinaryPlan};
use crate::error::Result;
use crate::kernels::simd_util::{mbqm_x8, narrow_i8x8, part, part_mut, widen_i8x8_at};
use wide::i32x8;

/// An add's rescaled addends of every int8 value, per input (index `x + 128`).
struct Addends {
    a: [i32; 256],
    b: [i32; 256],
}

impl Addends {
    fn new(p: &AddParams) -> Self {
        use crate::fixed::multiply_by_quantized_multiplier_smaller_than_one as mbqm1;
        let mut t = Addends {
            a: [0; 256],
            b: [0; 256],
        };
        for (i, (a, b)) in t.a.iter_mut().zip(t.b.iter_mut()).enumerate() {
            let x = i as i32 - 128;
            // As `BinaryPlan::element`: |x − zp| ≤ 255, so the shift by 20 cannot overflow.
            *a = mbqm1(
                (p.input1_offset + x) * (1 << p.left_shift),
                p.input1_multiplier,
                p.input1_shift,
            );
            *b = mbqm1(
                (p.input2_offset + x) * (1 << p.left_shift),
                p.input2_multiplier,
                p.input2_shift,
            );
        }
        t
    }
}

/// Eight looked-up addends of `r` from lane `8j` (or its one value splatted).
#[inline(always)]
fn addend_lanes(table: &[i32; 256], r: &[i8], j: usize) -> i32x8 {
    let at = |x: i8| table[(x as i32 + 128) as usize & 255];
    match r {
        [x] => i32x8::splat(at(*x)),
        _ => {
            let mut v = [0i32; 8];
            if let Some(c) = r.get(8 * j..8 * j + 8) {
                for (d, &x) in v.iter_mut().zip(c) {
                    *d = at(x);
                }
            }
            i32x8::from(v)
        }
    }
}

/// Fast-path binary op.
pub fn eval(plan: &BinaryPlan, a: &[i8], b: &[i8], output: &mut [i8]) -> Result<()> {
    plan.check_io(a, b, output)?;
    let (sa, sb, so) = (plan.a, plan.b, plan.output);
    // The addend tables serve the 8-lane add; sixteen AVX-512 lanes need them only for runs
    // with a side broadcast along channels.
    let every_run_full = sa.c == so.c && sb.c == so.c;
    let addends = match plan.op {
        BinaryOp::Add(p) if !(AVX512_LANES && every_run_full) => Some(Addends::new(&p)),
        _ => None,
    };
    if sa == so && sb == so {
        // Nothing broadcast: each tensor is one run.
        run(plan, addends.as_ref(), a, b, output);
        return Ok(());
    }
    let pick = |d: usize, i: usize| if d == 1 { 0 } else { i };
    for n in 0..so.n {
        for y in 0..so.h {
            for x in 0..so.w {
                let ia = sa.offset(pick(sa.n, n), pick(sa.h, y), pick(sa.w, x), 0);
                let ib = sb.offset(pick(sb.n, n), pick(sb.h, y), pick(sb.w, x), 0);
                let out = part_mut(output, so.offset(n, y, x, 0), so.c);
                run(
                    plan,
                    addends.as_ref(),
                    part(a, ia, sa.c),
                    part(b, ib, sb.c),
                    out,
                );
            }
        }
    }
    Ok(())
}

/// One contiguous run of the output; each input is as long as it, or one value broadcast
/// along it.
#[inline(always)]
fn run(plan: &BinaryPlan, addends: Option<&Addends>, ra: &[i8], rb: &[i8], out: &mut [i8]) {
    if ra.len() == out.len() && rb.len() == out.len() {
        return full_run(plan, addends, ra, rb, out);
    }
    let lanes = |r: &[i8], j: usize| -> i32x8 {
        match r {
            [x] => i32x8::splat(*x as i32),
            _ => widen_i8x8_at(r, j * 8),
        }
    };
    let (o8, o_tail) = out.as_chunks_mut::<8>();
    let full = o8.len();
    for (j, o) in o8.iter_mut().enumerate() {
        let v = match (addends, plan.op) {
            (Some(t), BinaryOp::Add(p)) => {
                let sum = addend_lanes(&t.a, ra, j) + addend_lanes(&t.b, rb, j);
                let raw = mbqm_x8(sum, p.output_multiplier, p.output_shift)
                    + i32x8::splat(p.output_offset);
                raw.max(i32x8::splat(plan.act_min))
                    .min(i32x8::splat(plan.act_max))
            }
            _ => lanes_op(plan, lanes(ra, j), lanes(rb, j)),
        };
        *o = narrow_i8x8(v);
    }
    // A side of length 1 is broadcast along the run; `get` keeps the tail in bounds.
    let pick = |d: usize, i: usize| if d == 1 { 0 } else { i };
    let at = |r: &[i8], k: usize| r.get(pick(r.len(), k)).copied().unwrap_or(0);
    for (i, o) in o_tail.iter_mut().enumerate() {
        let k = full * 8 + i;
        *o = plan.element(at(ra, k), at(rb, k));
    }
}

/// Whether runs with both inputs full take [`super::avx512`]'s sixteen lanes.
const AVX512_LANES: bool = cfg!(avx512_elementwise);

/// A run with both inputs as long as the output, on sixteen AVX-512 lanes (no tables).
#[cfg(avx512_elementwise)]
#[inline(always)]
fn full_run(plan: &BinaryPlan, _: Option<&Addends>, ra: &[i8], rb: &[i8], out: &mut [i8]) {
    super::avx512::run_full(plan, ra, rb, out)
}

/// The 8-lane `wide` runs with both inputs full (builds without [`AVX512_LANES`]).
#[cfg(not(avx512_elementwise))]
mod wide_full {
    use super::{lanes_op, AddParams, Addends, BinaryOp, BinaryPlan};
    use crate::kernels::simd_util::{mbqm_x8, narrow_i8x16, widen_i8x16_to_i32};
    use wide::i32x8;

    /// A run with both inputs as long as the output, on `wide` lanes (add from the tables).
    #[inline(always)]
    pub(super) fn full_run(
        plan: &BinaryPlan,
        addends: Option<&Addends>,
        ra: &[i8],
        rb: &[i8],
        out: &mut [i8],
    ) {
        match (addends, plan.op) {
            (Some(table), BinaryOp::Add(p)) => {
                run_full(plan, ra, rb, out, LookedUpAdd { table, p })
            }
            _ => run_full(plan, ra, rb, out, ScalarOpLanes(plan)),
        }
    }

    /// Sixteen unclamped results of a binary op from sixteen values of each input. A trait rather
    /// than a closure: closures cannot be marked `#[inline(always)]`, and LLVM left the closure a
    /// call per chunk (86 % of the samples).
    trait ChunkOp {
        fn lanes(&self, a: &[i8; 16], b: &[i8; 16]) -> [i32x8; 2];
    }

    /// Add with the per-input addend tables: one `MBQM` per value.
    struct LookedUpAdd<'t> {
        table: &'t Addends,
        p: AddParams,
    }

    impl ChunkOp for LookedUpAdd<'_> {
        #[inline(always)]
        fn lanes(&self, a: &[i8; 16], b: &[i8; 16]) -> [i32x8; 2] {
            // Written out, not `[0, 1].map(..)` or `v.map(..)`: LLVM left those closures calls
            // (61 % of the add bench's samples in `call_mut`, 759 µs for 480 000 values).
            #[inline(always)]
            fn look_up(table: &[i32; 256], v: &[i8]) -> i32x8 {
                let mut lanes = [0i32; 8];
                for (d, &x) in lanes.iter_mut().zip(v) {
                    *d = table[usize::from(x as u8 ^ 0x80)];
                }
                i32x8::from(lanes)
            }
            let (p, t) = (&self.p, self.table);
            let (a_lo, a_hi) = a.split_at(8);
            let (b_lo, b_hi) = b.split_at(8);
            let out = |sum: i32x8| {
                mbqm_x8(sum, p.output_multiplier, p.output_shift) + i32x8::splat(p.output_offset)
            };
            [
                out(look_up(&t.a, a_lo) + look_up(&t.b, b_lo)),
                out(look_up(&t.a, a_hi) + look_up(&t.b, b_hi)),
            ]
        }
    }

    /// Any op through [`lanes_op`] (mul, and add without tables).
    struct ScalarOpLanes<'p>(&'p BinaryPlan);

    impl ChunkOp for ScalarOpLanes<'_> {
        #[inline(always)]
        fn lanes(&self, a: &[i8; 16], b: &[i8; 16]) -> [i32x8; 2] {
            let ([a0, a1], [b0, b1]) = (widen_i8x16_to_i32(a), widen_i8x16_to_i32(b));
            [lanes_op(self.0, a0, b0), lanes_op(self.0, a1, b1)]
        }
    }

    /// A run where both inputs are as long as the output: fixed-size chunks of all three, sixteen
    /// values at a time, clamped here; the tail runs the scalar element.
    #[inline(always)]
    fn run_full(plan: &BinaryPlan, a: &[i8], b: &[i8], out: &mut [i8], op: impl ChunkOp) {
        let (lo, hi) = (i32x8::splat(plan.act_min), i32x8::splat(plan.act_max));
        let (a16, _) = a.as_chunks::<16>();
        let (b16, _) = b.as_chunks::<16>();
        let (o16, o_tail) = out.as_chunks_mut::<16>();
        for ((o, x), y) in o16.iter_mut().zip(a16).zip(b16) {
            let [v0, v1] = op.lanes(x, y);
            *o = narrow_i8x16(v0.max(lo).min(hi), v1.max(lo).min(hi));
        }
        let done = 16 * o16.len();
        let (ta, tb) = (a.get(done..).unwrap_or(&[]), b.get(done..).unwrap_or(&[]));
        for ((o, &x), &y) in o_tail.iter_mut().zip(ta).zip(tb) {
            *o = plan.element(x, y);
        }
    }
}

#[cfg(not(avx512_elementwise))]
use wide_full::full_run;

#[inline(always)]
fn lanes_op(plan: &BinaryPlan, x1: i32x8, x2: i32x8) -> i32x8 {
    let raw = match plan.op {
        BinaryOp::Add(p) => {
            let a = (x1 + i32x8::splat(p.input1_offset)) << p.left_shift;
            let b = (x2 + i32x8::splat(p.input2_offset)) << p.left_shift;
            let a = mbqm_x8(a, p.input1_multiplier, p.input1_shift);
            let b = mbqm_x8(b, p.input2_multiplier, p.input2_shift);
            mbqm_x8(a + b, p.output_multiplier, p.output_shift) + i32x8::splat(p.output_offset)
        }
        BinaryOp::Mul(p) => {
            let prod = (x1 + i32x8::splat(p.input1_offset)) * (x2 + i32x8::splat(p.input2_offset));
            mbqm_x8(prod, p.output_multiplier, p.output_shift) + i32x8::splat(p.output_offset)
        }
    };
    raw.max(i32x8::splat(plan.act_min))
        .min(i32x8::splat(plan.act_max))
}
