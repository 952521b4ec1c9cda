//! Cross-covariance attention (XCiT's XCA, EdgeNeXt's SDTA) onto the core's
//! [`Op::ChannelAttention`], as timm writes it and both exporters spell it:
//!
//! ```text
//! q, k, v = qkv(x).reshape(B, N, 3, H, d).permute(2, 0, 3, 4, 1)      each [B, H, d, N]
//! q, k = F.normalize(q, dim=-1), F.normalize(k, dim=-1)
//! attn = softmax((q @ k.transpose(-2, -1)) * temperature, dim=-1)  [B, H, d, d]
//! y = (attn @ v).permute(0, 3, 1, 2).reshape(B, N, C)
//! ```
//!
//! The rule finds `MatMul(Softmax(Mul?(MatMul(q̂, k̂ᵀ), τ)), v)` where q̂, k̂ are `F.normalize`
//! along the tokens of q and k, and q, k, v are head blocks of one projection's columns
//! ([`views`](super::super::views) follows the reshape, permute and unbind). It writes the
//! projection's Q, K and V columns as three FCs `[1, 1, N, C]`, an L2 normalization along the
//! tokens for Q and K (op 18, scale 1/127), and one channel-attention node whose per-head β is
//! τ_h; its output is the token-major `[B, N, C]` the graph reads next. Batch 1.

use super::{err, le_bytes_i32, unsupported, Block, Ctx};
use crate::onnx::{Error, Node};
use crate::xam::builder::{NodeSpec, QuantSpec, TensorSpec};
use crate::xam::views;
use std::collections::HashSet;
use xalign_core::kernels::attention::pv_multiplier;
use xalign_core::kernels::channel_attention::ChannelAttentionPlan;
use xalign_core::model::{DType, Op};
use xalign_core::tensor::{QuantParams, Requant};

/// One XCA block found in the graph.
#[derive(Debug, Clone)]
pub(super) struct XcaMatch {
    /// The `attn @ v` MatMul, where the block is lowered.
    pub pv: usize,
    /// Q, K, V: the projection value and first column of each block, and its range's value.
    parts: [views::Part; 3],
    /// The projection node (MatMul or Gemm) whose columns Q, K, V are.
    projection: usize,
    tokens: usize,
    heads: usize,
    head_dim: usize,
    /// β per head.
    betas: Vec<f32>,
    /// Every node the block replaces (skipped in the main loop).
    pub parts_nodes: Vec<usize>,
}

fn producer(cx: &Ctx<'_>, v: &str) -> Option<usize> {
    cx.graph
        .nodes
        .iter()
        .position(|n| n.outputs.iter().any(|o| o == v))
}

/// Every XCA block of the graph, with the F.normalize matches they use.
pub(super) fn find(cx: &Ctx<'_>, normalize: &[super::l2norm::Normalize]) -> Vec<XcaMatch> {
    let g = cx.graph;
    let mut out = Vec::new();
    for (pv, node) in g.nodes.iter().enumerate() {
        if let Some(m) = match_at(cx, normalize, pv, node) {
            out.push(m);
        }
    }
    out
}

fn match_at(
    cx: &Ctx<'_>,
    normalize: &[super::l2norm::Normalize],
    pv: usize,
    node: &Node,
) -> Option<XcaMatch> {
    let g = cx.graph;
    if node.op != "MatMul" || node.inputs.len() != 2 {
        return None;
    }
    let sm = producer(cx, &node.inputs[0])?;
    let smn = &g.nodes[sm];
    let rank = cx.shape(&smn.inputs[0])?.len() as i64;
    let axis = smn.int("axis", -1).ok()?;
    if smn.op != "Softmax" || (axis != -1 && axis != rank - 1) {
        return None;
    }
    let mut nodes = vec![sm, pv];
    // Optional temperature: Mul by a constant of one or H elements.
    let mut value = smn.inputs[0].clone();
    let mut tau: Option<Vec<f32>> = None;
    let p = producer(cx, &value)?;
    if g.nodes[p].op == "Mul" {
        let m = &g.nodes[p];
        let (a, b) = (&m.inputs[0], &m.inputs[1]);
        let (c, v) = match (cx.constant_tensor(a), cx.constant_tensor(b)) {
            (None, Some(t)) => (t, a),
            (Some(t), None) => (t, b),
            _ => return None,
        };
        tau = Some(c.data.to_f64().iter().map(|&x| x as f32).collect());
        value = v.clone();
        nodes.push(p);
    }
    let qk = producer(cx, &value)?;
    if g.nodes[qk].op != "MatMul" {
        return None;
    }
    nodes.push(qk);
    let (qn, kt) = (&g.nodes[qk].inputs[0], &g.nodes[qk].inputs[1]);
    // k̂ᵀ: a Transpose swapping the last two axes of k̂.
    let t = producer(cx, kt)?;
    let tn = &g.nodes[t];
    let r = cx.shape(kt)?.len();
    let swap: Vec<i64> = (0..r as i64)
        .map(|a| match a {
            _ if a == r as i64 - 1 => r as i64 - 2,
            _ if a == r as i64 - 2 => r as i64 - 1,
            _ => a,
        })
        .collect();
    if tn.op != "Transpose" || tn.ints("perm").ok()?? != swap {
        return None;
    }
    nodes.push(t);
    let kn = &tn.inputs[0];
    // q̂, k̂: F.normalize along the last axis (the tokens).
    let norm_of = |v: &str| {
        let d = producer(cx, v)?;
        let m = normalize.iter().find(|m| m.div == d)?;
        let r = cx.shape(&m.x)?.len() as i64;
        (m.axis == -1 || m.axis == r - 1).then_some((d, m))
    };
    let ((dq, mq), (dk, mk)) = (norm_of(qn)?, norm_of(kn)?);
    nodes.extend([dq, dk]);
    nodes.extend(mq.parts.iter().chain(&mk.parts));
    let v = &node.inputs[1];
    let part = |value: &str| -> Option<(views::Part, usize, usize, usize)> {
        views::head_block(&cx.origins, &cx.shapes, value)
    };
    let (q, k, vv) = (part(&mq.x)?, part(&mk.x)?, part(v)?);
    let (tokens, heads, head_dim) = (q.1, q.2, q.3);
    if (k.1, k.2, k.3) != (tokens, heads, head_dim)
        || (vv.1, vv.2, vv.3) != (tokens, heads, head_dim)
    {
        return None;
    }
    if q.0.source != k.0.source || q.0.source != vv.0.source {
        return None;
    }
    // The projection's output: a MatMul (+ bias Add) or Gemm; the parts read its columns.
    let pj = producer(cx, &q.0.source)?;
    let projection = match g.nodes[pj].op.as_str() {
        "Add" => g.nodes[pj]
            .inputs
            .iter()
            .find_map(|i| producer(cx, i).filter(|&p| g.nodes[p].op == "MatMul"))?,
        "MatMul" | "Gemm" => pj,
        _ => return None,
    };
    let betas = match tau {
        None => vec![1.0; heads],
        Some(t) if t.len() == 1 => vec![t[0]; heads],
        Some(t) if t.len() == heads => t,
        Some(_) => return None,
    };
    // The layout and slice nodes between the projection and q, k, v.
    for value in [&mq.x, &mk.x, v] {
        let mut cur = value.clone();
        while cur != q.0.source {
            let p = producer(cx, &cur)?;
            let op = g.nodes[p].op.as_str();
            if !(views::LAYOUT_OPS.contains(&op) || op == "Slice" || op == "Split") {
                return None;
            }
            nodes.push(p);
            cur = g.nodes[p].inputs.first()?.clone();
        }
    }
    // The projection is replaced too when only the block reads it.
    let inside: HashSet<usize> = nodes.iter().copied().collect();
    let only_block = |value: &str| {
        !g.outputs.iter().any(|o| o.name == value)
            && g.nodes
                .iter()
                .enumerate()
                .all(|(r, n)| inside.contains(&r) || !n.inputs.iter().any(|x| x == value))
    };
    if only_block(&q.0.source) {
        nodes.push(pj);
        if pj != projection {
            nodes.push(projection);
        }
    }
    nodes.retain(|&n| n != pv);
    nodes.sort();
    nodes.dedup();
    Some(XcaMatch {
        pv,
        parts: [q.0, k.0, vv.0],
        projection,
        tokens,
        heads,
        head_dim,
        betas,
        parts_nodes: nodes,
    })
}

/// Lowers the block at its `attn @ v` node.
pub(super) fn lower(
    cx: &mut Ctx<'_>,
    node: &Node,
    m: &XcaMatch,
    skip: &mut [bool],
) -> Result<(), Error> {
    let (n, c) = (m.tokens, m.heads * m.head_dim);
    let proj = cx.graph.nodes[m.projection].clone();
    let pi = m.projection;
    let mut ids = [0usize; 3];
    for (w, part) in m.parts.iter().enumerate() {
        let block = Block {
            column: part.column,
            width: c,
            range_of: part.range_of.clone(),
            name: format!("{}/{}", part.source, ["q", "k", "v"][w]),
            dims: Some(vec![1, 1, n, c]),
            key: None,
        };
        ids[w] = super::lower_linear_part(cx, pi, &proj, skip, Some(block))?
            .ok_or_else(|| err(node, "the projection block was not written"))?;
    }
    // q̂, k̂: L2-normalized along the tokens (axis 2 of [1, 1, N, C]).
    let unit = |cx: &mut Ctx<'_>, x: usize, name: String| {
        let y = cx.spec.add(TensorSpec {
            name,
            dtype: DType::I8,
            dims: vec![1, 1, n, c],
            quant: QuantSpec::PerTensor(1.0 / 127.0, 0),
            data: None,
        });
        cx.spec.nodes.push(NodeSpec {
            second_output: None,
            op: Op::L2Norm,
            inputs: vec![x],
            output: y,
            params: vec![2],
            scratch: 0,
        });
        y
    };
    let qn = unit(cx, ids[0], format!("{}/q_unit", m.parts[0].source));
    let kn = unit(cx, ids[1], format!("{}/k_unit", m.parts[0].source));
    let v = ids[2];
    // The output: token-major, in the tokens' own model dims where the graph reads a view.
    let output = node.outputs[0].clone();
    let qo = cx.quant(&output);
    let views_of: Vec<String> = cx
        .origins
        .iter()
        .filter(|(_, o)| o.source == output && is_token_major(o, n, m.heads, m.head_dim))
        .map(|(name, _)| name.clone())
        .collect();
    let x_dims = {
        let x = cx.input(&proj, 0)?;
        cx.spec.tensors[x].dims.clone()
    };
    let lead: usize = x_dims.iter().rev().skip(1).product();
    let dims = match x_dims.split_last() {
        Some((_, rest)) if lead == n => rest.iter().copied().chain([c]).collect(),
        _ => vec![1, 1, n, c],
    };
    // Named after a token-major `[B, N, C]` view where the graph has one (what `xalign check`
    // compares against; a 4-D `[B, N, H, d]` view would read as NCHW there).
    let name = views_of
        .iter()
        .filter(|v| cx.shape(v).is_some_and(|s| s.len() == 3))
        .chain(&views_of)
        .min_by_key(|v| (cx.shape(v).map_or(0, |s| s.len()) != 3, v.as_str()))
        .cloned()
        .unwrap_or_else(|| format!("{output}/tokens"));
    let y = cx.spec.add(TensorSpec {
        name,
        dtype: DType::I8,
        dims: dims.clone(),
        quant: QuantSpec::PerTensor(qo.0, qo.1),
        data: None,
    });
    let qp = |cx: &Ctx<'_>, t: usize| {
        let (scale, zero_point) = cx.tensor_quant(t);
        QuantParams { scale, zero_point }
    };
    let (pq, pk, pv) = (qp(cx, qn), qp(cx, kn), qp(cx, v));
    let mq = pv_multiplier(pv.scale, qo.0).map_err(|e| err(node, e.to_string()))?;
    let (mult, shift) = ([mq.multiplier], [mq.shift]);
    let betas: Vec<i32> = m.betas.iter().map(|b| b.to_bits() as i32).collect();
    let plan = ChannelAttentionPlan::new(
        n,
        c,
        m.heads,
        pq,
        pk,
        pv,
        &betas,
        Requant {
            multipliers: &mult,
            shifts: &shift,
            output_zero_point: qo.1,
            act_min: -128,
            act_max: 127,
        },
    )
    .map_err(|e| {
        unsupported(
            node,
            format!("channel attention the core cannot run: {e} (temperatures must be > 0)"),
        )
    })?;
    let bid = cx.constant(
        &format!("{output}/betas"),
        DType::I32,
        vec![m.heads],
        le_bytes_i32(&betas),
        QuantSpec::None,
    );
    let mid = cx.constant(
        &format!("{output}/multiplier"),
        DType::I32,
        vec![1],
        le_bytes_i32(&mult),
        QuantSpec::None,
    );
    let sid = cx.constant(
        &format!("{output}/shift"),
        DType::I32,
        vec![1],
        le_bytes_i32(&shift),
        QuantSpec::None,
    );
    cx.spec.nodes.push(NodeSpec {
        second_output: None,
        op: Op::ChannelAttention,
        inputs: vec![qn, kn, v, bid, mid, sid],
        output: y,
        params: vec![m.heads as i32],
        scratch: plan.scratch_bytes,
    });
    // Every token-major view of the output reads this tensor.
    for name in views_of {
        if dims.len() == 4 && cx.shape(&name).is_some_and(|s| s.len() != 4) {
            cx.token_views.borrow_mut().insert(name.clone());
        }
        cx.ids.insert(name, y);
    }
    Ok(())
}

/// Whether `o` (origin source = the block's output `[1, H, d, N]`) reads it token-major:
/// `[1, N, H·d]`, head `h` in columns `h·d ..`.
fn is_token_major(o: &views::Origin, n: usize, h: usize, d: usize) -> bool {
    o.index.len() == n * h * d
        && (0..n).all(|t| {
            (0..h).all(|hh| {
                (0..d).all(|i| o.index[t * h * d + hh * d + i] == ((hh * d + i) * n + t) as i64)
            })
        })
}
