//! The specification: per row, the max, every exponential, their sum, the reciprocal, the
//! outputs. Plain loops.

use super::{check_io, SoftmaxInput, SoftmaxPlan, DIFF_INTEGER_BITS, INT8_ACCUMULATION_BITS};
use crate::error::Result;
use crate::fixed_math::{exp_on_negative_values, get_reciprocal, rescale};

/// One row of differences (`d = x − max`, all ≤ 0) into probabilities (int8 or u16).
fn row<T: Copy>(
    plan: &SoftmaxPlan,
    diffs: impl Fn(usize) -> i64,
    out: &mut [T],
    zero: T,
    emit: impl Fn(&SoftmaxPlan, i32, i32, i32) -> T,
) {
    let acc_bits = INT8_ACCUMULATION_BITS;
    let (mut sum, mut exact): (i32, i64) = (0, 0);
    for (c, o) in out.iter_mut().enumerate() {
        let d = diffs(c);
        if d >= plan.diff_min {
            let e = exp_on_negative_values(plan.scaled_diff(d), DIFF_INTEGER_BITS);
            sum = sum.wrapping_add(rescale(e, 0, acc_bits));
            exact += e as i64;
        }
        *o = zero;
    }
    let (scale, bits) = match plan.input {
        SoftmaxInput::Int8 => get_reciprocal(sum, acc_bits),
        SoftmaxInput::Scores => SoftmaxPlan::score_reciprocal(exact),
    };
    for (c, o) in out.iter_mut().enumerate() {
        let d = diffs(c);
        *o = if d >= plan.diff_min {
            let e = exp_on_negative_values(plan.scaled_diff(d), DIFF_INTEGER_BITS);
            emit(plan, e, scale, bits)
        } else {
            zero
        };
    }
}

/// Reference int8 softmax.
pub fn eval(plan: &SoftmaxPlan, input: &[i8], output: &mut [i8]) -> Result<()> {
    check_io(plan, SoftmaxInput::Int8, input.len(), output.len())?;
    // (The plan's depth is > 0; `max(1)` and the fallible look-ups keep the reference, which
    // channel attention runs on every build, free of panic paths.)
    let d = plan.depth.max(1);
    for (x, y) in input.chunks_exact(d).zip(output.chunks_exact_mut(d)) {
        let max = *x.iter().max().unwrap_or(&0) as i64;
        let at = |c: usize| x.get(c).map_or(max, |&v| v as i64);
        row(plan, |c| at(c) - max, y, -128i8, SoftmaxPlan::output);
    }
    Ok(())
}

/// Reference softmax of i32 score rows into u16 probabilities.
pub fn eval_scores(plan: &SoftmaxPlan, scores: &[i32], output: &mut [u16]) -> Result<()> {
    check_io(plan, SoftmaxInput::Scores, scores.len(), output.len())?;
    let d = plan.depth.max(1);
    for (x, y) in scores.chunks_exact(d).zip(output.chunks_exact_mut(d)) {
        let max = *x.iter().max().unwrap_or(&0) as i64;
        let at = |c: usize| x.get(c).map_or(max, |&v| v as i64);
        row(plan, |c| at(c) - max, y, 0u16, SoftmaxPlan::output_u16);
    }
    Ok(())
}
