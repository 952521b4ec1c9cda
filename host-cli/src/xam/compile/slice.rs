//! Boxes of an activation: ONNX `Slice` with unit steps and `Split` (PyTorch's `narrow`,
//! `chunk`, `split` and `x[:, a:b]`), each output one core slice op ([`Op::Slice`]), and the
//! reverse, ONNX `Pad` with a constant (`F.pad`), one core pad op ([`Op::Pad`]). The copy
//! keeps the input's quantization, so it is exact.
//!
//! ONNX axes map onto the model's NHWC view: an NCHW map's axes `[N, C, H, W]` are the view's
//! `[0, 3, 1, 2]`, a lower-rank tensor is right-aligned in it, and a token tensor stored as a
//! 4-D map (`[B, H·W, C]` kept as `[B, H, W, C]`) may be cut along its features only.

use super::{err, unsupported, Ctx};
use crate::onnx::{Error, Node};
use crate::xam::builder::NodeSpec;
use xalign_core::model::Op;

/// The model-view axis (0..4) of ONNX axis `axis` (already non-negative) of a rank-`rank` value
/// whose model tensor has `model_rank` dims.
pub(super) fn view_axis(
    node: &Node,
    axis: usize,
    rank: usize,
    model_rank: usize,
) -> Result<usize, Error> {
    if rank == 4 && model_rank == 4 {
        return Ok([0, 3, 1, 2][axis]);
    }
    if rank == model_rank && rank <= 4 {
        return Ok(4 - rank + axis);
    }
    // A token tensor seen as a 4-D map: only its last axis (features) is the map's channels.
    if axis + 1 == rank {
        return Ok(3);
    }
    Err(unsupported(
        node,
        format!("a cut along axis {axis} of a rank-{rank} value the int8 model stores as {model_rank}-D"),
    ))
}

fn axis_of(node: &Node, axis: i64, rank: usize) -> Result<usize, Error> {
    let a = if axis < 0 { axis + rank as i64 } else { axis };
    usize::try_from(a)
        .ok()
        .filter(|&a| a < rank)
        .ok_or_else(|| node.invalid_attr("axis", format!("{axis} outside rank {rank}")))
}

/// Emits one slice of input 0 of `node` into `out`: `[start, start + len)` along view axis
/// `axis`, everything along the others.
fn emit(cx: &mut Ctx<'_>, node: &Node, out: &str, begin: [usize; 4]) -> Result<(), Error> {
    let x = cx.input(node, 0)?;
    let q = cx.tensor_quant(x);
    let y = cx.arena(out, q).map_err(|e| err(node, e))?;
    cx.spec.nodes.push(NodeSpec {
        second_output: None,
        op: Op::Slice,
        inputs: vec![x],
        output: y,
        params: begin.iter().map(|&b| b as i32).collect(),
        scratch: 0,
    });
    Ok(())
}

/// A constant integer input of `node`, if it has one at `k`.
fn const_ints(cx: &Ctx<'_>, node: &Node, k: usize) -> Option<Vec<i64>> {
    let name = node.inputs.get(k).filter(|n| !n.is_empty())?;
    let t = cx.constant_tensor(name)?;
    Some(t.data.to_i64())
}

/// The box an ONNX `Slice` (opset 1 attributes or opset ≥ 10 inputs, unit steps only) cuts:
/// `(onnx axis, start, end)` for every axis it narrows, clamped as ONNX clamps.
pub(super) fn slice_ranges(cx: &Ctx<'_>, node: &Node) -> Result<Vec<(usize, usize, usize)>, Error> {
    let shape = cx
        .shape(&node.inputs[0])
        .ok_or_else(|| err(node, "input has no static shape"))?
        .to_vec();
    let rank = shape.len();
    let from_inputs = node.inputs.len() > 1;
    let get = |k: usize, attr: &str| -> Result<Option<Vec<i64>>, Error> {
        if from_inputs {
            match node.inputs.get(k).filter(|n| !n.is_empty()) {
                None => Ok(None),
                Some(n) => const_ints(cx, node, k).map(Some).ok_or_else(|| {
                    unsupported(node, format!("'{n}' must be a constant for the int8 model"))
                }),
            }
        } else {
            node.ints(attr)
        }
    };
    let starts = get(1, "starts")?.ok_or_else(|| err(node, "no starts"))?;
    let ends = get(2, "ends")?.ok_or_else(|| err(node, "no ends"))?;
    let axes = get(3, "axes")?.unwrap_or_else(|| (0..starts.len() as i64).collect());
    let steps = get(4, "steps")?.unwrap_or_else(|| vec![1; starts.len()]);
    if ends.len() != starts.len() || axes.len() != starts.len() || steps.len() != starts.len() {
        return Err(err(node, "starts, ends, axes and steps differ in length"));
    }
    let mut cuts = Vec::new();
    for k in 0..starts.len() {
        if steps[k] != 1 {
            return Err(unsupported(node, format!("step {} (only 1)", steps[k])));
        }
        let a = axis_of(node, axes[k], rank)?;
        let dim = shape[a] as i64;
        // ONNX clamps: negative indices count from the end, then [0, dim].
        let clamp = |v: i64| if v < 0 { v + dim } else { v }.clamp(0, dim);
        let (s, e) = (clamp(starts[k]), clamp(ends[k]));
        if e <= s {
            return Err(unsupported(node, "an empty slice"));
        }
        if s == 0 && e == dim {
            continue;
        }
        cuts.push((a, s as usize, e as usize));
    }
    Ok(cuts)
}

/// ONNX `Slice` as one core slice op.
pub(super) fn lower_slice(cx: &mut Ctx<'_>, node: &Node) -> Result<(), Error> {
    let cuts = slice_ranges(cx, node)?;
    let rank = cx.shape(&node.inputs[0]).map_or(0, |s| s.len());
    let x = cx.input(node, 0)?;
    let model_rank = cx.spec.tensors[x].dims.len();
    let mut begin = [0usize; 4];
    for (a, s, _) in cuts {
        begin[view_axis(node, a, rank, model_rank)?] = s;
    }
    emit(cx, node, &node.outputs[0], begin)
}

/// The axis and part sizes of an ONNX `Split`.
pub(super) fn split_sizes(cx: &Ctx<'_>, node: &Node) -> Result<(usize, Vec<usize>), Error> {
    let shape = cx
        .shape(&node.inputs[0])
        .ok_or_else(|| err(node, "input has no static shape"))?
        .to_vec();
    let rank = shape.len();
    let a = axis_of(node, node.int("axis", 0)?, rank)?;
    let dim = shape[a];
    let parts = node.outputs.len();
    let sizes: Vec<usize> = match const_ints(cx, node, 1).or(node.ints("split")?) {
        Some(s) => s
            .iter()
            .map(|&v| usize::try_from(v).map_err(|_| node.invalid_attr("split", "negative")))
            .collect::<Result<_, _>>()?,
        None => {
            let each = dim.div_ceil(parts.max(1));
            (0..parts)
                .map(|k| each.min(dim.saturating_sub(k * each)))
                .collect()
        }
    };
    let total = sizes.iter().try_fold(0usize, |a, &b| a.checked_add(b));
    if sizes.len() != parts || total != Some(dim) || sizes.contains(&0) {
        return Err(err(
            node,
            format!("split sizes {sizes:?} do not cut an axis of {dim} into {parts} parts"),
        ));
    }
    Ok((a, sizes))
}

/// ONNX `Split`: the `split` sizes (input in opset ≥ 13, attribute before), or `num_outputs`
/// (opset 18) / the output count in equal parts, the last one smaller when the axis does not
/// divide (ONNX's rule). Outputs nothing reads are not computed.
pub(super) fn lower_split(cx: &mut Ctx<'_>, node: &Node) -> Result<(), Error> {
    let (a, sizes) = split_sizes(cx, node)?;
    let rank = cx.shape(&node.inputs[0]).map_or(0, |s| s.len());
    let x = cx.input(node, 0)?;
    let view = view_axis(node, a, rank, cx.spec.tensors[x].dims.len())?;
    let mut start = 0;
    for (out, &len) in node.outputs.iter().zip(&sizes) {
        if !out.is_empty() && cx.uses.get(out).copied().unwrap_or(0) > 0 {
            let mut begin = [0usize; 4];
            begin[view] = start;
            emit(cx, node, out, begin)?;
        }
        start += len;
    }
    Ok(())
}

/// ONNX `Pad`, mode `constant` (pads and the value as inputs from opset 11, attributes before;
/// opset 18's `axes`): the core pad op, the fill the constant in the input's quantization
/// (exact: a constant between two int8 steps is refused). Negative pads (crops) and the
/// reflect / edge / wrap modes are refused.
pub(super) fn lower_pad(cx: &mut Ctx<'_>, node: &Node) -> Result<(), Error> {
    node.check_attrs(&["mode", "pads", "value"])?;
    let mode = node.string("mode", "constant")?;
    if mode != "constant" {
        return Err(unsupported(
            node,
            format!("Pad mode {mode} (only constant)"),
        ));
    }
    let shape = cx
        .shape(&node.inputs[0])
        .ok_or_else(|| err(node, "input has no static shape"))?
        .to_vec();
    let rank = shape.len();
    let from_inputs = node.inputs.len() > 1;
    let pads = if from_inputs {
        const_ints(cx, node, 1).ok_or_else(|| unsupported(node, "pads must be a constant"))?
    } else {
        node.ints("pads")?.ok_or_else(|| err(node, "no pads"))?
    };
    let value = if from_inputs {
        match node.inputs.get(2).filter(|n| !n.is_empty()) {
            None => 0.0,
            Some(n) => cx
                .const_scalar(n)
                .ok_or_else(|| unsupported(node, format!("'{n}' must be a constant")))?,
        }
    } else {
        node.float("value", 0.0)?
    };
    let axes: Vec<usize> = match const_ints(cx, node, 3) {
        Some(a) => a
            .iter()
            .map(|&v| axis_of(node, v, rank))
            .collect::<Result<_, _>>()?,
        None => (0..rank).collect(),
    };
    if pads.len() != 2 * axes.len() {
        return Err(err(
            node,
            format!("{} pads for {} axes", pads.len(), axes.len()),
        ));
    }
    if pads.iter().any(|&p| p < 0) {
        return Err(unsupported(node, "negative pads (a crop)"));
    }
    let x = cx.input(node, 0)?;
    let model_rank = cx.spec.tensors[x].dims.len();
    let channel_last = cx.channel_last.borrow().contains(&node.inputs[0]);
    let mut before = [0usize; 4];
    for (k, &a) in axes.iter().enumerate() {
        if pads[k] == 0 && pads[k + axes.len()] == 0 {
            continue;
        }
        // A channels-last map's model dims are its ONNX dims.
        let view = if channel_last && rank == 4 {
            a
        } else {
            view_axis(node, a, rank, model_rank)?
        };
        before[view] = pads[k] as usize;
    }
    let (s, z) = cx.tensor_quant(x);
    let q = ((value / s).round() as i32 + z).clamp(-128, 127);
    if ((q - z) as f32 * s - value).abs() > 0.5 * s {
        return Err(unsupported(
            node,
            format!("pad value {value} outside the input's int8 range"),
        ));
    }
    cx.inherit_channel_last(&node.inputs[0], &node.outputs[0]);
    let y = cx
        .arena(&node.outputs[0], (s, z))
        .map_err(|e| err(node, e))?;
    let mut params: Vec<i32> = before.iter().map(|&b| b as i32).collect();
    params.push(q);
    cx.spec.nodes.push(NodeSpec {
        second_output: None,
        op: Op::Pad,
        inputs: vec![x],
        output: y,
        params,
        scratch: 0,
    });
    Ok(())
}
