//! Graph passes: static shape inference, constant folding and BatchNormalization folding.
//!
//! Shape inference is abstract execution: every node runs through the same op code as the
//! reference engine, on placeholder tensors of the inferred shapes, so inferred shapes cannot
//! drift from executed ones. That is sound only if no output shape depends on a placeholder's
//! values, so each op's shape-determining inputs (Reshape's shape, Slice's starts…) must be
//! constants — folded initializers, Constant nodes, or Shape of a statically shaped value — or
//! inference fails with an error naming the node. This is what turns the dynamo exporter's
//! Shape → Gather → Unsqueeze → Concat → Reshape chains into plain constants.

use super::graph::Graph;
use super::Error;
use crate::reference::ops;
use crate::tensor::{DType, Data, Tensor};
use std::collections::{HashMap, HashSet};

/// Inputs of `op` whose values (not just shapes) set an output shape.
fn shape_inputs(op: &str) -> &'static [usize] {
    match op {
        "Reshape" | "Expand" | "Tile" | "Split" | "Squeeze" | "Unsqueeze" => &[1],
        "ReduceMean" | "ReduceSum" | "ReduceMax" | "ReduceMin" | "ReduceProd" | "ReduceL2"
        | "ReduceSumSquare" | "ReduceL1" | "ReduceLogSum" | "ReduceLogSumExp" => &[1],
        "TopK" | "OneHot" => &[1],
        // The number of non-zeros is the data itself.
        "NonZero" => &[0],
        "Slice" => &[1, 2, 3, 4],
        "Pad" => &[1, 3],
        "ConstantOfShape" => &[0],
        "Range" => &[0, 1, 2],
        "Resize" => &[1, 2, 3],
        _ => &[],
    }
}

/// What shape inference knows about one value.
#[derive(Clone, Debug, PartialEq)]
pub struct ValueShape {
    pub dtype: DType,
    pub shape: Vec<usize>,
    /// The value itself, when it is a compile-time constant.
    pub constant: Option<Tensor>,
}

/// Infers the type and shape of every value. `input_shapes` fixes graph inputs whose declared
/// shape has free dimensions; inputs with fully static declarations need no entry.
pub fn infer_shapes(
    graph: &Graph,
    input_shapes: &HashMap<String, Vec<usize>>,
) -> Result<HashMap<String, ValueShape>, Error> {
    let mut known: HashMap<String, ValueShape> = HashMap::new();
    let mut placeholders: HashMap<String, Tensor> = HashMap::new();
    for v in &graph.inputs {
        let shape = match input_shapes.get(&v.name) {
            Some(s) => s.clone(),
            None => v.static_shape().ok_or_else(|| Error::Input {
                name: v.name.clone(),
                detail: format!("shape {:?} is not static; give its dimensions", v.shape),
            })?,
        };
        let dtype = v.dtype.ok_or_else(|| Error::Input {
            name: v.name.clone(),
            detail: "element type unknown".into(),
        })?;
        let n = crate::tensor::element_count(&shape).ok_or_else(|| Error::Input {
            name: v.name.clone(),
            detail: "shape overflows".into(),
        })?;
        placeholders.insert(
            v.name.clone(),
            Tensor {
                shape: shape.clone(),
                data: Data::zeros(dtype, n),
            },
        );
        known.insert(
            v.name.clone(),
            ValueShape {
                dtype,
                shape,
                constant: None,
            },
        );
    }
    for (name, t) in &graph.initializers {
        known.entry(name.clone()).or_insert_with(|| ValueShape {
            dtype: t.dtype(),
            shape: t.shape.clone(),
            constant: Some(t.clone()),
        });
    }
    let mut remaining = graph.use_counts();
    for node in &graph.nodes {
        let inputs: Vec<Option<&ValueShape>> = node
            .inputs
            .iter()
            .map(|n| if n.is_empty() { None } else { known.get(n) })
            .collect();
        let outs: Vec<ValueShape> = if node.op == "Shape"
            && inputs.first().copied().flatten().is_some()
        {
            let x = inputs[0].unwrap();
            let t = ops::run(node, graph.opset, &[Some(&placeholder_of(x))])?.remove(0);
            vec![ValueShape {
                dtype: t.dtype(),
                shape: t.shape.clone(),
                constant: Some(t),
            }]
        } else {
            for &i in shape_inputs(&node.op) {
                if let Some(Some(v)) = inputs.get(i) {
                    if v.constant.is_none() {
                        return Err(node.op_error(format!(
                            "input {i} ('{}') sets the output shape but is not a constant: the shape depends on runtime data",
                            node.inputs[i]
                        )));
                    }
                }
            }
            let all_const = inputs
                .iter()
                .all(|v| v.is_none_or(|v| v.constant.is_some()));
            let args: Vec<Option<Tensor>> = node
                .inputs
                .iter()
                .zip(&inputs)
                .map(|(name, v)| {
                    v.map(|v| match &v.constant {
                        Some(t) => t.clone(),
                        None => placeholders
                            .get(name)
                            .cloned()
                            .unwrap_or_else(|| placeholder_of(v)),
                    })
                })
                .collect();
            let refs: Vec<Option<&Tensor>> = args.iter().map(|a| a.as_ref()).collect();
            let results = ops::run(node, graph.opset, &refs)?;
            results
                .into_iter()
                .map(|t| ValueShape {
                    dtype: t.dtype(),
                    shape: t.shape.clone(),
                    constant: all_const.then_some(t),
                })
                .collect()
        };
        for name in node.inputs.iter().filter(|n| !n.is_empty()) {
            if let Some(c) = remaining.get_mut(name.as_str()) {
                *c = c.saturating_sub(1);
                if *c == 0 {
                    placeholders.remove(name);
                }
            }
        }
        for (name, v) in node.outputs.iter().zip(outs) {
            if !name.is_empty() {
                known.insert(name.clone(), v);
            }
        }
    }
    Ok(known)
}

fn placeholder_of(v: &ValueShape) -> Tensor {
    let n = crate::tensor::element_count(&v.shape).unwrap_or(0);
    Tensor {
        shape: v.shape.clone(),
        data: Data::zeros(v.dtype, n),
    }
}

/// What [`fold_constants`] did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct FoldReport {
    pub folded_nodes: usize,
    pub removed_initializers: usize,
}

/// Replaces every node whose outputs are compile-time constants by initializers, then drops
/// initializers nothing reads.
pub fn fold_constants(
    graph: &mut Graph,
    input_shapes: &HashMap<String, Vec<usize>>,
) -> Result<FoldReport, Error> {
    let shapes = infer_shapes(graph, input_shapes)?;
    let mut report = FoldReport::default();
    let mut kept = Vec::with_capacity(graph.nodes.len());
    for node in std::mem::take(&mut graph.nodes) {
        let consts: Option<Vec<Tensor>> = node
            .outputs
            .iter()
            .filter(|o| !o.is_empty())
            .map(|o| shapes.get(o).and_then(|v| v.constant.clone()))
            .collect();
        match consts {
            Some(ts) if !node.outputs.is_empty() => {
                for (o, t) in node.outputs.iter().filter(|o| !o.is_empty()).zip(ts) {
                    graph.initializers.insert(o.clone(), t);
                }
                report.folded_nodes += 1;
            }
            _ => kept.push(node),
        }
    }
    graph.nodes = kept;
    report.removed_initializers = prune_initializers(graph);
    Ok(report)
}

/// Drops initializers that no node and no graph output reads.
pub fn prune_initializers(graph: &mut Graph) -> usize {
    let used: HashSet<String> = graph
        .nodes
        .iter()
        .flat_map(|n| n.inputs.iter().cloned())
        .chain(graph.outputs.iter().map(|o| o.name.clone()))
        .collect();
    let before = graph.initializers.len();
    graph.initializers.retain(|k, _| used.contains(k));
    before - graph.initializers.len()
}

/// Folds inference-mode BatchNormalization into the Conv before it, where that is exact in
/// real arithmetic: the Conv output feeds only the BN, the Conv weight and bias and all BN
/// parameters are f32 constants. `W'[m] = W[m]·k[m]`, `b'[m] = (b[m] − mean[m])·k[m] + β[m]`
/// with `k = γ / √(var + ε)`, computed in f64 and rounded once. Returns how many were folded.
pub fn fold_batch_norm(graph: &mut Graph) -> usize {
    let mut folded = 0;
    loop {
        let uses = graph.use_counts();
        let Some((ci, bi)) = graph.nodes.iter().enumerate().find_map(|(bi, bn)| {
            if bn.op != "BatchNormalization"
                || bn.outputs.iter().filter(|o| !o.is_empty()).count() != 1
                || bn.int("training_mode", 0).ok() != Some(0)
                || !bn.inputs[1..]
                    .iter()
                    .all(|i| graph.initializers.contains_key(i))
            {
                return None;
            }
            let src = bn.inputs.first()?;
            let ci = graph.nodes[..bi]
                .iter()
                .position(|n| n.op == "Conv" && n.outputs.first() == Some(src))?;
            let conv = &graph.nodes[ci];
            let consts = conv.inputs[1..]
                .iter()
                .all(|i| i.is_empty() || graph.initializers.contains_key(i));
            (uses.get(src.as_str()) == Some(&1) && consts).then_some((ci, bi))
        }) else {
            return folded;
        };
        let bn = graph.nodes[bi].clone();
        let conv = graph.nodes[ci].clone();
        let get = |n: &str| {
            graph
                .initializers
                .get(n)
                .and_then(|t| t.as_f32())
                .map(|v| v.to_vec())
        };
        let (Some(w), Some(gamma), Some(beta), Some(mean), Some(var)) = (
            get(&conv.inputs[1]),
            get(&bn.inputs[1]),
            get(&bn.inputs[2]),
            get(&bn.inputs[3]),
            get(&bn.inputs[4]),
        ) else {
            return folded;
        };
        let m = gamma.len();
        let w_shape = graph.initializers[&conv.inputs[1]].shape.clone();
        if w_shape.first() != Some(&m) || w.len() % m != 0 {
            return folded;
        }
        let bias = match conv.inputs.get(2).filter(|b| !b.is_empty()) {
            Some(b) => match get(b) {
                Some(v) if v.len() == m => v,
                _ => return folded,
            },
            None => vec![0.0; m],
        };
        let eps = bn.float("epsilon", 1e-5).unwrap_or(1e-5) as f64;
        let per = w.len() / m;
        let k: Vec<f64> = (0..m)
            .map(|i| gamma[i] as f64 / (var[i] as f64 + eps).sqrt())
            .collect();
        let new_w: Vec<f32> = w
            .iter()
            .enumerate()
            .map(|(j, &v)| (v as f64 * k[j / per]) as f32)
            .collect();
        let new_b: Vec<f32> = (0..m)
            .map(|i| ((bias[i] as f64 - mean[i] as f64) * k[i] + beta[i] as f64) as f32)
            .collect();
        let wn = format!("{}/bn_folded_weight", bn.name);
        let bname = format!("{}/bn_folded_bias", bn.name);
        graph
            .initializers
            .insert(wn.clone(), Tensor::f32(w_shape, new_w));
        graph
            .initializers
            .insert(bname.clone(), Tensor::f32(vec![m], new_b));
        let c = &mut graph.nodes[ci];
        c.inputs = vec![conv.inputs[0].clone(), wn, bname];
        c.outputs = vec![bn.outputs[0].clone()];
        graph.nodes.remove(bi);
        prune_initializers(graph);
        folded += 1;
    }
}
