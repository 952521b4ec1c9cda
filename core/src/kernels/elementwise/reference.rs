//! The specification: one output element at a time with broadcast indexing.

use super::BinaryPlan;
use crate::error::Result;

/// Reference binary op.
pub fn eval(plan: &BinaryPlan, a: &[i8], b: &[i8], output: &mut [i8]) -> Result<()> {
    plan.check_io(a, b, output)?;
    let (sa, sb, so) = (plan.a, plan.b, plan.output);
    let pick = |d: usize, i: usize| if d == 1 { 0 } else { i };
    for n in 0..so.n {
        for y in 0..so.h {
            for x in 0..so.w {
                for c in 0..so.c {
                    let ia = sa.offset(pick(sa.n, n), pick(sa.h, y), pick(sa.w, x), pick(sa.c, c));
                    let ib = sb.offset(pick(sb.n, n), pick(sb.h, y), pick(sb.w, x), pick(sb.c, c));
                    output[so.offset(n, y, x, c)] = plan.element(a[ia], b[ib]);
                }
            }
        }
    }
    Ok(())
}
