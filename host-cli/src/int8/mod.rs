//! Host-side int8 quantization helpers and blocks composed from `xalign-core` kernels: the
//! calibration and weight quantization rules written once, and X-Align blocks run end to end in
//! int8 from their f32 ONNX export so their error can be measured against the f32 engine.

pub mod attention_fuser;
pub mod bev_pool;
pub mod pillars;
pub mod sdta;
pub mod sdta_fuser;

use crate::tensor::Tensor;

/// Per-tensor asymmetric int8 parameters covering `[lo, hi]` (widened to include 0, so zero is
/// exact): `scale = (hi − lo)/255`, `zp = round(−128 − lo/scale)`.
pub fn int8_params(lo: f32, hi: f32) -> (f32, i32) {
    let (lo, hi) = (lo.min(0.0), hi.max(0.0));
    let scale = if hi > lo { (hi - lo) / 255.0 } else { 1e-6 };
    let zp = (-128.0 - lo / scale).round().clamp(-128.0, 127.0) as i32;
    (scale, zp)
}

/// Symmetric scale for a signed type with `qmax` (127 for int8, 32767 for i16) covering `|v|`.
pub fn symmetric_scale(max_abs: f32, qmax: f32) -> f32 {
    if max_abs > 0.0 {
        max_abs / qmax
    } else {
        1e-6
    }
}

/// Min and max over every value of a tensor list (e.g. one tensor over calibration frames).
pub fn range(ts: &[&Tensor]) -> (f32, f32) {
    let mut lo = f32::INFINITY;
    let mut hi = f32::NEG_INFINITY;
    for t in ts {
        for &v in t.as_f32().unwrap_or(&[]) {
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    if lo > hi {
        (0.0, 0.0)
    } else {
        (lo, hi)
    }
}

/// Quantizes f32 values to int8 with round-half-away and saturation.
pub fn quantize_i8(v: &[f32], scale: f32, zp: i32) -> Vec<i8> {
    v.iter()
        .map(|&x| ((x / scale).round() as i32 + zp).clamp(-128, 127) as i8)
        .collect()
}

/// Per-output-channel symmetric int8 weights: `(weights, scales)` for `rows` rows of `per`.
pub fn quantize_weights(w: &[f32], rows: usize) -> (Vec<i8>, Vec<f32>) {
    let per = w.len() / rows.max(1);
    let mut q = Vec::with_capacity(w.len());
    let mut scales = Vec::with_capacity(rows);
    for r in 0..rows {
        let row = &w[r * per..(r + 1) * per];
        let s = symmetric_scale(row.iter().fold(0.0f32, |a, v| a.max(v.abs())), 127.0);
        scales.push(s);
        q.extend(
            row.iter()
                .map(|&x| (x / s).round().clamp(-127.0, 127.0) as i8),
        );
    }
    (q, scales)
}

/// Bias at `input_scale · weight_scale[m]`, rounded, saturated to i32.
pub fn quantize_bias(b: &[f32], input_scale: f32, weight_scales: &[f32]) -> Vec<i32> {
    b.iter()
        .zip(weight_scales)
        .map(|(&v, &ws)| {
            (v as f64 / (input_scale as f64 * ws as f64))
                .round()
                .clamp(i32::MIN as f64, i32::MAX as f64) as i32
        })
        .collect()
}

/// Signal-to-quantization-noise ratio in dB of `got` against `want`.
pub fn sqnr_db(want: &[f32], got: &[f32]) -> f64 {
    let signal: f64 = want.iter().map(|&v| (v as f64).powi(2)).sum();
    let noise: f64 = want
        .iter()
        .zip(got)
        .map(|(&a, &b)| (a as f64 - b as f64).powi(2))
        .sum();
    if noise == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (signal / noise).log10()
    }
}

/// NCHW (N = 1) → NHWC.
pub fn nchw_to_nhwc(v: &[f32], c: usize, h: usize, w: usize) -> Vec<f32> {
    let mut out = vec![0.0; v.len()];
    for ch in 0..c {
        for y in 0..h {
            for x in 0..w {
                out[(y * w + x) * c + ch] = v[(ch * h + y) * w + x];
            }
        }
    }
    out
}

/// The dims of a constant of rank exactly `N` (weights read from a model file, which may lie).
pub(crate) fn dims<const N: usize>(
    t: &Tensor,
    what: &str,
) -> Result<[usize; N], crate::onnx::Error> {
    <[usize; N]>::try_from(t.shape.as_slice()).map_err(|_| {
        crate::onnx::Error::Model(format!(
            "{what} must have rank {N}, has shape {:?}",
            t.shape
        ))
    })
}

/// Input `i` of a node (optional inputs such as a bias may be absent), or an error naming it.
pub(crate) fn nth(n: &crate::onnx::Node, i: usize) -> Result<&str, crate::onnx::Error> {
    n.inputs
        .get(i)
        .filter(|s| !s.is_empty())
        .map(String::as_str)
        .ok_or_else(|| {
            crate::onnx::Error::Model(format!("node '{}' ({}) has no input {i}", n.name, n.op))
        })
}

/// A named constant of the graph, or an error naming it.
#[allow(dead_code)]
pub(crate) fn constant<'g>(
    g: &'g crate::onnx::Graph,
    name: &str,
) -> Result<&'g Tensor, crate::onnx::Error> {
    g.initializers.get(name).ok_or_else(|| {
        crate::onnx::Error::Model(format!("'{name}' must be a constant of the model"))
    })
}

/// Camera and LiDAR BEV (NCHW f32, `c1` and `c2` channels) concatenated along channels, NHWC,
/// quantized with one shared `q` (so the concat is a byte copy in a deployed model).
pub fn concat_bev_i8(
    cam: &Tensor,
    lidar: &Tensor,
    (c1, c2, h, w): (usize, usize, usize, usize),
    q: (f32, i32),
) -> Result<Vec<i8>, crate::onnx::Error> {
    let bad = || {
        crate::onnx::Error::Model("camera and LiDAR BEV must be f32 of the export's size".into())
    };
    let (fa, fb) = (
        cam.as_f32().ok_or_else(bad)?,
        lidar.as_f32().ok_or_else(bad)?,
    );
    if fa.len() != c1 * h * w || fb.len() != c2 * h * w {
        return Err(bad());
    }
    let (a, b) = (nchw_to_nhwc(fa, c1, h, w), nchw_to_nhwc(fb, c2, h, w));
    let mut cat = Vec::with_capacity(h * w * (c1 + c2));
    for p in 0..h * w {
        cat.extend_from_slice(&a[p * c1..(p + 1) * c1]);
        cat.extend_from_slice(&b[p * c2..(p + 1) * c2]);
    }
    Ok(quantize_i8(&cat, q.0, q.1))
}

/// ONNX ConvTranspose weights `[C_in, C_out, kh, kw]` → the core's OHWI `[C_out, kh, kw, C_in]`.
pub fn convt_to_ohwi(v: &[f32], ci: usize, co: usize, kh: usize, kw: usize) -> Vec<f32> {
    let mut out = vec![0f32; v.len()];
    for i in 0..ci {
        for o in 0..co {
            for y in 0..kh {
                for x in 0..kw {
                    out[((o * kh + y) * kw + x) * ci + i] = v[((i * co + o) * kh + y) * kw + x];
                }
            }
        }
    }
    out
}

/// OIHW → OHWI weights.
pub fn oihw_to_ohwi(v: &[f32], o: usize, i: usize, h: usize, w: usize) -> Vec<f32> {
    let mut out = vec![0.0; v.len()];
    for a in 0..o {
        for b in 0..i {
            for y in 0..h {
                for x in 0..w {
                    out[((a * h + y) * w + x) * i + b] = v[((a * i + b) * h + y) * w + x];
                }
            }
        }
    }
    out
}

/// An (scale, zero point) pair.
pub(crate) type Q = (f32, i32);

/// A conv/FC layer: quantized weights, bias and per-channel requantization.
#[derive(Debug, Clone)]
pub(crate) struct Layer {
    pub(crate) weights: Vec<i8>,
    pub(crate) bias: Vec<i32>,
    m: Vec<i32>,
    s: Vec<i32>,
    pub(crate) out: Q,
    act: (i32, i32),
}

/// How a layer's per-channel multipliers follow from its scales (`per_channel_multipliers` for
/// conv/FC, `deform::requant_multipliers` for the deformable conv's Q4 samples).
pub(crate) type MultiplierRule =
    fn(f32, &[f32], f32, &mut [i32], &mut [i32]) -> xalign_core::Result<()>;

impl Layer {
    /// A conv/FC layer with the full int8 output range.
    pub(crate) fn new(
        w: &[f32],
        b: &[f32],
        rows: usize,
        in_scale: f32,
        out: Q,
    ) -> Result<Layer, crate::onnx::Error> {
        Self::with(
            w,
            b,
            rows,
            in_scale,
            out,
            (-128, 127),
            xalign_core::tensor::per_channel_multipliers,
        )
    }

    /// Per-channel symmetric weights, bias at `in_scale·s_w`, multipliers by `rule`, output
    /// clamped to `act` (a fused ReLU, or the i16 range of an offset conv).
    pub(crate) fn with(
        w: &[f32],
        b: &[f32],
        rows: usize,
        in_scale: f32,
        out: Q,
        act: (i32, i32),
        rule: MultiplierRule,
    ) -> Result<Layer, crate::onnx::Error> {
        let (weights, ws) = quantize_weights(w, rows);
        let bias = quantize_bias(b, in_scale, &ws);
        let (mut m, mut s) = (vec![0; rows], vec![0; rows]);
        rule(in_scale, &ws, out.0, &mut m, &mut s)
            .map_err(|e| crate::onnx::Error::Model(format!("int8 layer: {e}")))?;
        Ok(Layer {
            weights,
            bias,
            m,
            s,
            out,
            act,
        })
    }
    pub(crate) fn requant(&self) -> xalign_core::tensor::Requant<'_> {
        xalign_core::tensor::Requant {
            multipliers: &self.m,
            shifts: &self.s,
            output_zero_point: self.out.1,
            act_min: self.act.0,
            act_max: self.act.1,
        }
    }
}
