//! int8 LayerNorm over the channels of each row (token), integer only at eval time.
//!
//! Per row of `C` int8 values (`x_i − zp = a_i`): `S = Σ a_i`, `d_i = C·a_i − S` (so
//! `d_i / C = a_i − mean`), `V = Σ d_i²` (= `C·(C·Σa_i² − S²)`), and `Q = round(V / C) + E` with
//! `E = round(ε / s_x² · C²)` — so `Q / C² = var + ε` in input units and the normalized value is
//! exactly `z_i = d_i / √Q`. Then:
//! 1. `inv = round(2^46 / √Q)` from an integer square root (`isqrt(Q·2^40)`, u128);
//! 2. `z_i` in Q16: `(d_i·inv + 2^29) >> 30` (i64; `|d_i·inv| ≤ |z_i|·2^46 ≤ 2^52` since
//!    `|z_i| ≤ √C ≤ 64`);
//! 3. `y_i = clamp(zp_out + ((z_i·G_c + B_c + 2^(15+K)) >> (16+K)))` with per-channel
//!    `G_c = round(γ_c / s_out · 2^K)`, `B_c = round(β_c / s_out · 2^(16+K))`
//!    ([`layer_norm_params`], `K` chosen so `|G_c| < 2^23`).
//!
//! A row of equal values with ε = 0 has `Q = 0`: its `z` is defined as 0 (output `β`).
//! Error against f32 on the dequantized input: the Q16 `z` is off by < 2^−15 and `inv` by
//! < 2^−20 relative, so outputs are within 1 LSB of the exactly rounded value (tested).
//! Rows up to [`MAX_CHANNELS`] = 4096 channels.

pub mod reference;
pub mod simd;

use crate::error::{Error, Result};
use crate::tensor::{check_len, check_zero_point_i8, QuantParams};

/// Most channels per row (keeps `V` and `d·inv` inside i64).
pub const MAX_CHANNELS: usize = 4096;

/// A checked LayerNorm.
#[derive(Debug, Clone, Copy)]
pub struct LayerNormPlan<'a> {
    /// Rows (tokens).
    pub rows: usize,
    /// Channels per row.
    pub channels: usize,
    /// Input zero point.
    pub input_zero_point: i32,
    /// `ε·C² / s_x²`, rounded.
    pub epsilon_term: u64,
    /// `γ_c / s_out · 2^K`.
    pub gamma: &'a [i32],
    /// `β_c / s_out · 2^(16+K)`.
    pub beta: &'a [i64],
    /// `K`.
    pub gamma_shift: u32,
    /// Output zero point.
    pub output_zero_point: i32,
}

/// Fills the per-channel `G` and `B` arrays from f32 `γ`, `β` and the output scale; returns `K`.
/// Validates everything before writing, so an error leaves the arrays untouched.
pub fn layer_norm_params(
    gamma: &[f32],
    beta: &[f32],
    output_scale: f32,
    g: &mut [i32],
    b: &mut [i64],
) -> Result<u32> {
    crate::tensor::check_scale(output_scale)?;
    let c = gamma.len();
    if beta.len() != c || g.len() != c || b.len() != c {
        return Err(Error::QuantArrayLength {
            expected: c,
            actual: beta.len().min(g.len()).min(b.len()),
        });
    }
    let mut max = 0f64;
    for (&ga, &be) in gamma.iter().zip(beta) {
        if !ga.is_finite() || !be.is_finite() {
            return Err(Error::InvalidScale);
        }
        max = max.max((ga as f64 / output_scale as f64).abs());
    }
    // Largest K ≤ 30 with max·2^K < 2^23.
    let mut k: u32 = 30;
    while k > 0 && max * (1u64 << k) as f64 >= (1u64 << 23) as f64 {
        k -= 1;
    }
    if max * (1u64 << k) as f64 >= (1u64 << 23) as f64 {
        return Err(Error::InvalidMultiplier);
    }
    let bscale = (1u64 << (16 + k)) as f64 / output_scale as f64;
    for &be in beta {
        if (be as f64 * bscale).abs() >= (1u64 << 52) as f64 {
            return Err(Error::InvalidMultiplier);
        }
    }
    for i in 0..c {
        g[i] = crate::fixed::round_half_away(
            gamma[i] as f64 / output_scale as f64 * (1u64 << k) as f64,
        ) as i32;
        b[i] = crate::fixed::round_half_away(beta[i] as f64 * bscale) as i64;
    }
    Ok(k)
}

impl<'a> LayerNormPlan<'a> {
    /// Checks everything once.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        rows: usize,
        channels: usize,
        input: QuantParams,
        epsilon: f32,
        gamma: &'a [i32],
        beta: &'a [i64],
        gamma_shift: u32,
        output_zero_point: i32,
    ) -> Result<Self> {
        if rows == 0 || channels == 0 {
            return Err(Error::ZeroDimension);
        }
        if channels > MAX_CHANNELS {
            return Err(Error::AccumulationTooDeep);
        }
        rows.checked_mul(channels)
            .filter(|&n| n <= i32::MAX as usize / 4)
            .ok_or(Error::SizeOverflow)?;
        let input = QuantParams::new(input.scale, input.zero_point)?;
        check_zero_point_i8(output_zero_point)?;
        check_len(gamma.len(), channels)?;
        check_len(beta.len(), channels)?;
        if !(epsilon.is_finite() && epsilon >= 0.0) || gamma_shift > 30 {
            return Err(Error::InvalidScale);
        }
        let c2 = (channels * channels) as f64;
        let e = epsilon as f64 / (input.scale as f64 * input.scale as f64) * c2;
        // Past 2^60 the variance no longer matters next to ε: saturate.
        let epsilon_term = if e >= (1u64 << 60) as f64 {
            1u64 << 60
        } else {
            crate::fixed::round_half_away(e) as u64
        };
        if gamma.iter().any(|&g| g.unsigned_abs() >= 1 << 23)
            || beta.iter().any(|&b| b.unsigned_abs() >= 1 << 52)
        {
            return Err(Error::InvalidMultiplier);
        }
        Ok(LayerNormPlan {
            rows,
            channels,
            input_zero_point: input.zero_point,
            epsilon_term,
            gamma,
            beta,
            gamma_shift,
            output_zero_point,
        })
    }

    /// `inv = round(2^46 / √Q)` for `Q = round(V / C) + E` (0 when `Q = 0`).
    #[inline]
    pub fn inverse_std(&self, v: i64) -> i64 {
        let c = self.channels as u64;
        // `checked_div`: plans have C ≥ 1; it keeps a division-by-zero panic out of the build.
        let q = ((v as u64 + c / 2).checked_div(c).unwrap_or(0)).saturating_add(self.epsilon_term);
        crate::fixed_math::inverse_sqrt_q46(q)
    }

    /// Steps 2–3 for element `i` (channel `c`) of a row with sum `s` and `inv`.
    #[inline(always)]
    pub fn output(&self, a: i32, s: i64, inv: i64, c: usize) -> i8 {
        let d = self.channels as i64 * a as i64 - s;
        let z = (d * inv + (1 << 29)) >> 30;
        let k = self.gamma_shift;
        // γ and β have C entries (checked by the plan); `get` keeps the access panic-free.
        let gamma = self.gamma.get(c).copied().unwrap_or(0) as i64;
        let beta = self.beta.get(c).copied().unwrap_or(0);
        let y = (z * gamma + beta + (1i64 << (15 + k))) >> (16 + k);
        (y + self.output_zero_point as i64).clamp(-128, 127) as i8
    }
}

/// Runs LayerNorm (fast path, or the reference under `force-scalar`).
pub fn eval(plan: &LayerNormPlan<'_>, input: &[i8], output: &mut [i8]) -> Result<()> {
    if cfg!(feature = "force-scalar") {
        reference::eval(plan, input, output)
    } else {
        simd::eval(plan, input, output)
    }
}
