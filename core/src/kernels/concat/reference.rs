//! The specification: every output element located by its coordinates.

use super::{axis_index, dims, ConcatPlan};
use crate::error::Result;

/// Reference concat.
pub fn eval(plan: &ConcatPlan, inputs: &[&[i8]], output: &mut [i8]) -> Result<()> {
    plan.check_io(inputs, output)?;
    let ax = axis_index(plan.axis);
    let os = plan.output;
    let mut start = 0;
    for (i, x) in inputs.iter().enumerate() {
        let s = plan.inputs[i];
        let d = dims(s);
        for n in 0..s.n {
            for y in 0..s.h {
                for w in 0..s.w {
                    for c in 0..s.c {
                        let mut o = [n, y, w, c];
                        o[ax] += start;
                        let v = x[s.offset(n, y, w, c)];
                        let v = match &plan.tables[i] {
                            Some(t) => t[v as u8 as usize],
                            None => v,
                        };
                        output[os.offset(o[0], o[1], o[2], o[3])] = v;
                    }
                }
            }
        }
        start += d[ax];
    }
    Ok(())
}
