//! The specification: the reference fully connected kernel and a plain max over a pillar's rows.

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
    run(
        plan,
        sweep,
        canvas,
        scratch,
        |net, features, out, _| fc::eval(net, features, out),
        |rows, dst| {
            let c = dst.len();
            for (k, d) in dst.iter_mut().enumerate() {
                let mut m = i8::MIN;
                for r in rows.chunks_exact(c) {
                    m = m.max(r[k]);
                }
                *d = m;
            }
        },
    )
}
