//! `wide` fast path, bit-identical to [`super::reference`]: the fast fully connected kernel and
//! the row max sixteen channels at a time (max is exact, so order does not matter).

use super::{run, PillarPlan, PillarStats};
use crate::error::Result;
use crate::kernels::fully_connected::{self as fc};
use wide::i8x16;

/// Fast-path pillar stage.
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
        |net, features, out, s| {
            fc::simd::eval_matmul(net, features, net.weights.unwrap_or(&[]), out, s)
        },
        max_rows,
    )
}

fn load(chunk: &[i8]) -> i8x16 {
    let mut a = [0i8; 16];
    a.copy_from_slice(chunk);
    i8x16::from(a)
}

fn max_rows(rows: &[i8], dst: &mut [i8]) {
    let c = dst.len();
    let full = c / 16 * 16;
    dst.fill(i8::MIN);
    for r in rows.chunks_exact(c) {
        for (d, x) in dst[..full]
            .chunks_exact_mut(16)
            .zip(r[..full].chunks_exact(16))
        {
            d.copy_from_slice(&load(d).max(load(x)).to_array());
        }
        for (d, &x) in dst[full..].iter_mut().zip(&r[full..]) {
            *d = (*d).max(x);
        }
    }
}
