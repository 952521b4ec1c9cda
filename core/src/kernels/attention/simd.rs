//! The row fast path (used when the scratch is below [`super::AttentionPlan::scratch_bytes`]
//! but at least the minimum; [`super::blocked`] otherwise), bit-identical to [`super::reference`]: scores are the conv kernel's i16
//! `pmaddwd` dot products (`dot_rows`: the query row as a patch against four key rows, both offset
//! by their zero points, so |·| ≤ 255); the softmax row is the softmax kernel's fast path run in
//! place on the score row (each exponential computed once); `P·V` multiplies the u16 probability
//! with sixteen `v − zv` lanes in i16 → i32 (`pmullw`/`pmulhw`), correcting the sign of
//! probabilities ≥ 2^15. Integer sums are exact: only the order of additions differs.

use super::AttentionPlan;
use crate::error::{Error, Result};
use crate::kernels::simd_util::{dot_rows, part, part_mut, take_scratch, widen_i8x16};
use crate::kernels::softmax;
use wide::{i16x16, i16x8, i32x8};

/// Fast-path attention (same scratch contract as the reference).
pub fn eval(
    plan: &AttentionPlan<'_>,
    q: &[i8],
    k: &[i8],
    v: &[i8],
    out: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    eval_with(plan, q, k, v, out, scratch, None)
}

/// [`eval`] with the caller's exponential table, where given (it serves the plan: checked by
/// `super::eval_with_table`), in place of one in the scratch; the row path uses it too.
pub(super) fn eval_with(
    plan: &AttentionPlan<'_>,
    q: &[i8],
    k: &[i8],
    v: &[i8],
    out: &mut [i8],
    scratch: &mut [u8],
    mut table: Option<&mut softmax::simd::ExpTable<'_>>,
) -> Result<()> {
    // AVX-512 builds with AMX on and the scratch for it: sixteen query rows per tile
    // (`amx.rs`).
    #[cfg(all(vnni512, not(feature = "single-rounding")))]
    if super::amx::eval(plan, q, k, v, out, scratch, table.as_deref_mut())? {
        return Ok(());
    }
    // Scratch for the blocked path (what the plan asks for): four query rows at a time on K and
    // V packed per head. Less (at least the minimum): this one, a query row at a time.
    if scratch.len() >= super::blocked::Layout::new(plan.tokens, plan.head_dim).scratch_bytes() {
        return super::blocked::eval_with(plan, q, k, v, out, scratch, table);
    }
    plan.check_io(q, k, v, out)?;
    let have = scratch.len();
    let err = || Error::ScratchTooSmall {
        needed: plan.min_scratch_bytes,
        actual: have,
    };
    let (n, dh) = (plan.tokens, plan.head_dim);
    let width = (plan.heads * dh).max(1);
    let (scores, rest) = take_scratch::<i32>(scratch, n + dh).ok_or_else(err)?;
    let (scores, acc) = scores.split_at_mut_checked(n).ok_or_else(err)?;
    let (probs, rest) = take_scratch::<u16>(rest, n).ok_or_else(err)?;
    let (patch, _) = take_scratch::<i16>(rest, dh.div_ceil(16) * 16).ok_or_else(err)?;
    patch.fill(0);
    let (zq, zk, zv) = (plan.q.zero_point, plan.k.zero_point, plan.v.zero_point);
    let zv16 = i16x16::splat(zv as i16);
    // Token rows are `width` wide; head h is the run `h·dh .. (h + 1)·dh` of each (every access
    // is a chunk or a `run`, which the plan's checked lengths keep in bounds; see simd_util).
    for h in 0..plan.heads {
        let head = |rows| head_rows(rows, width, h * dh, dh);
        for (i, qi) in head(q).enumerate() {
            // The query row minus its zero point as an i16 patch; four keys per `pmaddwd` pass
            // (each key row offset by its zero point inside `dot4`).
            for (p, &x) in patch.iter_mut().zip(qi) {
                *p = (x as i32 - zq) as i16;
            }
            dot_rows(patch, zk, head(k), scores, |d, acc, _| *d = acc);
            match table.as_deref_mut() {
                Some(t) => {
                    softmax::simd::eval_scores_in_place_with_table(&plan.softmax, t, scores, probs)?
                }
                None => softmax::simd::eval_scores_in_place(&plan.softmax, scores, probs)?,
            }
            acc.fill(0);
            let (a16, a_tail) = acc.as_chunks_mut::<16>();
            for (&p, vj) in probs.iter().zip(head(v)) {
                if p == 0 {
                    continue;
                }
                // p·(v − zv) exactly from a signed 16 × 16 → 32 multiply: p ≥ 2^15 reads as
                // p − 2^16, so (v − zv)·2^16 is added back (at most one or two keys a row).
                let ps = i16x8::splat(p as i16);
                let wrapped = p >= 0x8000;
                let (v16, v_tail) = vj.as_chunks::<16>();
                for (a, x) in a16.iter_mut().zip(v16) {
                    let [lo, hi]: [i16x8; 2] = bytemuck::cast(widen_i8x16(x) - zv16);
                    let (mut plo, mut phi) = (ps.mul_widen(lo), ps.mul_widen(hi));
                    if wrapped {
                        plo += i32x8::from_i16x8(lo) << 16;
                        phi += i32x8::from_i16x8(hi) << 16;
                    }
                    let [a0, a1]: &mut [[i32; 8]; 2] = bytemuck::cast_mut(a);
                    *a0 = (i32x8::from(*a0) + plo).to_array();
                    *a1 = (i32x8::from(*a1) + phi).to_array();
                }
                let w = p as i32;
                for (a, &x) in a_tail.iter_mut().zip(v_tail) {
                    *a += w * (x as i32 - zv);
                }
            }
            for (dst, &a) in part_mut(out, i * width + h * dh, dh)
                .iter_mut()
                .zip(acc.iter())
            {
                *dst = plan.requant.apply(a, 0);
            }
        }
    }
    Ok(())
}

/// Columns `at .. at + dh` (one head) of every `width`-wide token row.
#[inline(always)]
fn head_rows(rows: &[i8], width: usize, at: usize, dh: usize) -> impl Iterator<Item = &[i8]> {
    rows.chunks_exact(width).map(move |r| part(r, at, dh))
}
