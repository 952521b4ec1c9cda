//! Layout analysis for the int8 lowering. Exporters spell many things with pure data-movement
//! ops (Reshape, Transpose, Squeeze, Unsqueeze, Flatten, Gather with constant indices): a
//! patch grid becoming tokens, PyTorch's `MultiheadAttention` splitting one projection into
//! heads. Instead of pattern-matching op sequences, the compiler runs those ops on an *index
//! tensor* (each element holds its own position) with the reference engine, which tells exactly
//! where every element of a value comes from ([`Origin`]). Two facts follow, whatever op
//! sequence produced them:
//!
//! - a value is a **view** of its source when its elements, in the model's layout (NHWC for
//!   4-D, row-major otherwise), are the source's in the source's model layout: no bytes move,
//!   the int8 model reuses the source tensor;
//! - `MatMul(Softmax(MatMul(Q·a, Kᵀ·b)), V)` is **multi-head attention** on the core's attention
//!   op when Q, K and V are column blocks of token-major projections split into heads the way
//!   the kernel reads them ([`AttentionMatch`]).

use crate::onnx::{passes::ValueShape, Graph};
use crate::reference::ops;
use crate::tensor::{Data, Tensor};
use std::collections::HashMap;

/// Ops that only move data.
pub const LAYOUT_OPS: [&str; 7] = [
    "Reshape",
    "Transpose",
    "Squeeze",
    "Unsqueeze",
    "Flatten",
    "Identity",
    "Gather",
];

/// Largest value the analysis follows (index tensors are i64).
const MAX_ELEMENTS: usize = 1 << 24;

/// Where each element of a value comes from.
#[derive(Debug, Clone)]
pub struct Origin {
    /// The nearest value not computed by layout ops.
    pub source: String,
    /// For element `k` (ONNX row-major order) of the value: its row-major index in `source`.
    pub index: Vec<i64>,
}

fn constant<'a>(
    g: &'a Graph,
    shapes: &'a HashMap<String, ValueShape>,
    name: &str,
) -> Option<&'a Tensor> {
    g.initializers
        .get(name)
        .or_else(|| shapes.get(name)?.constant.as_ref())
}

/// The origin of every value computed by a chain of layout ops from an activation.
pub fn origins(g: &Graph, shapes: &HashMap<String, ValueShape>) -> HashMap<String, Origin> {
    let mut out: HashMap<String, Origin> = HashMap::new();
    for node in &g.nodes {
        // Slice and Split too (boxes of their input: PyTorch's `unbind` of a q/k/v projection),
        // though they are not views: the slice op copies them where they are lowered on their
        // own.
        let followed = LAYOUT_OPS.contains(&node.op.as_str()) || node.op == "Slice";
        let split = node.op == "Split";
        if !(followed && node.outputs.len() == 1 || split) {
            continue;
        }
        let Some(data) = node.inputs.first() else {
            continue;
        };
        if constant(g, shapes, data).is_some() {
            continue;
        }
        // Every other input (shape, axes, indices) must be a constant.
        let mut rest = Vec::new();
        let mut ok = true;
        for name in &node.inputs[1..] {
            if name.is_empty() {
                rest.push(None);
            } else if let Some(t) = constant(g, shapes, name) {
                rest.push(Some(t));
            } else {
                ok = false;
            }
        }
        let Some(shape) = shapes.get(data).map(|s| s.shape.clone()) else {
            continue;
        };
        let n: usize = shape.iter().product();
        if !ok || n == 0 || n > MAX_ELEMENTS {
            continue;
        }
        let (source, index) = match out.get(data) {
            Some(o) => (o.source.clone(), o.index.clone()),
            None => (data.clone(), (0..n as i64).collect()),
        };
        let idx = Tensor {
            shape,
            data: Data::I64(index),
        };
        let mut args = vec![Some(&idx)];
        args.extend(rest);
        let Ok(res) = ops::run(node, g.opset, &args) else {
            continue;
        };
        for (name, t) in node.outputs.iter().zip(res) {
            if let (false, Data::I64(v)) = (name.is_empty(), t.data) {
                out.insert(
                    name.clone(),
                    Origin {
                        source: source.clone(),
                        index: v,
                    },
                );
            }
        }
    }
    out
}

/// For each position of the model layout of a value shaped `shape`, its ONNX row-major index.
pub fn model_order(shape: &[usize]) -> Vec<usize> {
    let n: usize = shape.iter().product();
    if shape.len() != 4 {
        return (0..n).collect();
    }
    let (b, c, h, w) = (shape[0], shape[1], shape[2], shape[3]);
    let mut out = Vec::with_capacity(n);
    for bi in 0..b {
        for y in 0..h {
            for x in 0..w {
                for ch in 0..c {
                    out.push(((bi * c + ch) * h + y) * w + x);
                }
            }
        }
    }
    out
}

/// Whether `value` (with origin `o`) holds its source's bytes in the same model-layout order.
pub fn is_view(o: &Origin, value_shape: &[usize], source_shape: &[usize]) -> bool {
    is_view_of(o, &model_order(value_shape), &model_order(source_shape))
}

/// [`is_view`] with the two model orders given: `value_order[k]` is the ONNX row-major index of
/// the value's `k`-th byte in the model, `source_order[k]` the source's.
pub fn is_view_of(o: &Origin, value_order: &[usize], source_order: &[usize]) -> bool {
    value_order.len() == source_order.len()
        && value_order.len() == o.index.len()
        && value_order
            .iter()
            .zip(source_order)
            .all(|(&v, &s)| o.index[v] == s as i64)
}

/// One of Q, K, V: a column block of a token-major value.
#[derive(Debug, Clone, PartialEq)]
pub struct Part {
    /// The value the block is cut from (`[.., tokens, width]` row-major, a projection's output).
    pub source: String,
    /// First column of the block.
    pub column: usize,
    /// A value holding exactly the block's elements (for its calibrated range).
    pub range_of: String,
}

/// A multi-head attention the core's attention op computes.
#[derive(Debug, Clone)]
pub struct AttentionMatch {
    /// Node indices: the score MatMul, the Softmax, the `P·V` MatMul.
    pub scores: usize,
    pub softmax: usize,
    pub pv: usize,
    /// Scalar Mul nodes folded into β.
    pub scalings: Vec<usize>,
    pub q: Part,
    pub k: Part,
    pub v: Part,
    pub tokens: usize,
    pub heads: usize,
    pub head_dim: usize,
    /// The score scale: the product of the scalar multipliers on Q and K.
    pub beta: f32,
    /// The `P·V` output (heads-major `[.., H, N, dh]`).
    pub output: String,
}

/// Follows `value` back through scalar-constant Muls: `(value, product, Mul nodes)`.
fn strip_scalars(
    g: &Graph,
    shapes: &HashMap<String, ValueShape>,
    mut value: String,
) -> (String, f64, Vec<usize>) {
    let mut factor = 1.0;
    let mut nodes = Vec::new();
    while let Some((i, n)) = g
        .nodes
        .iter()
        .enumerate()
        .find(|(_, n)| n.outputs.first() == Some(&value))
    {
        if n.op != "Mul" || n.inputs.len() != 2 {
            break;
        }
        let scalar = |name: &str| {
            constant(g, shapes, name)
                .filter(|t| t.data.len() == 1)
                .map(|t| t.data.to_f64()[0])
        };
        let (a, b) = (&n.inputs[0], &n.inputs[1]);
        if let Some(s) = scalar(b) {
            factor *= s;
            value = a.clone();
        } else if let Some(s) = scalar(a) {
            factor *= s;
            value = b.clone();
        } else {
            break;
        }
        nodes.push(i);
    }
    (value, factor, nodes)
}

/// [`part`] of a channel-major value `[.., H, dh, N]` (cross-covariance attention's q, k, v):
/// `(block, tokens N, heads H, dh)`.
pub fn head_block(
    origins: &HashMap<String, Origin>,
    shapes: &HashMap<String, ValueShape>,
    value: &str,
) -> Option<(Part, usize, usize, usize)> {
    part(origins, shapes, value, true)
}

/// Checks that `value` (shape `[.., H, N, dh]`, or `[.., H, dh, N]` when `transposed`) is the
/// column block of a token-major source, head `h` in columns `column + h·dh ..`.
fn part(
    origins: &HashMap<String, Origin>,
    shapes: &HashMap<String, ValueShape>,
    value: &str,
    transposed: bool,
) -> Option<(Part, usize, usize, usize)> {
    let shape = &shapes.get(value)?.shape;
    if shape.len() < 2 {
        return None;
    }
    let (a, b) = (shape[shape.len() - 2], shape[shape.len() - 1]);
    let (tokens, dh) = if transposed { (b, a) } else { (a, b) };
    let heads: usize = shape[..shape.len() - 2].iter().product();
    let (source, index): (String, Vec<i64>) = match origins.get(value) {
        Some(o) => (o.source.clone(), o.index.clone()),
        None => (
            value.to_string(),
            (0..(heads * tokens * dh) as i64).collect(),
        ),
    };
    let sshape = &shapes.get(&source)?.shape;
    let width = *sshape.last()?;
    if sshape.iter().product::<usize>() != tokens * width || width < heads * dh {
        return None;
    }
    let column = usize::try_from(*index.first()?).ok()?;
    if column + heads * dh > width {
        return None;
    }
    for h in 0..heads {
        for i in 0..tokens {
            for d in 0..dh {
                let k = if transposed {
                    (h * dh + d) * tokens + i
                } else {
                    (h * tokens + i) * dh + d
                };
                if index[k] != (i * width + column + h * dh + d) as i64 {
                    return None;
                }
            }
        }
    }
    Some((
        Part {
            source,
            column,
            range_of: value.to_string(),
        },
        tokens,
        heads,
        dh,
    ))
}

/// Every `MatMul(Softmax(MatMul(Q, K)), V)` of `g` whose Q, K, V are head blocks of token-major
/// projections.
pub fn attention_matches(
    g: &Graph,
    shapes: &HashMap<String, ValueShape>,
    origins: &HashMap<String, Origin>,
) -> Vec<AttentionMatch> {
    let producer = |v: &str| {
        g.nodes
            .iter()
            .position(|n| n.outputs.first().map(|s| s.as_str()) == Some(v))
    };
    let mut out = Vec::new();
    for (si, s) in g.nodes.iter().enumerate() {
        if s.op != "Softmax" {
            continue;
        }
        let rank = shapes.get(&s.inputs[0]).map_or(0, |v| v.shape.len()) as i64;
        let axis = s.int("axis", -1).unwrap_or(0);
        if axis != -1 && axis != rank - 1 {
            continue;
        }
        let Some(qk) = producer(&s.inputs[0]) else {
            continue;
        };
        if g.nodes[qk].op != "MatMul" {
            continue;
        }
        let readers: Vec<usize> = g
            .nodes
            .iter()
            .enumerate()
            .filter(|(_, n)| n.inputs.contains(&s.outputs[0]))
            .map(|(i, _)| i)
            .collect();
        let [pv] = readers[..] else { continue };
        if g.nodes[pv].op != "MatMul" || g.nodes[pv].inputs[0] != s.outputs[0] {
            continue;
        }
        if constant(g, shapes, &g.nodes[pv].inputs[1]).is_some()
            || constant(g, shapes, &g.nodes[qk].inputs[1]).is_some()
        {
            continue;
        }
        let (qv, fq, mut scalings) = strip_scalars(g, shapes, g.nodes[qk].inputs[0].clone());
        let (kv, fk, mk) = strip_scalars(g, shapes, g.nodes[qk].inputs[1].clone());
        scalings.extend(mk);
        let (Some(q), Some(k), Some(v)) = (
            part(origins, shapes, &qv, false),
            part(origins, shapes, &kv, true),
            part(origins, shapes, &g.nodes[pv].inputs[1], false),
        ) else {
            continue;
        };
        if q.1 != k.1 || q.1 != v.1 || q.2 != k.2 || q.2 != v.2 || q.3 != k.3 || q.3 != v.3 {
            continue;
        }
        out.push(AttentionMatch {
            scores: qk,
            softmax: si,
            pv,
            scalings,
            q: q.0,
            k: k.0,
            v: v.0,
            tokens: q.1,
            heads: q.2,
            head_dim: q.3,
            beta: (fq * fk) as f32,
            output: g.nodes[pv].outputs[0].clone(),
        });
    }
    out
}

/// Whether `value` (origin source = an attention output shaped `[.., H, N, dh]`) is that
/// output token-major: `[.., N, H·dh]` with head `h` in columns `h·dh ..`.
pub fn is_token_major(o: &Origin, m: &AttentionMatch) -> bool {
    let (n, h, dh) = (m.tokens, m.heads, m.head_dim);
    if o.index.len() != n * h * dh {
        return false;
    }
    (0..n).all(|i| {
        (0..h).all(|hh| {
            (0..dh).all(|d| o.index[i * h * dh + hh * dh + d] == ((hh * n + i) * dh + d) as i64)
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::onnx::{Attr, Node};

    fn node(op: &str, inputs: &[&str], output: &str, attrs: Vec<(String, Attr)>) -> Node {
        Node {
            name: output.into(),
            op: op.into(),
            domain: String::new(),
            inputs: inputs.iter().map(|s| s.to_string()).collect(),
            outputs: vec![output.into()],
            attrs,
        }
    }

    fn shape(dims: &[usize]) -> ValueShape {
        ValueShape {
            dtype: crate::tensor::DType::F32,
            shape: dims.to_vec(),
            constant: None,
        }
    }

    fn ints(name: &str, v: &[i64]) -> (String, Attr) {
        (name.into(), Attr::Ints(v.to_vec()))
    }

    fn graph(nodes: Vec<Node>, initializers: Vec<(&str, Tensor)>) -> Graph {
        Graph {
            name: "t".into(),
            opset: 19,
            inputs: vec![],
            outputs: vec![],
            initializers: initializers
                .into_iter()
                .map(|(n, t)| (n.to_string(), t))
                .collect(),
            nodes,
        }
    }

    fn i64s(v: &[i64]) -> Tensor {
        Tensor {
            shape: vec![v.len()],
            data: Data::I64(v.to_vec()),
        }
    }

    #[test]
    fn a_patch_grid_read_as_tokens_is_a_view_and_its_transpose_is_not() {
        // [1, C, H, W] → Reshape [1, C, H·W] → Transpose(0, 2, 1) = [1, tokens, C]: the NHWC bytes.
        let (c, h, w) = (5, 3, 7);
        let g = graph(
            vec![
                node("Reshape", &["map", "s"], "flat", vec![]),
                node(
                    "Transpose",
                    &["flat"],
                    "tokens",
                    vec![ints("perm", &[0, 2, 1])],
                ),
                node(
                    "Transpose",
                    &["tokens"],
                    "wrong",
                    vec![ints("perm", &[0, 2, 1])],
                ),
            ],
            vec![("s", i64s(&[1, c as i64, (h * w) as i64]))],
        );
        let shapes: HashMap<String, ValueShape> = [
            ("map", shape(&[1, c, h, w])),
            ("flat", shape(&[1, c, h * w])),
            ("tokens", shape(&[1, h * w, c])),
            ("wrong", shape(&[1, c, h * w])),
        ]
        .into_iter()
        .map(|(n, s)| (n.to_string(), s))
        .collect();
        let o = origins(&g, &shapes);
        assert_eq!(o["tokens"].source, "map");
        assert!(is_view(&o["tokens"], &[1, h * w, c], &[1, c, h, w]));
        assert!(!is_view(&o["flat"], &[1, c, h * w], &[1, c, h, w]));
        // Back to channel-major is the NCHW order, not the model's bytes.
        assert!(!is_view(&o["wrong"], &[1, c, h * w], &[1, c, h, w]));
        assert_eq!(model_order(&[1, 2, 1, 2]), vec![0, 2, 1, 3]);
    }

    #[test]
    fn heads_cut_from_one_projection_are_found_and_a_shuffled_one_is_not() {
        // qkv [N, 3E] → Reshape [N, 3, H, dh] → Transpose (1, 2, 0, 3) = [3, H, N, dh] → Gather.
        let (n, heads, dh) = (6, 2, 4);
        let e = heads * dh;
        let mk = |perm: &[i64]| {
            graph(
                vec![
                    node("Reshape", &["qkv", "s"], "split", vec![]),
                    node("Transpose", &["split"], "heads", vec![ints("perm", perm)]),
                    node(
                        "Gather",
                        &["heads", "zero"],
                        "q",
                        vec![("axis".into(), Attr::Int(0))],
                    ),
                    node(
                        "Gather",
                        &["heads", "one"],
                        "k0",
                        vec![("axis".into(), Attr::Int(0))],
                    ),
                    node("Transpose", &["k0"], "k", vec![ints("perm", &[0, 2, 1])]),
                ],
                vec![
                    ("s", i64s(&[n as i64, 3, heads as i64, dh as i64])),
                    (
                        "zero",
                        Tensor {
                            shape: vec![],
                            data: Data::I64(vec![0]),
                        },
                    ),
                    (
                        "one",
                        Tensor {
                            shape: vec![],
                            data: Data::I64(vec![1]),
                        },
                    ),
                ],
            )
        };
        let shapes: HashMap<String, ValueShape> = [
            ("qkv", shape(&[n, 3 * e])),
            ("split", shape(&[n, 3, heads, dh])),
            ("heads", shape(&[3, heads, n, dh])),
            ("q", shape(&[heads, n, dh])),
            ("k0", shape(&[heads, n, dh])),
            ("k", shape(&[heads, dh, n])),
        ]
        .into_iter()
        .map(|(n, s)| (n.to_string(), s))
        .collect();
        let g = mk(&[1, 2, 0, 3]);
        let o = origins(&g, &shapes);
        let (q, tokens, h, d) = part(&o, &shapes, "q", false).unwrap();
        assert_eq!(
            (q.source.as_str(), q.column, tokens, h, d),
            ("qkv", 0, n, heads, dh)
        );
        let (k, ..) = part(&o, &shapes, "k", true).unwrap();
        assert_eq!(k.column, e);
        // The same shapes with heads and tokens swapped in the split are not head blocks.
        let g = mk(&[1, 0, 2, 3]);
        let mut shapes2 = shapes.clone();
        shapes2.insert("heads".into(), shape(&[3, n, heads, dh]));
        shapes2.insert("q".into(), shape(&[n, heads, dh]));
        let o = origins(&g, &shapes2);
        assert!(part(&o, &shapes2, "q", false).is_none());
    }
}
