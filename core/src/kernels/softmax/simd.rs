//! `wide` fast path, bit-identical to [`super::reference`]: the same gemmlowp fixed-point
//! formulas on eight lanes (exp's Taylor polynomial and barrel shifter, the rounding shifts, the
//! output scaling); the row max and the sum of exponentials are exact integer reductions, so
//! their order does not matter.

use super::{check_io, SoftmaxInput, SoftmaxPlan, INT8_ACCUMULATION_BITS};
use crate::error::Result;
use crate::fixed_math::{get_reciprocal, EXP_BARREL, EXP_MINUS_ONE_EIGHTH, ONE_THIRD};
#[cfg(not(all(target_arch = "x86_64", target_feature = "avx512f")))]
use crate::kernels::simd_util::score_diff_lanes;
use crate::kernels::simd_util::{rounding_divide_by_pot_x8 as rdbp, srdhm_lanes as srdhm};
#[cfg(not(all(target_arch = "x86_64", target_feature = "avx512f")))]
use wide::CmpLt;
use wide::{i32x8, CmpEq};

/// exp on Q5.26 inputs ≤ 0, Q0.31 out: `fixed_math::exp_on_negative_values(·, 5)` on lanes.
#[inline(always)]
fn exp_x8(a: i32x8) -> i32x8 {
    let one_quarter = i32x8::splat(1 << 24);
    let amq = (a & i32x8::splat((1 << 24) - 1)) - one_quarter;
    // Rescale Q5 → Q0: ×32, which cannot saturate for values in [−1/4, 0).
    let x = (amq << 5) + i32x8::splat(1 << 28);
    let x2 = srdhm(x, x);
    let x3 = srdhm(x2, x);
    let x4 = srdhm(x2, x2);
    let poly = rdbp(srdhm(rdbp(x4, 2) + x3, i32x8::splat(ONE_THIRD)) + x2, 1);
    let c = i32x8::splat(EXP_MINUS_ONE_EIGHTH);
    let mut r = c + srdhm(c, x + poly);
    let rem = amq - a;
    for (k, m) in EXP_BARREL {
        let bit_clear = (rem & i32x8::splat(1 << (26 + k))).cmp_eq(i32x8::ZERO);
        r = bit_clear.blend(r, srdhm(r, i32x8::splat(m)));
    }
    a.cmp_eq(i32x8::ZERO).blend(i32x8::splat(i32::MAX), r)
}

/// Eight differences `x − max` from `c` on (`i64::MIN`, i.e. dropped, past the end).
#[inline(always)]
fn diffs<T: Copy + Into<i64>>(x: &[T], c: usize, max: i64) -> [i64; 8] {
    let mut d = [i64::MIN; 8];
    for (l, v) in x.get(c..).unwrap_or(&[]).iter().take(8).enumerate() {
        d[l] = (*v).into() - max;
    }
    d
}

/// Scaled differences of eight lanes and the mask of lanes that count.
#[inline(always)]
fn scaled(plan: &SoftmaxPlan, d: [i64; 8]) -> (i32x8, i32x8) {
    let mut v = [0i32; 8];
    let mut keep = [0i32; 8];
    for l in 0..8 {
        if d[l] >= plan.diff_min {
            v[l] = match plan.input {
                SoftmaxInput::Int8 => d[l] as i32,
                SoftmaxInput::Scores => plan.scaled_score_diff(d[l]),
            };
            keep[l] = -1;
        }
    }
    let v = i32x8::from(v);
    let s = match plan.input {
        SoftmaxInput::Int8 => srdhm(v << plan.shift, i32x8::splat(plan.multiplier)),
        SoftmaxInput::Scores => v,
    };
    (s, i32x8::from(keep))
}

/// `(scale, bits_over_unit)` of the reciprocal of a row's sum of exponentials.
fn reciprocal<T: Copy + Into<i64>>(plan: &SoftmaxPlan, x: &[T], max: i64) -> (i32, i32) {
    let mut sum = i32x8::ZERO;
    let mut exact: i64 = 0;
    let mut c = 0;
    while c < x.len() {
        let (s, keep) = scaled(plan, diffs(x, c, max));
        let e = exp_x8(s) & keep;
        match plan.input {
            SoftmaxInput::Int8 => sum += rdbp(e, INT8_ACCUMULATION_BITS),
            SoftmaxInput::Scores => exact += e.to_array().iter().map(|&v| v as i64).sum::<i64>(),
        }
        c += 8;
    }
    match plan.input {
        SoftmaxInput::Int8 => {
            let total = sum.to_array().iter().fold(0i32, |a, &b| a.wrapping_add(b));
            get_reciprocal(total, INT8_ACCUMULATION_BITS)
        }
        SoftmaxInput::Scores => SoftmaxPlan::score_reciprocal(exact),
    }
}

/// An int8 plan's exponentials of every difference `x − max ∈ −255..=0`: TFLite's int8 rows
/// take at most 256 distinct differences, so each is computed once per call (by the same
/// lanes) and the rows look them up. Entry `i` is the reference's `exp(scaled_diff(−i))`, 0
/// where `−i < diff_min` (a dropped element then adds 0 to the sum and outputs −128, exactly
/// as the reference's skip does: `RDBP(SRDHM(scale, 0), ·) − 128 = −128`), and `acc[i]` its
/// Q12.19 summand `Rescale<12>`.
struct Int8Exps {
    exp: [i32; 256],
    acc: [i32; 256],
}

impl Int8Exps {
    fn new(plan: &SoftmaxPlan) -> Self {
        let mut t = Int8Exps {
            exp: [0; 256],
            acc: [0; 256],
        };
        let (e8, _) = t.exp.as_chunks_mut::<8>();
        let (a8, _) = t.acc.as_chunks_mut::<8>();
        for (j, (e, a)) in e8.iter_mut().zip(a8).enumerate() {
            let d: [i64; 8] = core::array::from_fn(|l| -((8 * j + l) as i64));
            let (s, keep) = scaled(plan, d);
            let v = exp_x8(s) & keep;
            *e = v.to_array();
            *a = rdbp(v, INT8_ACCUMULATION_BITS).to_array();
        }
        t
    }
}

fn row_i8(exps: &Int8Exps, x: &[i8], out: &mut [i8]) {
    let max = *x.iter().max().unwrap_or(&0) as i32;
    // `max − v ∈ 0..=255` for every element of the row (the mask only restates it). The Q12.19
    // sum wraps as the reference's does; wrapping sums do not depend on their order.
    let at = |v: i8| ((max - v as i32) & 255) as usize;
    let sum = x.iter().fold(0i32, |s, &v| s.wrapping_add(exps.acc[at(v)]));
    let (scale, bits) = get_reciprocal(sum, INT8_ACCUMULATION_BITS);
    let exponent = bits + 31 - 8;
    if exponent > 31 {
        // See `SoftmaxPlan::output`: every probability is below 1/512.
        out.fill(-128);
        return;
    }
    let scale = i32x8::splat(scale);
    for (o, c) in out.chunks_mut(8).zip(x.chunks(8)) {
        let mut e = [0i32; 8];
        for (e, &v) in e.iter_mut().zip(c) {
            *e = exps.exp[at(v)];
        }
        let p = rdbp(srdhm(scale, i32x8::from(e)), exponent) - i32x8::splat(128);
        let p = p.max(i32x8::splat(-128)).min(i32x8::splat(127));
        for (d, &v) in o.iter_mut().zip(&p.to_array()) {
            *d = v as i8;
        }
    }
}

fn row_u16(plan: &SoftmaxPlan, x: &[i32], out: &mut [u16]) {
    let max = *x.iter().max().unwrap_or(&0) as i64;
    let (scale, bits) = reciprocal(plan, x, max);
    let exponent = bits + 31 - 16;
    if exponent > 31 {
        out.fill(0);
        return;
    }
    for (j, o) in out.chunks_mut(8).enumerate() {
        let (s, keep) = scaled(plan, diffs(x, 8 * j, max));
        let p = rdbp(srdhm(i32x8::splat(scale), exp_x8(s)), exponent);
        let p = (p & keep).max(i32x8::ZERO).min(i32x8::splat(65535));
        for (d, &v) in o.iter_mut().zip(&p.to_array()) {
            *d = v as u16;
        }
    }
}

/// Fast-path int8 softmax.
pub fn eval(plan: &SoftmaxPlan, input: &[i8], output: &mut [i8]) -> Result<()> {
    check_io(plan, SoftmaxInput::Int8, input.len(), output.len())?;
    // `max(1)`: the plan has depth ≥ 1; a chunk size the optimizer sees is non-zero.
    let d = plan.depth.max(1);
    let exps = Int8Exps::new(plan);
    for (x, y) in input.chunks_exact(d).zip(output.chunks_exact_mut(d)) {
        row_i8(&exps, x, y);
    }
    Ok(())
}

/// Fast-path softmax of i32 score rows into u16 probabilities.
pub fn eval_scores(plan: &SoftmaxPlan, scores: &[i32], output: &mut [u16]) -> Result<()> {
    check_io(plan, SoftmaxInput::Scores, scores.len(), output.len())?;
    let d = plan.depth.max(1);
    for (x, y) in scores.chunks_exact(d).zip(output.chunks_exact_mut(d)) {
        row_u16(plan, x, y);
    }
    Ok(())
}

/// [`eval_scores`] on a scratch row it may overwrite: the first pass stores each exponential in
/// place of its score, so the second pass only scales them (the exponential is computed once per
/// element instead of twice). Bit-identical to [`eval_scores`]: a dropped lane stores 0, whose
/// scaled value is 0, exactly what the mask gives there.
pub fn eval_scores_in_place(
    plan: &SoftmaxPlan,
    scores: &mut [i32],
    output: &mut [u16],
) -> Result<()> {
    check_io(plan, SoftmaxInput::Scores, scores.len(), output.len())?;
    let d = plan.depth.max(1);
    for (x, y) in scores.chunks_exact_mut(d).zip(output.chunks_exact_mut(d)) {
        row_u16_in_place(plan, x, y, None);
    }
    Ok(())
}

fn row_u16_in_place(
    plan: &SoftmaxPlan,
    x: &mut [i32],
    out: &mut [u16],
    table: Option<&mut ExpTable<'_>>,
) {
    let max = x.iter().copied().max().unwrap_or(0);
    // (Only the table's reach reads the minimum.)
    let min = match table {
        Some(_) => x.iter().copied().min().unwrap_or(max),
        None => max,
    };
    row_u16_in_place_of(plan, x, out, table, (max, min));
}

/// The first half of a score row's softmax, for a row whose maximum and minimum the caller
/// already has (`(max, min)`; the AMX attention takes them while it writes the row): each score
/// replaced in place by its exponential (0 where dropped; looked up in `table` where it reaches,
/// extended as needed), and their exact sum returned, from which
/// [`SoftmaxPlan::score_reciprocal`] gives the row's reciprocal. With a range that is not the
/// row's the result is not the reference's (no read leaves the table:
/// `exponentials_from_table` bounds every index).
pub(crate) fn score_row_exponentials(
    plan: &SoftmaxPlan,
    table: Option<&mut ExpTable<'_>>,
    x: &mut [i32],
    (max, min): (i32, i32),
) -> i64 {
    // Lanes count where `s − max ≥ diff_min`, i.e. `s ≥ max + diff_min` (clamped: below
    // i32::MIN every score counts). On those lanes `s − max` is exact in i32 (|d| ≤ |diff_min|).
    let threshold = (max as i64 + plan.diff_min).max(i32::MIN as i64) as i32;
    let looked_up = table.and_then(|t| {
        // Every score is ≥ the row's minimum, so keeping `s ≥ max(min, threshold)` keeps the
        // same scores, and the table needs only `max − that + 1` entries.
        let lowest = min.max(threshold);
        let entries = t.reach((max as i64 - lowest as i64) as usize + 1);
        exponentials_from_table(x, max, lowest, entries)
    });
    looked_up.unwrap_or_else(|| {
        exponentials_in_place(x, max, threshold, plan.multiplier, 31 - plan.shift)
    })
}

fn row_u16_in_place_of(
    plan: &SoftmaxPlan,
    x: &mut [i32],
    out: &mut [u16],
    table: Option<&mut ExpTable<'_>>,
    range: (i32, i32),
) {
    let exact = score_row_exponentials(plan, table, x, range);
    let (scale, bits) = SoftmaxPlan::score_reciprocal(exact);
    let exponent = bits + 31 - 16;
    if exponent > 31 {
        out.fill(0);
        return;
    }
    probabilities(x, out, scale, exponent);
}

/// A score plan's exponential table, filled as far as the rows need:
/// `entries[i] = exp(scaled_score_diff(−i))` for `i < filled`, at most
/// [`SoftmaxPlan::exp_table_len`] entries (every difference that counts). A row whose kept
/// differences reach past `filled` extends it first, so a call pays one exponential per
/// difference it meets (at most the table's length) and then one look-up per score.
///
/// The table depends on the plan's scaling only (`multiplier`, `shift`, `diff_min`), which it
/// records: a caller may keep one across calls — and across plans with the same scaling — so
/// that only the first call fills it ([`ExpTable::serves`] says which plans it serves).
#[derive(Debug)]
pub struct ExpTable<'t> {
    entries: &'t mut [i32],
    filled: usize,
    /// The scaling the entries were computed for: `(multiplier, shift, diff_min)`.
    scaling: (i32, i32, i64),
}

impl<'t> ExpTable<'t> {
    /// An empty table over `entries`, which must be exactly the plan's
    /// [`SoftmaxPlan::exp_table_len`] (any contents: nothing is read before it is written).
    pub fn new(plan: &SoftmaxPlan, entries: &'t mut [i32]) -> Result<Self> {
        Self::resume(plan, entries, 0)
    }

    /// A table over `entries` whose first `filled` entries a table of a plan with this
    /// plan's scaling already filled (the interpreter's persistent tables, which keep the count
    /// between invokes): the caller vouches for them.
    pub(crate) fn resume(
        plan: &SoftmaxPlan,
        entries: &'t mut [i32],
        filled: usize,
    ) -> Result<Self> {
        if plan.input != SoftmaxInput::Scores || entries.len() != plan.exp_table_len() {
            return Err(crate::error::Error::ShapeMismatch);
        }
        Ok(ExpTable {
            filled: filled.min(entries.len()),
            entries,
            scaling: (plan.multiplier, plan.shift, plan.diff_min),
        })
    }

    /// Entries filled so far.
    pub fn filled(&self) -> usize {
        self.filled
    }

    /// Whether this table holds `plan`'s exponentials: a score plan with the scaling it was
    /// made for (the rows and their length may differ).
    pub fn serves(&self, plan: &SoftmaxPlan) -> bool {
        plan.input == SoftmaxInput::Scores
            && (plan.multiplier, plan.shift, plan.diff_min) == self.scaling
    }

    /// The filled entries, extended first to at least `needed` (capped at the table's length;
    /// rounded up to a multiple of 256 so that rows do not extend it a few entries at a time),
    /// by the scaling the table was made for.
    pub fn reach(&mut self, needed: usize) -> &[i32] {
        let len = self.entries.len();
        if needed > self.filled {
            let to = needed.next_multiple_of(256).min(len);
            let from = self.filled;
            if let Some(new) = self.entries.get_mut(from..to) {
                for (i, t) in new.iter_mut().enumerate() {
                    *t = -((from + i) as i32); // from + i < len ≤ |diff_min| + 1 ≤ 2^31
                }
                // Scores `−i` against a maximum of 0, every one kept (−i ≥ diff_min): their
                // differences are `−i`. The sum is not needed (its lane sums may wrap for
                // long runs: harmless).
                let (multiplier, shift, diff_min) = self.scaling;
                exponentials_of_run(new, 0, diff_min as i32, multiplier, 31 - shift);
                self.filled = to;
            }
        }
        &self.entries[..self.filled.min(len)]
    }
}

/// Fills all of a score plan's exponential table: `table[i] = exp(scaled_score_diff(−i))` for
/// every `i ≤ |diff_min|` ([`SoftmaxPlan::exp_table_len`] entries), by the same lanes as the
/// rows' exponentials.
pub fn fill_exp_table(plan: &SoftmaxPlan, table: &mut [i32]) -> Result<()> {
    let len = table.len();
    ExpTable::new(plan, table)?.reach(len);
    Ok(())
}

/// [`eval_scores_in_place`] with the exponentials looked up in `table` (extended as the rows
/// need): bit-identical, since a kept score's difference `s − max` is an integer in
/// `diff_min..=0` and the table holds exactly its exponential.
pub fn eval_scores_in_place_with_table(
    plan: &SoftmaxPlan,
    table: &mut ExpTable<'_>,
    scores: &mut [i32],
    output: &mut [u16],
) -> Result<()> {
    check_io(plan, SoftmaxInput::Scores, scores.len(), output.len())?;
    // (A table that serves the plan has its length: the scaling fixes `diff_min`.)
    if !table.serves(plan) {
        return Err(crate::error::Error::ShapeMismatch);
    }
    let d = plan.depth.max(1);
    for (x, y) in scores.chunks_exact_mut(d).zip(output.chunks_exact_mut(d)) {
        row_u16_in_place(plan, x, y, Some(&mut *table));
    }
    Ok(())
}

/// Each score `s ≥ threshold` replaced by `table[max − s]`, the rest by 0, and their exact sum;
/// `None` (nothing written) unless every such index is inside the table, i.e.
/// `max − threshold < table.len()`. (A score above `max`, which a row's maximum excludes, would
/// read as 0.) AVX2 and AVX-512 builds gather instead (`avx2.rs`, `avx512.rs`).
#[cfg(not(all(
    target_arch = "x86_64",
    any(target_feature = "avx512f", target_feature = "avx2")
)))]
fn exponentials_from_table(x: &mut [i32], max: i32, threshold: i32, table: &[i32]) -> Option<i64> {
    let span = (max as i64 - threshold as i64).max(0) as u64;
    if span >= table.len() as u64 {
        return None;
    }
    let mut sum = 0i64;
    for s in x.iter_mut() {
        // 0 ≤ max − s ≤ span < len for a kept score: the index is in bounds (`get` all the same).
        let e = if *s >= threshold {
            let at = (max as i64 - *s as i64) as usize;
            table.get(at).copied().unwrap_or(0)
        } else {
            0
        };
        sum += e as i64;
        *s = e;
    }
    Some(sum)
}

#[cfg(all(
    target_arch = "x86_64",
    target_feature = "avx2",
    not(target_feature = "avx512f")
))]
use super::avx2::exponentials_from_table;
#[cfg(all(target_arch = "x86_64", target_feature = "avx512f"))]
use super::avx512::exponentials_from_table;

/// Replaces each score by its exponential (0 where dropped) and returns their exact sum. The sum
/// is kept as two i32 lane sums of the low and high 16 bits of each exponential (< 2^31): a row
/// has at most 65 535 / 8 + 1 chunks, so a lane sums at most 8 192 values below 2^16 (< 2^29).
#[cfg(not(all(target_arch = "x86_64", target_feature = "avx512f")))]
fn exponentials_in_place(x: &mut [i32], max: i32, threshold: i32, m: i32, r: i32) -> i64 {
    let (x8, x_tail) = x.as_chunks_mut::<8>();
    let (mut lo, mut hi) = (i32x8::ZERO, i32x8::ZERO);
    let mut exp8 = |c: &mut [i32; 8], live: i32x8| {
        let s = i32x8::from(*c);
        let keep = !s.cmp_lt(i32x8::splat(threshold)) & live;
        // Eight scores all more than 31 units below the maximum are all dropped: no exp.
        if keep.none() {
            *c = [0; 8];
            return;
        }
        let d = (s - i32x8::splat(max)) & keep;
        let e = exp_x8(score_diff_lanes(d, m, r)) & keep;
        lo += e & i32x8::splat(0xFFFF);
        hi += e >> 16;
        *c = e.to_array();
    };
    for c in x8.iter_mut() {
        exp8(c, i32x8::splat(-1));
    }
    if !x_tail.is_empty() {
        let (mut last, mut live) = ([0i32; 8], [0i32; 8]);
        for ((d, l), &v) in last.iter_mut().zip(live.iter_mut()).zip(x_tail.iter()) {
            (*d, *l) = (v, -1);
        }
        exp8(&mut last, i32x8::from(live));
        for (d, &v) in x_tail.iter_mut().zip(&last) {
            *d = v;
        }
    }
    let lane_sum = |v: i32x8| v.to_array().iter().map(|&x| x as i64).sum::<i64>();
    (lane_sum(hi) << 16) + lane_sum(lo)
}

#[cfg(all(target_arch = "x86_64", target_feature = "avx512f"))]
use super::avx512::{exponentials_in_place, exponentials_of_run};

/// The exponential table's runs of consecutive differences (portable lanes: as any row).
#[cfg(not(all(target_arch = "x86_64", target_feature = "avx512f")))]
fn exponentials_of_run(x: &mut [i32], max: i32, threshold: i32, m: i32, r: i32) -> i64 {
    exponentials_in_place(x, max, threshold, m, r)
}

/// The u16 probabilities of a row of exponentials.
#[cfg(not(all(target_arch = "x86_64", target_feature = "avx512f")))]
fn probabilities(x: &[i32], out: &mut [u16], scale: i32, exponent: i32) {
    let scale = i32x8::splat(scale);
    let (e8, e_tail) = x.as_chunks::<8>();
    let (o8, o_tail) = out.as_chunks_mut::<8>();
    let p8 = |e: i32x8| {
        rdbp(srdhm(scale, e), exponent)
            .max(i32x8::ZERO)
            .min(i32x8::splat(65535))
    };
    for (o, e) in o8.iter_mut().zip(e8) {
        *o = p8(i32x8::from(*e)).to_array().map(|v| v as u16);
    }
    let mut last = [0i32; 8];
    for (d, &e) in last.iter_mut().zip(e_tail) {
        *d = e;
    }
    for (o, &v) in o_tail.iter_mut().zip(&p8(i32x8::from(last)).to_array()) {
        *o = v as u16;
    }
}

#[cfg(all(target_arch = "x86_64", target_feature = "avx512f"))]
use super::avx512::probabilities;
