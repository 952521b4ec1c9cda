//! L2 normalization along one axis onto the core's l2_norm op (output at 1/127, zero point 0:
//! `core/src/kernels/l2_norm`). Two spellings:
//!
//! - `LpNormalization(p = 2, axis)`;
//! - `F.normalize(x, dim)` as both PyTorch exporters write it:
//!   `Div(x, Expand(Clip(ReduceL2(x, [dim], keepdims = 1), ε), shape(x)))`, the Expand optional.
//!   The kernel outputs 0 for an all-zero column, which is `x / max(‖x‖, ε)` there; elsewhere
//!   ‖x‖ ≥ ε for the ε ≤ 1e-6 accepted here, so the Clip never acts.

use super::{err, slice::view_axis, unsupported, Ctx};
use crate::onnx::{Error, Node};
use crate::xam::builder::NodeSpec;
use xalign_core::model::Op;

/// The largest Clip minimum taken for `F.normalize`'s ε (PyTorch's default is 1e-12).
const MAX_EPS: f32 = 1e-6;

/// An `F.normalize` found in the graph.
pub(super) struct Normalize {
    /// The Div node that produces the normalized value.
    pub div: usize,
    /// The ReduceL2, Clip and Expand nodes, lowered with it.
    pub parts: Vec<usize>,
    /// The normalized value and the ONNX axis.
    pub x: String,
    pub axis: i64,
}

/// Every `F.normalize` pattern of the graph.
pub(super) fn find(cx: &Ctx<'_>) -> Vec<Normalize> {
    let g = cx.graph;
    let producer = |v: &str| {
        g.nodes
            .iter()
            .position(|n| n.outputs.iter().any(|o| o == v))
    };
    let once = |v: &str| cx.uses.get(v) == Some(&1) && !g.outputs.iter().any(|o| o.name == v);
    let mut out = Vec::new();
    for (d, div) in g.nodes.iter().enumerate() {
        if div.op != "Div" || div.inputs.len() != 2 {
            continue;
        }
        let x = &div.inputs[0];
        let mut parts = Vec::new();
        let mut v = div.inputs[1].clone();
        let step = |op: &str, v: &mut String, parts: &mut Vec<usize>| -> Option<usize> {
            let p = producer(v)?;
            if g.nodes[p].op != op || !once(v) {
                return None;
            }
            parts.push(p);
            *v = g.nodes[p].inputs.first()?.clone();
            Some(p)
        };
        // Expand is optional (the dynamo exporter writes it; broadcasting makes it a no-op).
        if producer(&v).is_some_and(|p| g.nodes[p].op == "Expand") {
            step("Expand", &mut v, &mut parts);
        }
        let Some(clip) = step("Clip", &mut v, &mut parts) else {
            continue;
        };
        let eps_ok = match g.nodes[clip].inputs.get(1) {
            Some(m) if !m.is_empty() => cx
                .const_scalar(m)
                .is_some_and(|e| (0.0..=MAX_EPS).contains(&e)),
            _ => false,
        };
        let no_max = g.nodes[clip].inputs.get(2).is_none_or(|m| m.is_empty());
        let Some(reduce) = step("ReduceL2", &mut v, &mut parts) else {
            continue;
        };
        if !eps_ok || !no_max || v != *x {
            continue;
        }
        let r = &g.nodes[reduce];
        let axes: Option<Vec<i64>> = match r.ints("axes") {
            Ok(Some(a)) => Some(a),
            Ok(None) => r
                .inputs
                .get(1)
                .filter(|n| !n.is_empty())
                .and_then(|n| cx.constant_tensor(n))
                .map(|t| t.data.to_i64()),
            Err(_) => None,
        };
        let keep = r.int("keepdims", 1).unwrap_or(0) == 1;
        if let (Some([axis]), true) = (axes.as_deref(), keep) {
            out.push(Normalize {
                div: d,
                parts,
                x: x.clone(),
                axis: *axis,
            });
        }
    }
    out
}

/// Emits the l2_norm op for `x` along ONNX axis `axis` into `out`.
fn emit(cx: &mut Ctx<'_>, node: &Node, x_name: &str, axis: i64, out: &str) -> Result<(), Error> {
    let k = node
        .inputs
        .iter()
        .position(|n| n == x_name)
        .ok_or_else(|| err(node, "the normalized value is not an input"))?;
    let x = cx.input(node, k)?;
    let rank = cx
        .shape(x_name)
        .ok_or_else(|| err(node, "input has no static shape"))?
        .len();
    let a = if axis < 0 { axis + rank as i64 } else { axis };
    let a = usize::try_from(a)
        .ok()
        .filter(|&a| a < rank)
        .ok_or_else(|| node.invalid_attr("axis", format!("{axis} outside rank {rank}")))?;
    let model_rank = cx.spec.tensors[x].dims.len();
    let view = if cx.channel_last.borrow().contains(x_name) {
        a
    } else {
        view_axis(node, a, rank, model_rank)?
    };
    if model_rank < 4 && view < 4 - model_rank {
        return Err(unsupported(node, "an axis the int8 model does not store"));
    }
    let y = cx.arena(out, (1.0 / 127.0, 0)).map_err(|e| err(node, e))?;
    cx.spec.nodes.push(NodeSpec {
        second_output: None,
        op: Op::L2Norm,
        inputs: vec![x],
        output: y,
        params: vec![view as i32],
        scratch: 0,
    });
    Ok(())
}

/// Lowers a found `F.normalize` at its Div node.
pub(super) fn lower_normalize(cx: &mut Ctx<'_>, node: &Node, m: &Normalize) -> Result<(), Error> {
    emit(cx, node, &m.x, m.axis, &node.outputs[0])
}

/// Lowers `LpNormalization` (p = 2 only).
pub(super) fn lower_lp(cx: &mut Ctx<'_>, node: &Node) -> Result<(), Error> {
    node.check_attrs(&["axis", "p"])?;
    if node.int("p", 2)? != 2 {
        return Err(unsupported(node, "LpNormalization with p ≠ 2"));
    }
    let x = node
        .inputs
        .first()
        .ok_or_else(|| err(node, "missing input"))?
        .clone();
    emit(cx, node, &x, node.int("axis", -1)?, &node.outputs[0])
}
