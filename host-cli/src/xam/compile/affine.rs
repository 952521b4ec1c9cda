//! Per-channel affine ops with constants: `x · a`, `x + b`, `x − b`, `b − x`, `x / a` where the
//! constant holds one value per channel of a map (ConvNeXt's and SDTA's layer scale γ, a
//! per-channel normalisation `(x − mean[c]) / std[c]`). Each is a depthwise 1 × 1 convolution
//! (`groups = C`, weight `a[c]` or ±1, bias `b[c]`) lowered as an ONNX `Conv` would be: weights
//! per channel (one int8 weight at ±127 per channel, so the scale is exact), bias int32 at
//! `s_x·s_w[c]`, TFLite's requantization, and a following Relu / Clip(0, ·) fused.
//!
//! A constant of one element is a pointwise table instead (`pointwise.rs`), which comes first.
//! The map must be 4-D in the model: an NCHW map with a constant shaped `[C, 1, 1]` (any leading
//! ones), or a channels-last `[N, H, W, C]` map or tokens `[.., N, C]` kept as a 4-D map with a
//! constant shaped `[C]`.

use super::{lower_linear, Ctx};
use crate::onnx::{passes::ValueShape, Attr, Error, Node};
use crate::tensor::{DType as HostType, Data, Tensor};

/// The channel constant of `node`, if it is a per-channel affine op of one 4-D map: (the
/// activation's input position, per-channel weight, per-channel bias).
fn affine(cx: &Ctx<'_>, node: &Node) -> Option<(usize, Vec<f32>, Vec<f32>)> {
    if !matches!(node.op.as_str(), "Mul" | "Add" | "Sub" | "Div") || node.inputs.len() != 2 {
        return None;
    }
    let constant = |n: &str| cx.constant_tensor(n);
    let (k, c) = match (constant(&node.inputs[0]), constant(&node.inputs[1])) {
        (None, Some(c)) => (0, c),
        (Some(c), None) => (1, c),
        _ => return None,
    };
    let x = &node.inputs[k];
    let xs = cx.shape(x)?;
    if xs.len() < 2 || cx.shape(&node.outputs[0])? != xs {
        return None;
    }
    // Tokens `[.., N, C]` (kept as a 4-D map in the model) hold their channels last, as a
    // channels-last map does.
    let channel_last = xs.len() != 4 || cx.channel_last.borrow().contains(x.as_str());
    let channels = if channel_last {
        xs[xs.len() - 1]
    } else {
        xs[1]
    };
    let v: Vec<f32> = c.data.to_f64().iter().map(|&v| v as f32).collect();
    if v.len() != channels || channels < 2 {
        return None;
    }
    // The constant's shape without leading ones must put its values on the channel axis.
    let trimmed: Vec<usize> = c.shape.iter().copied().skip_while(|&d| d == 1).collect();
    let on_channels = if channel_last {
        trimmed == [channels]
    } else {
        trimmed == [channels, 1, 1]
    };
    if !on_channels {
        return None;
    }
    let ones = vec![1.0; channels];
    let zeros = vec![0.0; channels];
    Some(match (node.op.as_str(), k) {
        ("Mul", _) => (k, v, zeros),
        ("Add", _) => (k, ones, v),
        ("Sub", 0) => (k, ones, v.iter().map(|b| -b).collect()),
        ("Sub", _) => (k, ones.iter().map(|a| -a).collect(), v),
        ("Div", 0) => (k, v.iter().map(|a| 1.0 / a).collect(), zeros),
        _ => return None,
    })
}

fn constant(shape: Vec<usize>, v: &[f32]) -> ValueShape {
    let values: Vec<f64> = v.iter().map(|&x| x as f64).collect();
    ValueShape {
        dtype: HostType::F32,
        shape: shape.clone(),
        constant: Tensor::new(shape, Data::from_f64(HostType::F32, &values)),
    }
}

/// Lowers `node` as a depthwise 1 × 1 convolution if it is a per-channel affine op; `Ok(false)`
/// if it is not one.
pub(super) fn lower(
    cx: &mut Ctx<'_>,
    i: usize,
    node: &Node,
    skip: &mut [bool],
) -> Result<bool, Error> {
    let Some((k, mut a, mut b)) = affine(cx, node) else {
        return Ok(false);
    };
    // A chain of them (`(x − m[c]) / s[c]`) is one affine map: `a₂(a₁x + b₁) + b₂`, rounded
    // once.
    let mut out = node.outputs[0].clone();
    let mut last = i;
    while let Some((j, next)) = cx.single_consumer(&out, last) {
        let Some((k2, a2, b2)) = affine(cx, next) else {
            break;
        };
        if next.inputs[k2] != out || a2.len() != a.len() || skip[j] {
            break;
        }
        for c in 0..a.len() {
            a[c] *= a2[c];
            b[c] = a2[c] * b[c] + b2[c];
        }
        skip[j] = true;
        cx.inherit_channel_last(&out, &next.outputs[0]);
        out = next.outputs[0].clone();
        last = j;
    }
    if a.iter().chain(&b).any(|v| !v.is_finite()) {
        return Ok(false);
    }
    // The model tensor must be a 4-D map for the conv (a token tensor stored 2-D is not).
    let x = cx.input(node, k)?;
    if cx.spec.tensors[x].dims.len() != 4 {
        return Ok(false);
    }
    let channels = a.len();
    let (w, bias) = (
        format!("{}/affine_weight", node.name),
        format!("{}/affine_bias", node.name),
    );
    cx.shapes
        .insert(w.clone(), constant(vec![channels, 1, 1, 1], &a));
    cx.shapes.insert(bias.clone(), constant(vec![channels], &b));
    let conv = Node {
        name: node.name.clone(),
        op: "Conv".into(),
        domain: String::new(),
        inputs: vec![node.inputs[k].clone(), w, bias],
        outputs: vec![out],
        attrs: vec![
            ("group".into(), Attr::Int(channels as i64)),
            ("kernel_shape".into(), Attr::Ints(vec![1, 1])),
        ],
    };
    lower_linear(cx, last, &conv, skip)?;
    Ok(true)
}
