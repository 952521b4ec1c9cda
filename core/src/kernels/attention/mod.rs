//! int8 multi-head scaled dot-product attention (the specification: one query row at a time).
//!
//! Inputs token-major (`[N, H·dh]`, head `h` in columns `h·dh .. (h+1)·dh` — the NHWC layout of
//! an `H'×W'` patch grid is already token-major): Q, K, V int8 per-tensor affine. For each head
//! and query row `i`:
//! 1. `s[j] = Σ_d (q[i,d] − zq)(k[j,d] − zk)`, i32, at scale `sq·sk`;
//! 2. `p = softmax(β·s)` by [`crate::kernels::softmax`]'s i32-score variant: **u16**
//!    probabilities `p/65536` (8 bits would round every weight of a 4096-key row to zero);
//! 3. `o[i,d] = Σ_j p[j]·(v[j,d] − zv)`, i32, requantized with `M = sv / (65536·so)`.
//!
//! Memory, never N×N. Two fast paths, chosen by the scratch the caller gives (both bit-identical
//! to the reference):
//! - **row** ([`AttentionPlan::min_scratch_bytes`], which the reference also takes): one row of
//!   `N` i32 scores, `N` u16 probabilities, `dh` i32 accumulators and the query row as i16 —
//!   O(N + dh) (4096 tokens, 32 per head: 24 773 bytes);
//! - **blocked** ([`AttentionPlan::scratch_bytes`], what the compiler reserves): K and V of one
//!   head packed once as i16 pairs for `pmaddwd`, and four query rows of scores at a time
//!   (`blocked.rs`) — O(N·dh) (4096 tokens, 32 per head: 622 990 bytes), plus, where it pays,
//!   the softmax's exponential table (one i32 per possible score difference: 4 bytes / unit
//!   of `31/(β·sq·sk)`), so the rows' exponentials are look-ups.
//!
//! A model whose arena was sized for the row path still loads and runs (the interpreter checks
//! the minimum).
//!
//! Overflow: `|q − zq|, |k − zk| ≤ 255`, so a score is at most `dh·65 025` (`dh ≤ 32 767`).
//! The probabilities of a row sum to at most `65 536 + N/2` (each rounds by ≤ ½), so with
//! `|v − zv| ≤ 255`, `|o| ≤ 255·(65 536 + N/2) < 2^25` for every `N ≤ 65 535`.

#[cfg(all(vnni512, not(feature = "single-rounding")))]
#[allow(unsafe_code)]
mod amx;
pub mod blocked;
pub mod reference;
pub mod simd;
#[cfg(vnni512)]
#[allow(unsafe_code)]
mod vnni;

use super::simd_util::scratch_bytes_for;
use super::softmax::{self, SoftmaxPlan};
use crate::error::{Error, Result};
use crate::tensor::{check_len, QuantParams, Requant};

/// Most tokens one plan attends over (the softmax's Q16.15 row sum).
pub const MAX_TOKENS: usize = 65_535;

/// A checked attention.
#[derive(Debug, Clone, Copy)]
pub struct AttentionPlan<'a> {
    /// Tokens.
    pub tokens: usize,
    /// Heads.
    pub heads: usize,
    /// Dimensions per head.
    pub head_dim: usize,
    /// Quantization of Q, K and V.
    pub q: QuantParams,
    /// K.
    pub k: QuantParams,
    /// V.
    pub v: QuantParams,
    /// The softmax of the score rows.
    pub softmax: SoftmaxPlan,
    /// Requantization of `P·V` (per-tensor, `sv / (256·so)`).
    pub requant: Requant<'a>,
    /// Entries of the exponential table the blocked path fills in its scratch (the softmax's
    /// [`SoftmaxPlan::exp_table_len`]), or 0 when the plan computes every exponential. The
    /// table is filled as far as the rows reach (`softmax::simd::ExpTable`), at most one
    /// exponential per possible score difference, so it is used where a call has at least as
    /// many scores as entries and it fits [`softmax::MAX_EXP_TABLE`].
    pub exp_table: usize,
    /// Scratch bytes of the blocked fast path and its exponential table (what callers should
    /// give `eval`).
    pub scratch_bytes: usize,
    /// Scratch bytes `eval` needs at least (the row path and the reference).
    pub min_scratch_bytes: usize,
    /// Scratch bytes of the AMX path (`amx.rs`: its buffers, then the exponential table), which
    /// runs where the CPU and OS have AMX, heads are at most [`AMX_MAX_HEAD_DIM`] dims and the
    /// scratch holds its buffers (with the table where it holds all of these); 0 for wider
    /// heads. Optional, like the blocked path's.
    pub amx_bytes: usize,
}

/// Query rows per block of the AMX path (the tiles' rows).
pub(crate) const AMX_ROWS: usize = 16;

/// Largest head the AMX path takes: one 64-byte tile row per query.
pub const AMX_MAX_HEAD_DIM: usize = 64;

/// The AMX path's buffers (`amx.rs`) for `tokens` keys of `head_dim` dims; on every build, so
/// that [`AttentionPlan::amx_bytes`] is the same everywhere.
#[derive(Debug, Clone, Copy)]
pub(crate) struct AmxLayout {
    /// Blocks of sixteen keys.
    pub(crate) kb: usize,
    /// Dwords per key (`⌈dh/4⌉`).
    pub(crate) dq: usize,
    /// Keys rounded up to whole 64-key chunks.
    pub(crate) k64: usize,
    /// Blocks of sixteen dims.
    pub(crate) db: usize,
}

impl AmxLayout {
    pub(crate) const fn new(tokens: usize, head_dim: usize) -> Self {
        AmxLayout {
            kb: tokens.div_ceil(16),
            dq: head_dim.div_ceil(4),
            k64: tokens.div_ceil(64) * 64,
            db: head_dim.div_ceil(16),
        }
    }

    /// Bytes of each buffer, in the order the path cuts them from its scratch (each a whole
    /// number of 64-byte lines): `Kᵀ` (`kb·dq` lines), the per-key corrections (`kb`), V
    /// (`db·k64/4`), the query staging (16), the scores, in place of which the exponentials
    /// go (`16·score_row/16` lines), the probabilities' two byte planes (`2·16` rows of
    /// `plane_row` bytes), two accumulator stores (32 lines).
    pub(crate) const fn parts(&self) -> [usize; 7] {
        [
            64 * self.kb * self.dq,
            64 * self.kb,
            16 * self.db * self.k64,
            64 * AMX_ROWS,
            64 * AMX_ROWS * (self.kb + 1),
            2 * AMX_ROWS * (self.k64 + 64),
            2 * 64 * AMX_ROWS,
        ]
    }

    /// 64-byte lines of all the buffers ([`AmxLayout::parts`]).
    pub(crate) const fn lines(&self) -> usize {
        let p = self.parts();
        (p[0] + p[1] + p[2] + p[3] + p[4] + p[5] + p[6]) / 64
    }

    /// i32 elements from one query row's scores to the next: the keys' 16-key blocks and one
    /// spare block, so that the 16 rows a tile stores do not all fall in one L1 set (at 4096
    /// keys rows 16 KiB apart did; with the spare block and `plane_row`'s spare line the
    /// 4096-token bench went from 127–131 to 121–122 ms).
    #[cfg_attr(not(all(vnni512, not(feature = "single-rounding"))), allow(dead_code))]
    pub(crate) const fn score_row(&self) -> usize {
        16 * (self.kb + 1)
    }

    /// Bytes from one query row's probability bytes to the next (in each plane): the keys
    /// rounded up to 64 and one spare line, for the same reason.
    #[cfg_attr(not(all(vnni512, not(feature = "single-rounding"))), allow(dead_code))]
    pub(crate) const fn plane_row(&self) -> usize {
        self.k64 + 64
    }

    /// Scratch bytes of the buffers (from any alignment).
    pub(crate) const fn scratch_bytes(&self) -> usize {
        // 64-byte lines on a 64-byte boundary (`take_scratch::<__m512i>`): up to 63 to skip.
        64 * self.lines() + 63
    }
}

impl<'a> AttentionPlan<'a> {
    /// `beta` is the score scale (1/√dh for standard attention). `requant` maps `P·V`
    /// accumulators to the output: from [`pv_multiplier`].
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        tokens: usize,
        heads: usize,
        head_dim: usize,
        q: QuantParams,
        k: QuantParams,
        v: QuantParams,
        beta: f32,
        requant: Requant<'a>,
    ) -> Result<Self> {
        if tokens == 0 || heads == 0 || head_dim == 0 {
            return Err(Error::ZeroDimension);
        }
        if tokens > MAX_TOKENS || head_dim > 32_767 {
            return Err(Error::AccumulationTooDeep);
        }
        let q = QuantParams::new(q.scale, q.zero_point)?;
        let k = QuantParams::new(k.scale, k.zero_point)?;
        let v = QuantParams::new(v.scale, v.zero_point)?;
        heads
            .checked_mul(head_dim)
            .and_then(|w| w.checked_mul(tokens))
            .filter(|&n| n <= i32::MAX as usize / 4)
            .ok_or(Error::SizeOverflow)?;
        requant.validate(1)?;
        let softmax = SoftmaxPlan::new_scores(1, tokens, q.scale as f64 * k.scale as f64, beta)?;
        let min_scratch_bytes = scratch_bytes_for::<i32>(tokens + head_dim)
            + scratch_bytes_for::<u16>(tokens)
            + scratch_bytes_for::<i16>(head_dim.div_ceil(16) * 16);
        let table = softmax.exp_table_len();
        let scores = heads.saturating_mul(tokens).saturating_mul(tokens); // 32-bit usize too
        let exp_table = if table <= softmax::MAX_EXP_TABLE && scores >= table {
            table
        } else {
            0
        };
        let scratch_bytes = blocked::Layout::new(tokens, head_dim)
            .scratch_bytes()
            .checked_add(scratch_bytes_for::<i32>(exp_table))
            .ok_or(Error::SizeOverflow)?
            .max(min_scratch_bytes);
        let amx_bytes = if head_dim <= AMX_MAX_HEAD_DIM {
            AmxLayout::new(tokens, head_dim)
                .scratch_bytes()
                .checked_add(scratch_bytes_for::<i32>(exp_table))
                .ok_or(Error::SizeOverflow)?
        } else {
            0
        };
        Ok(AttentionPlan {
            tokens,
            heads,
            head_dim,
            q,
            k,
            v,
            softmax,
            requant,
            exp_table,
            scratch_bytes,
            min_scratch_bytes,
            amx_bytes,
        })
    }

    /// Elements of Q, K, V and the output.
    pub fn len(&self) -> usize {
        self.tokens * self.heads * self.head_dim
    }

    /// Always false (plans reject empty shapes).
    pub fn is_empty(&self) -> bool {
        false
    }

    pub(crate) fn check_io(&self, q: &[i8], k: &[i8], v: &[i8], out: &[i8]) -> Result<()> {
        for n in [q.len(), k.len(), v.len(), out.len()] {
            check_len(n, self.len())?;
        }
        Ok(())
    }
}

/// The `P·V` multiplier `sv / (65536·so)` as TFLite-style (multiplier, shift).
pub fn pv_multiplier(v_scale: f32, output_scale: f32) -> Result<crate::fixed::QuantizedMultiplier> {
    crate::tensor::check_scale(v_scale)?;
    crate::tensor::check_scale(output_scale)?;
    crate::fixed::quantize_multiplier(v_scale as f64 / (65536.0 * output_scale as f64))
}

/// [`eval`] with an exponential table the caller keeps across calls (a
/// `softmax::simd::ExpTable` of [`AttentionPlan::softmax`]'s
/// [`SoftmaxPlan::exp_table_len`] entries, `i32`): the fast paths look the rows' exponentials
/// up in it, extending it as they go, instead of in a table filled in the scratch on every
/// call — so only the first calls pay for its entries. Bit-identical to [`eval`] (every entry
/// is the reference's exponential of its difference). The interpreter keeps one per attention
/// node where the arena has room past the model's plan (`model::Interpreter::table_bytes`).
///
/// A table made for another scaling (`ExpTable::serves`) is refused (`ShapeMismatch`) with
/// nothing written. Under `force-scalar` the reference runs and the table is not touched.
#[allow(clippy::too_many_arguments)]
pub fn eval_with_table(
    plan: &AttentionPlan<'_>,
    q: &[i8],
    k: &[i8],
    v: &[i8],
    out: &mut [i8],
    scratch: &mut [u8],
    table: &mut softmax::simd::ExpTable<'_>,
) -> Result<()> {
    if !table.serves(&plan.softmax) {
        return Err(Error::ShapeMismatch);
    }
    if cfg!(feature = "force-scalar") {
        reference::eval(plan, q, k, v, out, scratch)
    } else {
        simd::eval_with(plan, q, k, v, out, scratch, Some(table))
    }
}

/// Runs attention (fast path, or the reference under `force-scalar`).
pub fn eval(
    plan: &AttentionPlan<'_>,
    q: &[i8],
    k: &[i8],
    v: &[i8],
    out: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    if cfg!(feature = "force-scalar") {
        reference::eval(plan, q, k, v, out, scratch)
    } else {
        simd::eval(plan, q, k, v, out, scratch)
    }
}
