//! Softmax over the last axis, TFLite's int8 semantics (`reference_ops::Softmax`), and an
//! i32-score variant for attention rows.
//!
//! int8 → int8 (output scale 1/256, zero point −128, as TFLite requires): per row,
//! `d = x − max(row)`; rows elements with `d < diff_min` contribute nothing and output −128;
//! otherwise `d` is scaled to Q5.26 by `MultiplyByQuantizedMultiplierGreaterThanOne(d, m, s)` with
//! `m·2^s ≈ β·s_in·2^26` (`PreprocessSoftmaxScaling`), `e = exp_on_negative_values(d')` in Q0.31,
//! the sum of `Rescale<12>(e)` is a Q12.19 accumulator, and each output is
//! `RoundingDivideByPOT(SRDHM(1/sum, e), bits_over_unit + 23) − 128`, clamped. Depth ≤ 4095 so
//! the Q12.19 sum cannot overflow (4096 equal maxima would sum to exactly 2^31).
//!
//! i32 scores (QKᵀ accumulators at scale `s_score`) → **u16** probabilities `p/65536`: 8 bits
//! are not enough for attention (over 4096 near-uniform keys every probability is below 1/512
//! and would round to zero). `d = s − max` in i64, `d < diff_min` (where `β·s_score·|d| > 31`, so
//! exp(−31) contributes < 2^−44) is zero, `d' = (d·m + 2^(30−s)) >> (31−s)` in i64 with
//! `m·2^s ≈ β·s_score·2^26`, the exponentials (Q0.31) are summed **exactly in i64** and the sum
//! is truncated to its top 31 bits (relative error < 2^−30) for `GetReciprocal` — a Q16.15 sum
//! like the int8 path's would lose up to 2^−16 per element — and each output is
//! `RoundingDivideByPOT(SRDHM(1/sum, e), bits_over_unit + 15)`, clamped to 0..=65535.
//!
//! Score rows' differences are integers in `diff_min..=0`, so a caller with the scratch may look
//! their exponentials up instead (`simd::ExpTable`: entry `i` is exactly the reference's
//! `exp(scaled_score_diff(−i))`, filled as far as the rows reach); same numbers, no new rule.

#[cfg(all(
    target_arch = "x86_64",
    target_feature = "avx2",
    not(target_feature = "avx512f")
))]
#[allow(unsafe_code)]
mod avx2;
#[cfg(all(target_arch = "x86_64", target_feature = "avx512f"))]
#[allow(unsafe_code)]
pub(crate) mod avx512;
pub mod reference;
pub mod simd;

use crate::error::{Error, Result};
use crate::fixed::quantize_multiplier;
use crate::tensor::{check_len, check_scale};

/// Integer bits of the scaled difference (Q5.26), TFLite's `kScaledDiffIntegerBits`.
pub const DIFF_INTEGER_BITS: i32 = 5;
/// Integer bits of the int8 rows' sum of exponentials (TFLite's `kAccumulationIntegerBits`);
/// score rows sum exactly in i64 instead.
pub const INT8_ACCUMULATION_BITS: i32 = 12;
/// Longest int8 row (TFLite-exact Q12.19 accumulator).
pub const MAX_DEPTH_INT8: usize = 4095;
/// Longest i32-score row (Q16.15 accumulator).
pub const MAX_DEPTH_SCORES: usize = 65_535;
/// Most entries of a score plan's exponential table ([`SoftmaxPlan::exp_table_len`]): 1 MiB of
/// i32, which stays in a core's L2 here (2 MiB), so a look-up is a cache hit.
pub const MAX_EXP_TABLE: usize = 1 << 18;

/// What a plan's rows hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SoftmaxInput {
    /// int8 activations, TFLite semantics.
    Int8,
    /// i32 attention scores.
    Scores,
}

/// A checked softmax over `rows` rows of `depth`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SoftmaxPlan {
    /// Rows.
    pub rows: usize,
    /// Row length.
    pub depth: usize,
    /// Input kind.
    pub input: SoftmaxInput,
    /// Multiplier of the scaled difference.
    pub multiplier: i32,
    /// Its shift (left for int8 rows, either sign for scores).
    pub shift: i32,
    /// Differences below this contribute nothing.
    pub diff_min: i64,
}

impl SoftmaxPlan {
    /// TFLite int8 softmax with `beta` over rows of int8 at `input_scale`.
    pub fn new(rows: usize, depth: usize, input_scale: f32, beta: f32) -> Result<Self> {
        check_dims(rows, depth, MAX_DEPTH_INT8)?;
        check_scale(input_scale)?;
        check_scale(beta)?;
        // PreprocessSoftmaxScaling: β·s·2^(31 − 5), capped at 2^31 − 1, as a multiplier > 1.
        let real = (beta as f64 * input_scale as f64 * (1u64 << (31 - DIFF_INTEGER_BITS)) as f64)
            .min((1u64 << 31) as f64 - 1.0);
        let q = quantize_multiplier(real)?;
        if q.shift < 0 {
            return Err(Error::InvalidScale);
        }
        // CalculateInputRadius(5, shift): floor((2^5 − 1)·2^26 / 2^shift).
        let radius = (((1i64 << DIFF_INTEGER_BITS) - 1) << (31 - DIFF_INTEGER_BITS)) as f64
            / (1u64 << q.shift) as f64;
        Ok(SoftmaxPlan {
            rows,
            depth,
            input: SoftmaxInput::Int8,
            multiplier: q.multiplier,
            shift: q.shift,
            diff_min: -(radius as i64), // truncation = floor: radius > 0
        })
    }

    /// Softmax with `beta` over rows of i32 scores at `score_scale` (e.g. `s_q·s_k`).
    pub fn new_scores(rows: usize, depth: usize, score_scale: f64, beta: f32) -> Result<Self> {
        check_dims(rows, depth, MAX_DEPTH_SCORES)?;
        check_scale(beta)?;
        if !(score_scale.is_finite() && score_scale > 0.0) {
            return Err(Error::InvalidScale);
        }
        let unit = score_scale * beta as f64;
        let q = quantize_multiplier(unit * (1u64 << (31 - DIFF_INTEGER_BITS)) as f64)?;
        // Below −31 in real units the exponential is < 2^−44: dropped. A difference that large
        // must fit i32 (|d| < 2^31), so units below 31/2^31 are refused.
        let radius = 31.0 / unit; // truncated below (floor for a positive value)
        if radius >= i32::MAX as f64 {
            return Err(Error::InvalidScale);
        }
        let diff_min = -(radius as i64);
        Ok(SoftmaxPlan {
            rows,
            depth,
            input: SoftmaxInput::Scores,
            multiplier: q.multiplier,
            shift: q.shift,
            diff_min,
        })
    }
}

impl SoftmaxPlan {
    /// Entries of the exponential table of a score plan: one per integer difference
    /// `0, −1, …, diff_min` (`table[i] = exp(scaled_score_diff(−i))`, filled by
    /// [`simd::fill_exp_table`]). Every difference that counts is an integer in that range, so a
    /// row's exponentials are look-ups — the same values the reference computes, not an
    /// approximation of them.
    pub fn exp_table_len(&self) -> usize {
        // diff_min is in (−2^31, 0] by construction.
        self.diff_min.unsigned_abs() as usize + 1
    }

    /// `(scale, bits_over_unit)` of the reciprocal of a score row's exact i64 sum of Q0.31
    /// exponentials.
    #[inline]
    pub fn score_reciprocal(sum: i64) -> (i32, i32) {
        let sum = sum.max(1);
        let bits = 64 - sum.leading_zeros() as i32;
        let shift = (bits - 31).max(0);
        // `x / 2^(31 − shift)` is the real sum: `shift` integer digits.
        crate::fixed_math::get_reciprocal((sum >> shift) as i32, shift)
    }
}

fn check_dims(rows: usize, depth: usize, max: usize) -> Result<()> {
    if rows == 0 || depth == 0 {
        return Err(Error::ZeroDimension);
    }
    if depth > max {
        return Err(Error::AccumulationTooDeep);
    }
    // Element counts stay within i32::MAX / 4, as every other plan's (32-bit index arithmetic).
    rows.checked_mul(depth)
        .filter(|&n| n <= i32::MAX as usize / 4)
        .ok_or(Error::SizeOverflow)?;
    Ok(())
}

impl SoftmaxPlan {
    /// The scaled difference in Q5.26 of a difference `d ≥ diff_min` (d ≤ 0).
    #[inline(always)]
    pub fn scaled_diff(&self, d: i64) -> i32 {
        let d = d as i32; // |d| ≤ |diff_min|, which fits: checked by construction
        match self.input {
            // MultiplyByQuantizedMultiplierGreaterThanOne: SRDHM(d·2^shift, m).
            SoftmaxInput::Int8 => crate::fixed::saturating_rounding_doubling_high_mul(
                d.wrapping_mul(1 << self.shift),
                self.multiplier,
            ),
            // One rounding in i64: `d·m / 2^(31 − shift)`, half up. (MBQM's `d·2^shift` would
            // overflow i32 for the large differences of sharp attention rows.)
            SoftmaxInput::Scores => self.scaled_score_diff(d as i64),
        }
    }

    /// A u16 probability (scores rows) from an exponential and the row's reciprocal; 0 when the
    /// probability is below 2^−17 everywhere in the row.
    #[inline(always)]
    pub fn output_u16(&self, exp: i32, scale: i32, bits_over_unit: i32) -> u16 {
        let exponent = bits_over_unit + 31 - 16;
        if exponent > 31 {
            return 0;
        }
        let p = crate::fixed::rounding_divide_by_pot(
            crate::fixed::saturating_rounding_doubling_high_mul(scale, exp),
            exponent,
        );
        p.clamp(0, 65535) as u16
    }

    /// The Q5.26 scaled difference of a score row: `(d·m + 2^(30 − shift)) >> (31 − shift)`.
    /// `|d| ≤ |diff_min|` keeps the result within ±31·2^26.
    #[inline(always)]
    pub fn scaled_score_diff(&self, d: i64) -> i32 {
        let r = 31 - self.shift; // ≥ 1: the multiplier's shift is at most 30
        ((d * self.multiplier as i64 + (1i64 << (r - 1))) >> r) as i32
    }

    /// The output of one element from its exponential and the row's reciprocal. A row whose
    /// exponentials sum to 512 or more has every probability below 1/512, so every output is
    /// −128; TFLite aborts on such rows (`TFLITE_CHECK(exponent <= 31)`), we return the limit.
    #[inline(always)]
    pub fn output(&self, exp: i32, scale: i32, bits_over_unit: i32) -> i8 {
        let exponent = bits_over_unit + 31 - 8;
        if exponent > 31 {
            return -128;
        }
        let p = crate::fixed::rounding_divide_by_pot(
            crate::fixed::saturating_rounding_doubling_high_mul(scale, exp),
            exponent,
        );
        (p - 128).clamp(-128, 127) as i8
    }
}

/// int8 softmax (fast path, or reference under `force-scalar`).
pub fn eval(plan: &SoftmaxPlan, input: &[i8], output: &mut [i8]) -> Result<()> {
    if cfg!(feature = "force-scalar") {
        reference::eval(plan, input, output)
    } else {
        simd::eval(plan, input, output)
    }
}

/// Softmax of i32 score rows into u16 probabilities (fast path, or reference).
pub fn eval_scores(plan: &SoftmaxPlan, scores: &[i32], output: &mut [u16]) -> Result<()> {
    if cfg!(feature = "force-scalar") {
        reference::eval_scores(plan, scores, output)
    } else {
        simd::eval_scores(plan, scores, output)
    }
}

pub(crate) fn check_io(
    plan: &SoftmaxPlan,
    kind: SoftmaxInput,
    n_in: usize,
    n_out: usize,
) -> Result<()> {
    if plan.input != kind {
        return Err(Error::ShapeMismatch);
    }
    check_len(n_in, plan.rows * plan.depth)?;
    check_len(n_out, plan.rows * plan.depth)
}

/// Whether a gathered look-up of a row may run: every kept index `max − s` (with
/// `threshold ≤ s ≤ max`) is inside `table`, whose length also keeps the gathers' i32 byte
/// offsets from overflowing. Else kept lanes would be dropped (not misread: the gathers bound
/// their own lanes too). Shared by `avx2.rs` and `avx512.rs`.
#[cfg(all(
    target_arch = "x86_64",
    any(target_feature = "avx512f", target_feature = "avx2")
))]
pub(super) fn gather_reaches(max: i32, threshold: i32, table: &[i32]) -> bool {
    let span = (max as i64 - threshold as i64).max(0) as u64;
    span < gather_len(table) as u64
}

/// The prefix of `table` a gather may index: at most `i32::MAX / 4` entries.
#[cfg(all(
    target_arch = "x86_64",
    any(target_feature = "avx512f", target_feature = "avx2")
))]
pub(super) fn gather_len(table: &[i32]) -> usize {
    table.len().min(i32::MAX as usize / 4)
}
