//! The specification: plain loops.

use super::MatMulPlan;
use crate::error::Result;

/// Reference fully connected layer (weights bound in the plan).
pub fn eval(plan: &MatMulPlan<'_>, input: &[i8], output: &mut [i8]) -> Result<()> {
    eval_matmul(plan, input, plan.bound_weights()?, output)
}

/// Reference batched matmul: `out[b, r, u] = requant(bias[u] + Σ_d (l[b,r,d] − zl)(r[b,u,d] − zr))`.
pub fn eval_matmul(plan: &MatMulPlan<'_>, lhs: &[i8], rhs: &[i8], output: &mut [i8]) -> Result<()> {
    plan.check_io(lhs, rhs, output)?;
    let s = plan.shape;
    for b in 0..s.batches {
        for r in 0..s.rows {
            for u in 0..s.units {
                let mut acc: i32 = 0;
                for d in 0..s.depth {
                    let x = lhs[(b * s.rows + r) * s.depth + d] as i32 - plan.lhs_zero_point;
                    let w = rhs[(b * s.units + u) * s.depth + d] as i32 - plan.rhs_zero_point;
                    acc += x * w;
                }
                output[(b * s.rows + r) * s.units + u] =
                    plan.requant.apply_biased(acc, plan.bias, u);
            }
        }
    }
    Ok(())
}
