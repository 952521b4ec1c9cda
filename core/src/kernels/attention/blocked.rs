//! The blocked fast path, bit-identical to [`super::reference`]: per head, K and V are packed
//! once into i16 pairs so that both matrix products are `pmaddwd` over pairs with a broadcast
//! operand, and four query rows share every load:
//! - **scores**: `Kᵀ` as `[key block of 16][dim pair][16 keys × 2 dims]`; one multiply-add of a
//!   broadcast query dim pair `(q[2t] − zq, q[2t+1] − zq)` gives sixteen keys' partial sums (two
//!   `pmaddwd` of eight keys on the portable path, one `vpdpwssd` on AVX-512 VNNI), no
//!   horizontal reduction;
//! - **softmax**: the softmax kernel's fast path, in place on each score row;
//! - **`P·V`**: V as `[16-dim block][key pair][16 dims × 2 keys]`; one multiply-add of a
//!   broadcast probability pair gives sixteen dims' partial sums over two keys.
//!
//! On AVX-512 VNNI builds both products run in `vnni.rs` (`vpdpwssd` on the same packed
//! chunks, the broadcast folded into the instruction); the sums are the same integers.
//!
//! Probabilities are u16 (0..=65535), which `pmaddwd`'s i16 lanes cannot hold, so the kernel
//! multiplies `p − 32768` (an exact i16: the u16 with its top bit flipped) and adds
//! `32768·Σ_j (v[j,d] − zv)` per dim afterwards. Partial sums may then leave i32: all sums
//! are wrapping, so the result is exact modulo 2^32, and the true `Σ_j p[j]·(v[j,d] − zv)` is
//! below 2^25 in magnitude (mod.rs), hence exact. Each `pmaddwd` pair sum is at most
//! `2·32 768·255 < 2^31`: no lane saturates. Score pairs are bounded as in the row path.
//!
//! Padding: keys past `N` in a key block of `Kᵀ` and past an odd `N` in V are zero, dims past
//! `dh` are zero in both, so padded lanes add nothing; padded scores are never read. Query rows
//! past `N` in the last block have zero queries, no softmax and no output.

use super::AttentionPlan;
use crate::error::{Error, Result};
use crate::kernels::simd_util::{
    mbqm_x8, narrow_i8x16, part, part_mut, scratch_bytes_for, take_scratch,
};
use crate::kernels::softmax;
#[cfg(not(vnni512))]
use wide::i16x16;
use wide::i32x8;

/// Query rows per block (four rows × two eight-lane accumulators fit the 16 AVX2 registers).
pub const ROWS: usize = 4;

/// `(p − 32768)` as an i16 lane is the u16 `p` with its top bit flipped; a pair of them in one
/// u32 word.
const FLIP_PAIR: u32 = 0x8000_8000;

/// Sizes of the packed buffers for `tokens` keys of `head_dim` dims.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    /// Blocks of sixteen keys (`⌈N/16⌉`).
    pub key_blocks: usize,
    /// Dim pairs (`⌈dh/2⌉`).
    pub dim_pairs: usize,
    /// Key pairs (`⌈N/2⌉`).
    pub key_pairs: usize,
    /// Blocks of sixteen dims (`⌈dh/16⌉`).
    pub dim_blocks: usize,
}

impl Layout {
    /// The layout of a plan's shape.
    pub const fn new(tokens: usize, head_dim: usize) -> Self {
        Layout {
            key_blocks: tokens.div_ceil(16),
            dim_pairs: head_dim.div_ceil(2),
            key_pairs: tokens.div_ceil(2),
            dim_blocks: head_dim.div_ceil(16),
        }
    }

    /// Scratch bytes: packed `Kᵀ` and V, V's column sums, `ROWS` score rows, `ROWS` probability
    /// rows and `ROWS` packed query rows.
    pub const fn scratch_bytes(&self) -> usize {
        scratch_bytes_for::<Chunk>(self.key_blocks * self.dim_pairs)
            + scratch_bytes_for::<Chunk>(self.dim_blocks * self.key_pairs)
            + scratch_bytes_for::<i32>(self.dim_blocks * 16)
            + scratch_bytes_for::<[i32; 16]>(ROWS * self.key_blocks)
            + scratch_bytes_for::<u32>(ROWS * self.key_blocks * 8)
            + scratch_bytes_for::<u32>(ROWS * self.dim_pairs)
    }
}

/// Sixteen pairs of i16: sixteen keys × two dims of `Kᵀ`, or sixteen dims × two keys of V.
pub type Chunk = [i16; 32];

/// One u32 word holding two i16 lanes in memory order (so a broadcast of it is a pair).
#[inline(always)]
fn pair_word(a: i32, b: i32) -> u32 {
    bytemuck::cast([a as i16, b as i16])
}

/// Sixteen i16 lanes repeating the pair `w`.
#[cfg(not(vnni512))]
#[inline(always)]
fn splat_pair(w: u32) -> i16x16 {
    bytemuck::cast(i32x8::splat(w as i32))
}

/// Blocked attention; `scratch` must hold [`Layout::scratch_bytes`] (the caller checked it).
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

/// [`eval`] with the caller's exponential table (`external`, which serves the plan: checked by
/// `super::eval_with_table`) in place of the one in `scratch`.
pub(super) fn eval_with(
    plan: &AttentionPlan<'_>,
    q: &[i8],
    k: &[i8],
    v: &[i8],
    out: &mut [i8],
    scratch: &mut [u8],
    mut external: Option<&mut softmax::simd::ExpTable<'_>>,
) -> Result<()> {
    plan.check_io(q, k, v, out)?;
    let have = scratch.len();
    let err = || Error::ScratchTooSmall {
        needed: plan.scratch_bytes,
        actual: have,
    };
    let (n, dh) = (plan.tokens, plan.head_dim);
    let width = (plan.heads * dh).max(1);
    let lay = Layout::new(n, dh);
    let (kb, dp, kp, db) = (lay.key_blocks, lay.dim_pairs, lay.key_pairs, lay.dim_blocks);
    let (kt, rest) = take_scratch::<Chunk>(scratch, kb * dp).ok_or_else(err)?;
    let (vp, rest) = take_scratch::<Chunk>(rest, db * kp).ok_or_else(err)?;
    let (colsum, rest) = take_scratch::<i32>(rest, db * 16).ok_or_else(err)?;
    let (scores, rest) = take_scratch::<[i32; 16]>(rest, ROWS * kb).ok_or_else(err)?;
    let (probs, rest) = take_scratch::<u32>(rest, ROWS * kb * 8).ok_or_else(err)?;
    let (qw, rest) = take_scratch::<u32>(rest, ROWS * dp).ok_or_else(err)?;
    // Filled as the rows need it, once for all heads (the caller's, or one in the scratch).
    let mut own = match external {
        Some(_) => None,
        None => exp_table(plan, rest)?,
    };
    let (zq, zk, zv) = (plan.q.zero_point, plan.k.zero_point, plan.v.zero_point);

    for h in 0..plan.heads {
        let head = |rows, j| head_row(rows, width, h * dh, dh, j);
        pack_keys(kt, dp, n, |j| head(k, j), zk);
        pack_values(vp, colsum, kp, n, |j| head(v, j), zv);
        for i0 in (0..n).step_by(ROWS) {
            let rows = (n - i0).min(ROWS);
            // The block's query rows minus zq as dim-pair words (zero rows past N).
            for r in 0..ROWS {
                let qi = if r < rows { head(q, i0 + r) } else { &[] };
                for (t, w) in part_mut(qw, r * dp, dp).iter_mut().enumerate() {
                    let at = |d: usize| qi.get(d).map_or(0, |&x| x as i32 - zq);
                    *w = pair_word(at(2 * t), at(2 * t + 1));
                }
            }
            block_scores(kt, qw, scores, kb, dp);
            for r in 0..rows {
                let s = part_mut(scores.as_flattened_mut(), r * kb * 16, n);
                let p = part_mut(bytemuck::cast_slice_mut(probs), r * kb * 16, n);
                // (Two arms for the two tables: their lifetimes differ.)
                match (external.as_deref_mut(), own.as_mut()) {
                    (Some(t), _) => {
                        softmax::simd::eval_scores_in_place_with_table(&plan.softmax, t, s, p)?
                    }
                    (None, Some(t)) => {
                        softmax::simd::eval_scores_in_place_with_table(&plan.softmax, t, s, p)?
                    }
                    (None, None) => softmax::simd::eval_scores_in_place(&plan.softmax, s, p)?,
                }
                for w in part_mut(probs, r * kb * 8, kp) {
                    *w ^= FLIP_PAIR;
                }
            }
            for b in 0..db {
                let acc = block_pv(part(vp, b * kp, kp), probs, kb * 8, kp);
                let sums = part(colsum, b * 16, 16);
                for (r, lanes) in acc.iter().enumerate().take(rows) {
                    let dims = (dh - (b * 16).min(dh)).min(16);
                    let dst = part_mut(out, (i0 + r) * width + h * dh + b * 16, dims);
                    // A whole block of sixteen dims on lanes, a head's last partial one (`dh`
                    // not a multiple of 16) dim by dim.
                    if let (16, Some(d), Some(c)) =
                        (dims, dst.first_chunk_mut::<16>(), sums.first_chunk::<16>())
                    {
                        *d = requant16(plan, lanes, c);
                        continue;
                    }
                    for ((o, &a), &c) in dst.iter_mut().zip(lanes).zip(sums) {
                        *o = plan.requant.apply(a.wrapping_add(c.wrapping_mul(BIAS)), 0);
                    }
                }
            }
        }
    }
    Ok(())
}

/// `32768`: the probabilities' offset in the `P·V` product (module docs).
const BIAS: i32 = 32_768;

/// Sixteen dims of one query row: `Σ_j (p[j] − 32768)·(v[j,d] − zv) + 32768·Σ_j (v[j,d] − zv)`
/// (wrapping, as the scalar form: `·32768` is `<< 15`), requantized on eight lanes
/// (per-tensor: the plan validated one multiplier) — `Requant::apply` lane by lane,
/// bit-identical; the scalar loop was about a twentieth of the 625-token bench.
#[inline(always)]
fn requant16(plan: &AttentionPlan<'_>, acc: &[i32; 16], sums: &[i32; 16]) -> [i8; 16] {
    let (m, shift) = plan.requant.channel(0);
    let rq = &plan.requant;
    let half = |a: [i32; 8], c: [i32; 8]| {
        let x = i32x8::from(a) + (i32x8::from(c) << 15);
        let v = mbqm_x8(x, m, shift) + i32x8::splat(rq.output_zero_point);
        v.max(i32x8::splat(rq.act_min))
            .min(i32x8::splat(rq.act_max))
    };
    let ([a0, a1], [c0, c1]): ([[i32; 8]; 2], [[i32; 8]; 2]) =
        (bytemuck::cast(*acc), bytemuck::cast(*sums));
    narrow_i8x16(half(a0, c0), half(a1, c1))
}

/// The exponential table from the front of `rest`, where the plan asks for one and `rest`
/// holds it (a model compiled before the table, or a caller giving only a path's buffers, runs
/// without); empty, to be filled as the rows need it. The blocked and the AMX paths' table.
pub(super) fn exp_table<'t>(
    plan: &AttentionPlan<'_>,
    rest: &'t mut [u8],
) -> Result<Option<softmax::simd::ExpTable<'t>>> {
    let entries = match plan.exp_table {
        0 => None,
        len if len == plan.softmax.exp_table_len() => take_scratch::<i32>(rest, len),
        _ => None,
    };
    match entries {
        Some((t, _)) => Ok(Some(softmax::simd::ExpTable::new(&plan.softmax, t)?)),
        None => Ok(None),
    }
}

/// Token `j`'s columns `at .. at + dh` (one head) in `width`-wide rows.
#[inline(always)]
pub(super) fn head_row(rows: &[i8], width: usize, at: usize, dh: usize, j: usize) -> &[i8] {
    part(rows, j * width + at, dh)
}

/// `Kᵀ` of one head: chunk `block·dp + t` holds keys `16·block ..+16`, dims `2t, 2t + 1` as
/// interleaved pairs, minus zk; zero past `N` and past `dh`.
fn pack_keys<'k>(kt: &mut [Chunk], dp: usize, n: usize, key: impl Fn(usize) -> &'k [i8], zk: i32) {
    kt.fill([0; 32]);
    for j in 0..n {
        let (block, lane) = (j / 16, j % 16);
        let row = key(j);
        for (t, c) in part_mut(kt, block * dp, dp).iter_mut().enumerate() {
            for (half, d) in [2 * t, 2 * t + 1].into_iter().enumerate() {
                if let (Some(&x), Some(dst)) = (row.get(d), c.get_mut(2 * lane + half)) {
                    *dst = (x as i32 - zk) as i16;
                }
            }
        }
    }
}

/// V of one head: chunk `b·kp + j2` holds dims `16b ..+16` of keys `2·j2, 2·j2 + 1` as
/// interleaved pairs, minus zv; zero past `N` and past `dh`. `colsum[d] = Σ_j (v[j,d] − zv)`.
fn pack_values<'v>(
    vp: &mut [Chunk],
    colsum: &mut [i32],
    kp: usize,
    n: usize,
    value: impl Fn(usize) -> &'v [i8],
    zv: i32,
) {
    vp.fill([0; 32]);
    colsum.fill(0);
    for j in 0..n {
        let (j2, half) = (j / 2, j % 2);
        for (d, &x) in value(j).iter().enumerate() {
            let x = x as i32 - zv;
            if let Some(chunk) = vp.get_mut((d / 16) * kp + j2) {
                if let Some(dst) = chunk.get_mut(2 * (d % 16) + half) {
                    *dst = x as i16;
                }
            }
            if let Some(s) = colsum.get_mut(d) {
                *s += x;
            }
        }
    }
}

/// Scores of the block's `ROWS` query rows against every key: row `r`, keys `16·block ..+16` go
/// to `scores[r·kb + block]`.
#[cfg(not(vnni512))]
#[inline(never)]
fn block_scores(kt: &[Chunk], qw: &[u32], scores: &mut [[i32; 16]], kb: usize, dp: usize) {
    let (q0, q1, q2, q3) = (
        part(qw, 0, dp),
        part(qw, dp, dp),
        part(qw, 2 * dp, dp),
        part(qw, 3 * dp, dp),
    );
    for block in 0..kb {
        // Keys 0..8 and 8..16 of the block: one i16x16 half of each chunk.
        let mut s = [[i32x8::ZERO; 2]; ROWS];
        let lanes = part(kt, block * dp, dp)
            .iter()
            .zip(q0)
            .zip(q1)
            .zip(q2)
            .zip(q3);
        for ((((kv, &w0), &w1), &w2), &w3) in lanes {
            let [k0, k1]: [i16x16; 2] = bytemuck::cast(*kv);
            for (a, w) in s.iter_mut().zip([w0, w1, w2, w3]) {
                let q = splat_pair(w);
                a[0] += q.dot(k0);
                a[1] += q.dot(k1);
            }
        }
        for (r, s) in s.iter().enumerate() {
            if let Some(dst) = scores.get_mut(r * kb + block) {
                *dst = bytemuck::cast(s.map(|v| v.to_array()));
            }
        }
    }
}

/// `Σ_j (p[j] − 32768)·(v[j,d] − zv)` (wrapping) for one 16-dim block of V (`vb`: one chunk
/// per key pair) and the block's `ROWS` probability rows (`stride` words apart, `kp` pairs each).
#[cfg(not(vnni512))]
#[inline(never)]
fn block_pv(vb: &[Chunk], probs: &[u32], stride: usize, kp: usize) -> [[i32; 16]; ROWS] {
    let (p0, p1, p2, p3) = (
        part(probs, 0, kp),
        part(probs, stride, kp),
        part(probs, 2 * stride, kp),
        part(probs, 3 * stride, kp),
    );
    let mut acc = [[i32x8::ZERO; 2]; ROWS];
    let lanes = vb.iter().zip(p0).zip(p1).zip(p2).zip(p3);
    for ((((v, &w0), &w1), &w2), &w3) in lanes {
        let [v0, v1]: [i16x16; 2] = bytemuck::cast(*v);
        for (a, w) in acc.iter_mut().zip([w0, w1, w2, w3]) {
            let p = splat_pair(w);
            a[0] += p.dot(v0);
            a[1] += p.dot(v1);
        }
    }
    acc.map(|a| bytemuck::cast(a.map(|v| v.to_array())))
}

#[cfg(vnni512)]
use super::vnni::{block_pv, block_scores};
