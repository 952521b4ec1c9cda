//! The specification: per pillar, the reference fully connected kernel (TFLite arithmetic, ReLU
//! as the clamp) over every feature row, then a plain max over the rows.

use super::{run, PillarPlan, PillarStats};
use crate::error::Result;
use crate::kernels::fully_connected::reference as fc;

/// Reference pillar stage.
pub fn eval(
    plan: &PillarPlan<'_>,
    sweep: &[u8],
    canvas: &mut [i8],
    scratch: &mut [u8],
) -> Result<PillarStats> {
    run(plan, sweep, canvas, scratch, |job, dst| {
        fc::eval(&job.net, job.features, job.out_rows)?;
        let c = dst.len();
        for (k, d) in dst.iter_mut().enumerate() {
            let mut m = i8::MIN;
            for r in job.out_rows.chunks_exact(c) {
                m = m.max(r[k]);
            }
            *d = m;
        }
        Ok(())
    })
}
