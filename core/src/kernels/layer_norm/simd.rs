//! `wide` fast path, bit-identical to [`super::reference`]: the row statistics are the exact
//! integer sums `Σa` and `Σa²` on eight i32 lanes (|a| ≤ 255, C ≤ 4096, so `Σa² < 2^28`), and
//! `V = C·(C·Σa² − S²)` — the same integer as the reference's `Σ (C·a − S)²`. The per-element
//! normalization is the shared i64 formula.

use super::LayerNormPlan;
use crate::error::Result;
use crate::kernels::simd_util::widen_i8x8_to_i32;
use crate::tensor::check_len;
use wide::i32x8;

/// Fast-path LayerNorm.
pub fn eval(plan: &LayerNormPlan<'_>, input: &[i8], output: &mut [i8]) -> Result<()> {
    let (r, c) = (plan.rows, plan.channels);
    check_len(input.len(), r * c)?;
    check_len(output.len(), r * c)?;
    if c == 0 {
        return Ok(());
    }
    let zp = plan.input_zero_point;
    let zp8 = i32x8::splat(zp);
    for (x, y) in input.chunks_exact(c).zip(output.chunks_exact_mut(c)) {
        let (mut s8, mut q8) = (i32x8::ZERO, i32x8::ZERO);
        let (x8, x_tail) = x.as_chunks::<8>();
        for e in x8 {
            let a = widen_i8x8_to_i32(e) - zp8;
            s8 += a;
            q8 += a * a;
        }
        let (mut s, mut q) = (s8.reduce_add() as i64, q8.reduce_add() as i64);
        for &e in x_tail {
            let a = (e as i32 - zp) as i64;
            s += a;
            q += a * a;
        }
        let v = c as i64 * (c as i64 * q - s * s);
        let inv = plan.inverse_std(v);
        for (ch, (&e, o)) in x.iter().zip(y.iter_mut()).enumerate() {
            *o = plan.output(e as i32 - zp, s, inv, ch);
        }
    }
    Ok(())
}
