//! int8 cross-covariance ("transposed", channel) attention of XCiT and EdgeNeXt's SDTA block:
//! per head `h` of `H`, with `d = C/H` channels, `q`, `k`, `v` token-major `[N, C]` (head `h` in
//! columns `h·d .. (h+1)·d`),
//!
//! ```text
//! S_h[i, j] = Σ_n (q[n, h·d + i] − z_q)·(k[n, h·d + j] − z_k)     i32, scale s_q·s_k
//! P_h[i, ·] = softmax(β_h · s_q·s_k · S_h[i, ·])                 u16, Σ_j P = 2^16
//! y[n, h·d + i] = requant(Σ_j P_h[i, j]·(v[n, h·d + j] − z_v))   M = s_v / (2^16·s_y)
//! ```
//!
//! The attention is between channels, so its matrix is `d × d` and the tokens are the
//! contraction. In the SDTA block `q` and `k` are L2-normalized along the tokens first (op 18,
//! scale 1/127), so `S` holds cosines at 1/127², and `β_h` is the head's learned temperature.
//!
//! Number formats: the scores are exact i32 (no rounding before the softmax); the softmax is the
//! attention op's i32-score softmax to u16 probabilities (docs/quantization.md, "Softmax,
//! attention, LayerNorm"), one plan per head for its `β_h`; `P·V` is exact in i32 and rounded
//! once. Overflow: `|S| ≤ N·128·128 < 2^31` needs `N ≤` [`MAX_TOKENS`]; `Σ_j P = 2^16` and
//! `|v − z_v| ≤ 255` bound `|P·V|` by `2^16·255 < 2^24` whatever `d`.

pub mod reference;

use crate::error::{Error, Result};
use crate::kernels::simd_util::scratch_bytes_for;
use crate::kernels::softmax::SoftmaxPlan;
use crate::tensor::{check_len, QuantParams, Requant};

/// Most tokens (the scores' contraction: `N·2^14 < 2^31`).
pub const MAX_TOKENS: usize = 131_071;
/// Most channels per head (the softmax row).
pub const MAX_HEAD_CHANNELS: usize = crate::kernels::softmax::MAX_DEPTH_SCORES;

/// A checked channel attention.
#[derive(Debug, Clone, Copy)]
pub struct ChannelAttentionPlan<'a> {
    /// Tokens `N`.
    pub tokens: usize,
    /// Channels `C`.
    pub channels: usize,
    /// Heads `H` (`C / H` channels each).
    pub heads: usize,
    /// Quantization of q, k and v.
    pub q: QuantParams,
    /// Quantization of k.
    pub k: QuantParams,
    /// Quantization of v.
    pub v: QuantParams,
    /// Each head's β as f32 bits (finite, > 0).
    pub betas: &'a [i32],
    /// Output requantization of `P·V` (one multiplier, `M = s_v / (2^16·s_y)`).
    pub requant: Requant<'a>,
    /// Scratch bytes: one score row (i32) and one probability row (u16) of `d`.
    pub scratch_bytes: usize,
}

impl<'a> ChannelAttentionPlan<'a> {
    /// Checks shapes, quantization, every head's β and the requantization.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        tokens: usize,
        channels: usize,
        heads: usize,
        q: QuantParams,
        k: QuantParams,
        v: QuantParams,
        betas: &'a [i32],
        requant: Requant<'a>,
    ) -> Result<Self> {
        if tokens == 0 || channels == 0 || heads == 0 {
            return Err(Error::ZeroDimension);
        }
        if !channels.is_multiple_of(heads) {
            return Err(Error::InvalidGroups);
        }
        let d = channels / heads;
        if tokens > MAX_TOKENS || d > MAX_HEAD_CHANNELS {
            return Err(Error::AccumulationTooDeep);
        }
        tokens
            .checked_mul(channels)
            .filter(|&n| n <= i32::MAX as usize / 4)
            .ok_or(Error::SizeOverflow)?;
        let (q, k, v) = (
            QuantParams::new(q.scale, q.zero_point)?,
            QuantParams::new(k.scale, k.zero_point)?,
            QuantParams::new(v.scale, v.zero_point)?,
        );
        check_len(betas.len(), heads)?;
        requant.validate(1)?;
        let plan = ChannelAttentionPlan {
            tokens,
            channels,
            heads,
            q,
            k,
            v,
            betas,
            requant,
            scratch_bytes: scratch_bytes_for::<i32>(d) + scratch_bytes_for::<u16>(d),
        };
        for h in 0..heads {
            plan.softmax(h)?;
        }
        Ok(plan)
    }

    /// Channels per head.
    pub fn head_channels(&self) -> usize {
        self.channels.checked_div(self.heads).unwrap_or(0)
    }

    /// Head `h`'s softmax over a row of `d` scores at `s_q·s_k` with its β.
    pub fn softmax(&self, h: usize) -> Result<SoftmaxPlan> {
        let beta = f32::from_bits(*self.betas.get(h).ok_or(Error::ShapeMismatch)? as u32);
        SoftmaxPlan::new_scores(
            1,
            self.head_channels(),
            self.q.scale as f64 * self.k.scale as f64,
            beta,
        )
    }

    /// Multiply-accumulates per run: `S` and `P·V`, `2·N·d²` per head.
    pub fn macs(&self) -> u64 {
        let d = self.head_channels() as u64;
        2 * self.tokens as u64 * d * d * self.heads as u64
    }
}

/// Runs the channel attention (the reference is also the fast path: the `d × d` matrices are
/// small next to the projections around them).
pub fn eval(
    plan: &ChannelAttentionPlan<'_>,
    q: &[i8],
    k: &[i8],
    v: &[i8],
    out: &mut [i8],
    scratch: &mut [u8],
) -> Result<()> {
    reference::eval(plan, q, k, v, out, scratch)
}
