//! Pointwise functions of one activation, lowered to 256-entry lookup tables.
//!
//! Exporters spell activation functions as chains of elementwise ops: PyTorch writes `F.gelu` as
//! `Div(x, √2) → Erf → Add(1) → Mul(x, ·) → Mul(0.5)` (or opset 20's `Gelu`), its tanh form with
//! `Pow`, SiLU as `Mul(x, Sigmoid(x))`, hard-swish as `HardSwish` or `Mul(x, HardSigmoid(x))`,
//! and a normalisation `(x − m) / s` with constants as `Sub` and `Div`. Whatever the spelling,
//! a connected set of elementwise nodes whose only activation input is one value `x` (every other
//! input a constant of one element) computes `y = f(x)` element by element, and an int8 `x`
//! takes only 256 values. So the rule needs no list of patterns: it grows the region from its
//! first node, evaluates the region on the 256 reals an int8 `x` stands for with the f32
//! reference engine's ops (in f64, constants widened), and writes one [`Op::Lut`] per value the
//! region hands to the rest of the graph. The table is then exact to ½ output LSB of the f64
//! function (`LutPlan::from_reals`), better than chaining int8 ops, which would round at every
//! step.
//!
//! A lone Relu, Clip, Sigmoid or Tanh keeps its closed form (`LutFunction`), the same table
//! bits as the core's own plans.

use super::{err, Ctx};
use crate::onnx::{Error, Node};
use crate::reference::ops;
use crate::tensor::{DType as HostType, Data, Tensor};
use crate::xam::builder::{NodeSpec, QuantSpec};
use std::collections::{HashMap, HashSet};
use xalign_core::kernels::lut::{LutFunction, LutPlan};
use xalign_core::model::{DType, Op};
use xalign_core::tensor::QuantParams;

/// Elementwise ops a region may hold: each output element depends only on the same element of
/// its inputs (constants broadcast).
pub(super) const POINTWISE: [&str; 36] = [
    "Abs",
    "Add",
    "Celu",
    "Ceil",
    "Clip",
    "Cos",
    "Div",
    "Elu",
    "Erf",
    "Exp",
    "Floor",
    "Gelu",
    "HardSigmoid",
    "HardSwish",
    "LeakyRelu",
    "Log",
    "Max",
    "Min",
    "Mish",
    "Mul",
    "Neg",
    "Pow",
    "PRelu",
    "Reciprocal",
    "Relu",
    "Round",
    "Selu",
    "Sigmoid",
    "Sign",
    "Sin",
    "Softplus",
    "Softsign",
    "Sqrt",
    "Sub",
    "Tanh",
    "ThresholdedRelu",
];

/// A lone node of these ops has a closed form in the core's table builder.
fn closed_form(cx: &Ctx<'_>, node: &Node) -> Option<LutFunction> {
    Some(match node.op.as_str() {
        "Relu" => LutFunction::Clamp(0.0, f32::INFINITY),
        "Sigmoid" => LutFunction::Sigmoid,
        "Tanh" => LutFunction::Tanh,
        "Clip" => {
            let bound = |k: usize, none: f32| match node.inputs.get(k) {
                None => Some(none),
                Some(n) if n.is_empty() => Some(none),
                Some(n) => cx.const_scalar(n),
            };
            LutFunction::Clamp(bound(1, f32::NEG_INFINITY)?, bound(2, f32::INFINITY)?)
        }
        _ => return None,
    })
}

/// A pointwise function of one activation found in the graph.
struct Region {
    /// The activation every node reads (directly or through other region nodes).
    root: String,
    /// Node indices, in graph order.
    nodes: Vec<usize>,
    /// Values of the region that something outside it reads (or that are graph outputs).
    escapes: Vec<String>,
}

/// Whether `name` is a compile-time constant of one element (it broadcasts like a scalar).
fn scalar_constant(cx: &Ctx<'_>, name: &str) -> bool {
    cx.constant_tensor(name).is_some_and(|t| t.len() == 1)
}

fn is_constant(cx: &Ctx<'_>, name: &str) -> bool {
    cx.constant_tensor(name).is_some()
}

/// The activation inputs of `node` if it can join a region: a pointwise op, one output of the
/// root's shape and f32 type, every non-activation input a one-element constant.
fn activation_inputs<'n>(
    cx: &Ctx<'_>,
    node: &'n Node,
    root_shape: &[usize],
) -> Option<Vec<&'n str>> {
    if !POINTWISE.contains(&node.op.as_str()) || node.outputs.len() != 1 {
        return None;
    }
    let out = cx.shapes.get(&node.outputs[0])?;
    if out.dtype != HostType::F32 || out.shape != root_shape {
        return None;
    }
    let mut acts = Vec::new();
    for name in node.inputs.iter().filter(|n| !n.is_empty()) {
        if is_constant(cx, name) {
            if !scalar_constant(cx, name) {
                return None;
            }
        } else {
            acts.push(name.as_str());
        }
    }
    Some(acts)
}

/// The region that starts at node `i`, if `i` is a pointwise node of one activation. It takes
/// every later node (not already claimed by another lowering) whose activation inputs are the
/// root or values of the region.
fn region(cx: &Ctx<'_>, i: usize, skip: &[bool]) -> Option<Region> {
    let start = &cx.graph.nodes[i];
    let first = start
        .inputs
        .iter()
        .find(|n| !n.is_empty() && !is_constant(cx, n))?;
    let root_shape = cx.shape(first)?.to_vec();
    if cx.shapes.get(first.as_str())?.dtype != HostType::F32 {
        return None;
    }
    let acts = activation_inputs(cx, start, &root_shape)?;
    if acts.iter().any(|a| a != first) {
        return None;
    }
    let root = first.clone();
    let mut nodes = vec![i];
    let mut made: HashSet<&str> = HashSet::from([start.outputs[0].as_str()]);
    for (j, node) in cx.graph.nodes.iter().enumerate().skip(i + 1) {
        if skip[j] {
            continue;
        }
        let Some(acts) = activation_inputs(cx, node, &root_shape) else {
            continue;
        };
        if !acts.is_empty() && acts.iter().all(|a| *a == root || made.contains(a)) {
            nodes.push(j);
            made.insert(node.outputs[0].as_str());
        }
    }
    let members: HashSet<usize> = nodes.iter().copied().collect();
    let mut escapes = Vec::new();
    for &j in &nodes {
        let v = &cx.graph.nodes[j].outputs[0];
        let read_outside = cx
            .graph
            .nodes
            .iter()
            .enumerate()
            .any(|(k, n)| !members.contains(&k) && n.inputs.iter().any(|x| x == v));
        if read_outside || cx.graph.outputs.iter().any(|o| &o.name == v) {
            escapes.push(v.clone());
        }
    }
    Some(Region {
        root,
        nodes,
        escapes,
    })
}

/// `node`'s input as an f64 tensor for evaluation: float constants widened, other values as
/// they are.
fn widened(t: &Tensor) -> Tensor {
    if t.dtype().is_float() {
        Tensor::new(
            t.shape.clone(),
            Data::from_f64(HostType::F64, &t.data.to_f64()),
        )
        .unwrap_or_else(|| t.clone())
    } else {
        t.clone()
    }
}

/// The region's values at the 256 reals `x` (f64): evaluated node by node with the reference
/// engine's ops.
fn evaluate(
    cx: &Ctx<'_>,
    region: &Region,
    x: &[f64; 256],
) -> Result<HashMap<String, Vec<f64>>, Error> {
    let mut values: HashMap<String, Tensor> = HashMap::new();
    let xt = Tensor::new(vec![256], Data::from_f64(HostType::F64, x))
        .ok_or_else(|| Error::Model("a 256-value table input".into()))?;
    values.insert(region.root.clone(), xt);
    for &j in &region.nodes {
        let node = &cx.graph.nodes[j];
        let mut owned: Vec<Option<Tensor>> = Vec::with_capacity(node.inputs.len());
        for name in &node.inputs {
            if name.is_empty() {
                owned.push(None);
            } else if let Some(t) = values.get(name) {
                owned.push(Some(t.clone()));
            } else {
                let t = cx
                    .constant_tensor(name)
                    .ok_or_else(|| err(node, format!("input '{name}' has no value")))?;
                owned.push(Some(widened(t)));
            }
        }
        let args: Vec<Option<&Tensor>> = owned.iter().map(|t| t.as_ref()).collect();
        let mut outs = ops::run(node, cx.graph.opset, &args)?;
        if outs.is_empty() {
            return Err(err(node, "made no output"));
        }
        values.insert(node.outputs[0].clone(), outs.swap_remove(0));
    }
    region
        .escapes
        .iter()
        .map(|e| {
            let t = values
                .get(e)
                .ok_or_else(|| Error::Model(format!("value '{e}' was not computed")))?;
            let v = t.data.to_f64();
            if v.len() != 256 {
                return Err(Error::Model(format!(
                    "'{e}' evaluated to {} values, not 256",
                    v.len()
                )));
            }
            Ok((e.clone(), v))
        })
        .collect()
}

/// Lowers node `i` and the pointwise region it starts, if it starts one: `Ok(false)` if it
/// does not (the caller lowers the node as it is).
pub(super) fn lower(cx: &mut Ctx<'_>, i: usize, skip: &mut [bool]) -> Result<bool, Error> {
    let Some(region) = region(cx, i, skip) else {
        return Ok(false);
    };
    let node = &cx.graph.nodes[i];
    let x = cx.input(
        node,
        node.inputs
            .iter()
            .position(|n| *n == region.root)
            .unwrap_or(0),
    )?;
    let qx = cx.tensor_quant(x);
    let qx = QuantParams {
        scale: qx.0,
        zero_point: qx.1,
    };
    let lone = match region.nodes.as_slice() {
        [only] => closed_form(cx, &cx.graph.nodes[*only]),
        _ => None,
    };
    let reals = match lone {
        Some(_) => HashMap::new(),
        None => evaluate(
            cx,
            &region,
            &LutPlan::inputs(qx).map_err(|e| err(node, e.to_string()))?,
        )?,
    };
    for escape in &region.escapes {
        cx.inherit_channel_last(&region.root, escape);
        let qo = cx.quant(escape);
        let qo_params = QuantParams {
            scale: qo.0,
            zero_point: qo.1,
        };
        let plan = match (lone, reals.get(escape)) {
            (Some(f), _) => LutPlan::new(f, qx, qo_params),
            (None, Some(y)) => {
                let y: [f64; 256] = y
                    .as_slice()
                    .try_into()
                    .map_err(|_| err(node, "a table of 256 values"))?;
                LutPlan::from_reals(&y, qo_params)
            }
            (None, None) => return Err(err(node, format!("'{escape}' was not evaluated"))),
        }
        .map_err(|e| err(node, e.to_string()))?;
        let table = cx.constant(
            &format!("{escape}/table"),
            DType::I8,
            vec![256],
            plan.table.iter().map(|&v| v as u8).collect(),
            QuantSpec::None,
        );
        let y = cx.arena(escape, qo).map_err(|e| err(node, e))?;
        cx.spec.nodes.push(NodeSpec {
            second_output: None,
            op: Op::Lut,
            inputs: vec![x, table],
            output: y,
            params: vec![],
            scratch: 0,
        });
    }
    for &j in &region.nodes {
        skip[j] = true;
    }
    Ok(true)
}
