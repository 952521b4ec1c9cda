//! Host helpers for the core's pillar stage: quantize an f32 point-feature net (BN folded) with
//! the per-feature scales folded into the weights, and own the arrays the plan borrows.

use super::{quantize_bias, quantize_weights};
use crate::reference::pillars::PillarNetF32;
use xalign_core::fixed::quantize_multiplier;
use xalign_core::kernels::pillars::{
    self, feature_scales, PillarNet, PillarParams, PillarPlan, PillarStats, DECORATED_FEATURES,
};
use xalign_core::tensor::Requant;
use xalign_core::Error;

/// The int8 point net and its requantization, owned.
#[derive(Debug, Clone)]
pub struct OwnedPillarNet {
    /// Output channels.
    pub channels: usize,
    /// `[C, 9]` int8, `W'[c, f] = W[c, f]·s_f` quantized per output channel.
    pub weights: Vec<i8>,
    /// Weight scale per output channel.
    pub weight_scales: Vec<f32>,
    /// Bias at the weight scale (the FC input scale is 1).
    pub bias: Vec<i32>,
    /// Q31 multipliers `s_w[c] / s_out`.
    pub multipliers: Vec<i32>,
    /// Shifts.
    pub shifts: Vec<i32>,
    /// Canvas scale.
    pub output_scale: f32,
    /// Canvas zero point (also the ReLU clamp).
    pub output_zero_point: i32,
}

impl OwnedPillarNet {
    /// Quantizes `net` for `params`, with canvas quantization `(output_scale, output_zero_point)`.
    pub fn quantize(
        params: &PillarParams,
        net: &PillarNetF32,
        output_scale: f32,
        output_zero_point: i32,
    ) -> Result<Self, Error> {
        let s = feature_scales(params);
        let folded: Vec<f32> = net
            .weights
            .iter()
            .enumerate()
            .map(|(i, &w)| w * s[i % DECORATED_FEATURES])
            .collect();
        let (weights, weight_scales) = quantize_weights(&folded, net.channels);
        let bias = quantize_bias(&net.bias, 1.0, &weight_scales);
        let mut multipliers = Vec::new();
        let mut shifts = Vec::new();
        for &ws in &weight_scales {
            let q = quantize_multiplier(ws as f64 / output_scale as f64)?;
            multipliers.push(q.multiplier);
            shifts.push(q.shift);
        }
        Ok(OwnedPillarNet {
            channels: net.channels,
            weights,
            weight_scales,
            bias,
            multipliers,
            shifts,
            output_scale,
            output_zero_point,
        })
    }

    /// The borrowed view the core plan takes (ReLU: the clamp starts at the zero point).
    pub fn net(&self) -> PillarNet<'_> {
        PillarNet {
            channels: self.channels,
            weights: &self.weights,
            bias: &self.bias,
            requant: Requant {
                multipliers: &self.multipliers,
                shifts: &self.shifts,
                output_zero_point: self.output_zero_point,
                act_min: self.output_zero_point,
                act_max: 127,
            },
        }
    }
}

/// Plans and runs the int8 pillar stage once (scratch allocated here).
pub fn pillars_i8(
    params: PillarParams,
    net: &OwnedPillarNet,
    sweep: &[u8],
) -> Result<(Vec<i8>, PillarStats), Error> {
    let plan = PillarPlan::new(params, net.net())?;
    let mut canvas = vec![0i8; plan.canvas_len()];
    let mut scratch = vec![0u8; plan.scratch_bytes];
    let stats = pillars::eval(&plan, sweep, &mut canvas, &mut scratch)?;
    Ok((canvas, stats))
}
