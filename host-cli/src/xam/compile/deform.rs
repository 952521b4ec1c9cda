//! Modulated deformable convolution (`torchvision.ops.deform_conv2d`, ONNX `DeformConv`) onto
//! the core's [`Op::DeformConv2d`].
//!
//! The core kernel reads its offsets as i16 and its mask as u8 probabilities `m/256`
//! (docs/quantization.md, "Deformable convolution"). PyTorch computes both with one conv whose
//! output channels are cut: `om[:, :2K]` are the offsets and `sigmoid(om[:, 2K:])` the mask (the
//! X-Align pose fuser; mmcv's `ModulatedDeformConv2dPack` with `chunk`). The rule follows the
//! offsets and the mask logits back through a channel `Slice` or `Split` to their `Conv`, and
//! writes that conv's output rows for each range as a conv of its own:
//! - the offsets with an **i16** output, symmetric, at `max|offset| / 32767` over calibration
//!   (a sub-pixel resolution of 2^-15 of the largest offset, where int8 would give 1/127 of it);
//! - the mask logits as int8, then a sigmoid table writing u8 at scale 1/256, zero point 0.
//!
//! Output rows of a convolution are independent, so splitting it is exact. The original conv,
//! its slices and the sigmoid are not computed when nothing else reads them.

use super::{err, fused_clamp, no_auto_pad, unsupported, Ctx};
use crate::int8::{oihw_to_ohwi, quantize_bias, quantize_weights, symmetric_scale};
use crate::onnx::{Error, Node};
use crate::xam::builder::{NodeSpec, QuantSpec, TensorSpec};
use std::collections::HashSet;
use xalign_core::fixed::quantize_multiplier;
use xalign_core::kernels::conv::{Conv2dParams, Conv2dPlan};
use xalign_core::kernels::deform::{self, DeformParams, DeformPlan};
use xalign_core::kernels::lut::{LutFunction, LutPlan};
use xalign_core::model::{DType, Op};
use xalign_core::tensor::{QuantParams, Requant};
use xalign_core::{Padding, Shape4};

/// Output channels `c0..c1` of conv node `conv`, read as ONNX value `value`.
#[derive(Debug, Clone)]
struct Rows {
    conv: usize,
    c0: usize,
    c1: usize,
    value: String,
}

/// A `DeformConv` whose offsets (and mask) come from convolutions.
#[derive(Debug, Clone)]
pub(super) struct DeformMatch {
    /// The `DeformConv` node.
    pub node: usize,
    offsets: Rows,
    /// The mask logits, and the sigmoid's output value.
    mask: Option<(Rows, String)>,
    /// Nodes this lowering replaces (convs, slices, sigmoid only it reads).
    pub parts: Vec<usize>,
}

fn producer(cx: &Ctx<'_>, value: &str) -> Option<usize> {
    cx.graph
        .nodes
        .iter()
        .position(|n| n.outputs.iter().any(|o| o == value))
}

/// Where the channels of `value` come from: a conv output itself, a channel cut of one, or a
/// channel concat of adjacent cuts; with the cut and concat nodes on the way.
fn rows_of(cx: &Ctx<'_>, value: &str) -> Option<(Rows, Vec<usize>)> {
    let p = producer(cx, value)?;
    let node = &cx.graph.nodes[p];
    let channels = |v: &str| cx.shape(v).filter(|s| s.len() == 4).map(|s| s[1]);
    match node.op.as_str() {
        "Conv" => Some((
            Rows {
                conv: p,
                c0: 0,
                c1: channels(value)?,
                value: value.to_string(),
            },
            vec![],
        )),
        "Slice" | "Split" => {
            let src = producer(cx, &node.inputs[0])?;
            if cx.graph.nodes[src].op != "Conv" {
                return None;
            }
            let (c0, c1) = if node.op == "Slice" {
                match super::slice::slice_ranges(cx, node).ok()?[..] {
                    [(1, s, e)] => (s, e),
                    _ => return None,
                }
            } else {
                let (axis, sizes) = super::slice::split_sizes(cx, node).ok()?;
                let k = node.outputs.iter().position(|o| o == value)?;
                let start: usize = sizes[..k].iter().sum();
                (axis == 1).then_some((start, start + sizes[k]))?
            };
            Some((
                Rows {
                    conv: src,
                    c0,
                    c1,
                    value: value.to_string(),
                },
                vec![p],
            ))
        }
        // `cat(o1, o2)` of adjacent cuts of one conv (mmcv's offsets): one run of its rows.
        "Concat" => {
            let rank = cx.shape(value)?.len();
            let axis = node.int("axis", 0).ok()?;
            if rank != 4 || !(axis == 1 || axis == -3) {
                return None;
            }
            let mut parts = vec![p];
            let mut run: Option<Rows> = None;
            for v in &node.inputs {
                let (r, cut) = rows_of(cx, v)?;
                parts.extend(cut);
                run = match run {
                    None => Some(r),
                    Some(a) if a.conv == r.conv && a.c1 == r.c0 => Some(Rows { c1: r.c1, ..a }),
                    Some(_) => return None,
                };
            }
            let run = run?;
            Some((
                Rows {
                    value: value.to_string(),
                    ..run
                },
                parts,
            ))
        }
        _ => None,
    }
}

/// Every `DeformConv` whose offsets and mask trace back to convolutions.
pub(super) fn find(cx: &Ctx<'_>) -> Vec<DeformMatch> {
    let mut found = Vec::new();
    for (i, node) in cx.graph.nodes.iter().enumerate() {
        if node.op != "DeformConv" {
            continue;
        }
        let Some((offsets, mut parts)) = node.inputs.get(2).and_then(|v| rows_of(cx, v)) else {
            continue;
        };
        let mask = match node.inputs.get(4).filter(|m| !m.is_empty()) {
            None => None,
            Some(m) => {
                let Some(s) = producer(cx, m).filter(|&s| cx.graph.nodes[s].op == "Sigmoid") else {
                    continue;
                };
                let Some((rows, cut)) = rows_of(cx, &cx.graph.nodes[s].inputs[0]) else {
                    continue;
                };
                parts.extend(cut);
                parts.push(s);
                Some((rows, m.clone()))
            }
        };
        parts.push(offsets.conv);
        if let Some((r, _)) = &mask {
            parts.push(r.conv);
        }
        found.push(DeformMatch {
            node: i,
            offsets,
            mask,
            parts,
        });
    }
    // A part is replaced only if everything that reads it is the match's (or another part
    // being replaced): otherwise it is lowered as well, for its other readers.
    for m in &mut found {
        let mut inside: HashSet<usize> = HashSet::from([m.node]);
        let mut changed = true;
        while changed {
            changed = false;
            for &p in &m.parts {
                if inside.contains(&p) {
                    continue;
                }
                let node = &cx.graph.nodes[p];
                let graph_out = node
                    .outputs
                    .iter()
                    .any(|o| cx.graph.outputs.iter().any(|g| &g.name == o));
                let readers_inside = cx.graph.nodes.iter().enumerate().all(|(r, rn)| {
                    inside.contains(&r) || !rn.inputs.iter().any(|x| node.outputs.contains(x))
                });
                if !graph_out && readers_inside {
                    inside.insert(p);
                    changed = true;
                }
            }
        }
        m.parts.retain(|p| inside.contains(p));
        m.parts.sort();
        m.parts.dedup();
    }
    found
}

fn ints(node: &Node, name: &str, default: &[i64]) -> Result<Vec<usize>, Error> {
    super::ints(node, name, default)
}

/// Writes output rows `rows` of a conv as a conv of their own with output type `dtype` at
/// `q`; returns the output tensor.
fn emit_rows(cx: &mut Ctx<'_>, rows: &Rows, dtype: DType, q: (f32, i32)) -> Result<usize, Error> {
    let conv = &cx.graph.nodes[rows.conv];
    conv.check_attrs(&[
        "strides",
        "pads",
        "dilations",
        "group",
        "kernel_shape",
        "auto_pad",
    ])?;
    no_auto_pad(conv)?;
    if conv.int("group", 1)? != 1 {
        return Err(unsupported(
            conv,
            "a grouped conv computing deformable-conv offsets",
        ));
    }
    let wshape = cx
        .constant_tensor(&conv.inputs[1])
        .map(|t| t.shape.clone())
        .ok_or_else(|| err(conv, "weights must be a constant"))?;
    let [o, ci, kh, kw] = wshape[..] else {
        return Err(unsupported(conv, "only 2-D convolution"));
    };
    if rows.c1 > o || rows.c0 >= rows.c1 {
        return Err(err(conv, "channel cut outside the conv's outputs"));
    }
    let w = cx.initializer(conv, 1)?;
    let bias = if conv.inputs.len() > 2 && !conv.inputs[2].is_empty() {
        cx.initializer(conv, 2)?
    } else {
        vec![0.0; o]
    };
    if bias.len() != o || w.len() != o * ci * kh * kw {
        return Err(err(
            conv,
            "weights or bias disagree with the output channels",
        ));
    }
    let per = ci * kh * kw;
    let n = rows.c1 - rows.c0;
    let ohwi = oihw_to_ohwi(&w, o, ci, kh, kw);
    let (wq, ws) = quantize_weights(&ohwi[rows.c0 * per..rows.c1 * per], n);
    let x = cx.input(conv, 0)?;
    let (sx, zx) = cx.tensor_quant(x);
    let bq = quantize_bias(&bias[rows.c0..rows.c1], sx, &ws);
    let (mut mult, mut shift) = (vec![0i32; n], vec![0i32; n]);
    for c in 0..n {
        let m = quantize_multiplier(sx as f64 * ws[c] as f64 / q.0 as f64)
            .map_err(|e| err(conv, e.to_string()))?;
        mult[c] = m.multiplier;
        shift[c] = m.shift;
    }
    let s = ints(conv, "strides", &[1, 1])?;
    let d = ints(conv, "dilations", &[1, 1])?;
    let p = ints(conv, "pads", &[0, 0, 0, 0])?;
    if s.len() != 2 || d.len() != 2 || p.len() != 4 {
        return Err(unsupported(conv, "only 2-D convolution"));
    }
    let (act_min, act_max) = match dtype {
        DType::I16 => (i16::MIN as i32, i16::MAX as i32),
        _ => (-128, 127),
    };
    let params = Conv2dParams {
        stride_h: s[0],
        stride_w: s[1],
        dilation_h: d[0],
        dilation_w: d[1],
        padding: Padding {
            top: p[0],
            left: p[1],
            bottom: p[2],
            right: p[3],
        },
        groups: 1,
    };
    let xd = cx.spec.tensors[x].dims.clone();
    if xd.len() != 4 {
        return Err(unsupported(conv, "the conv's input is not a 4-D map"));
    }
    let requant = Requant {
        multipliers: &mult,
        shifts: &shift,
        output_zero_point: q.1,
        act_min,
        act_max,
    };
    let (xs, fs) = (
        Shape4::new(xd[0], xd[1], xd[2], xd[3]),
        Shape4::new(n, kh, kw, ci),
    );
    let plan = match dtype {
        DType::I16 => Conv2dPlan::new_i16(params, xs, zx, fs, &wq, Some(&bq), requant),
        _ => Conv2dPlan::new(params, xs, zx, fs, &wq, Some(&bq), requant),
    }
    .map_err(|e| err(conv, e.to_string()))?;
    let out = plan.output;
    let name = format!("{}/{}..{}", conv.name, rows.c0, rows.c1);
    let [wid, bid, mid, sid] =
        cx.layer_constants(&name, vec![n, kh, kw, ci], &wq, ws, &bq, &mult, &shift);
    // Named as the ONNX value for `inspect` and `check`, but not bound to it: no other op
    // reads an i16 tensor or the logits of a replaced cut.
    let y = cx.spec.add(TensorSpec {
        name: rows.value.clone(),
        dtype,
        dims: vec![out.n, out.h, out.w, out.c],
        quant: QuantSpec::PerTensor(q.0, q.1),
        data: None,
    });
    let words = [s[0], s[1], d[0], d[1], p[0], p[2], p[1], p[3], 1]
        .iter()
        .map(|&v| v as i32)
        .chain([act_min, act_max])
        .collect();
    cx.spec.nodes.push(NodeSpec {
        second_output: None,
        op: Op::Conv2d,
        inputs: vec![x, wid, bid, mid, sid],
        output: y,
        params: words,
        scratch: plan.scratch_bytes,
    });
    Ok(y)
}

/// The calibrated range of `value` as `(lo, hi)`.
fn range(cx: &Ctx<'_>, value: &str) -> (f32, f32) {
    cx.ranges
        .get(value)
        .copied()
        .filter(|(lo, hi)| lo <= hi)
        .unwrap_or((0.0, 0.0))
}

/// Lowers `DeformConv` node `i` of match `m`.
pub(super) fn lower(
    cx: &mut Ctx<'_>,
    i: usize,
    node: &Node,
    m: &DeformMatch,
    skip: &mut [bool],
) -> Result<(), Error> {
    node.check_attrs(&[
        "dilations",
        "group",
        "kernel_shape",
        "offset_group",
        "pads",
        "strides",
    ])?;
    let x = cx.input(node, 0)?;
    let (sx, zx) = cx.tensor_quant(x);
    let xd = cx.spec.tensors[x].dims.clone();
    let wshape = cx
        .constant_tensor(&node.inputs[1])
        .map(|t| t.shape.clone())
        .ok_or_else(|| err(node, "weights must be a constant"))?;
    let [mo, cg, kh, kw] = wshape[..] else {
        return Err(unsupported(node, "only 2-D deformable convolution"));
    };
    if xd.len() != 4 {
        return Err(unsupported(node, "the input is not a 4-D map"));
    }
    let s = ints(node, "strides", &[1, 1])?;
    let d = ints(node, "dilations", &[1, 1])?;
    let p = ints(node, "pads", &[0, 0, 0, 0])?;
    if s.len() != 2 || d.len() != 2 || p.len() != 4 {
        return Err(unsupported(node, "only 2-D deformable convolution"));
    }
    let count = |name: &str| -> Result<usize, Error> {
        let v = node.int(name, 1)?;
        usize::try_from(v).map_err(|_| node.invalid_attr(name, format!("{v}")))
    };
    let (groups, offset_groups) = (count("group")?, count("offset_group")?);
    let params = DeformParams {
        stride_h: s[0],
        stride_w: s[1],
        dilation_h: d[0],
        dilation_w: d[1],
        padding: Padding {
            top: p[0],
            left: p[1],
            bottom: p[2],
            right: p[3],
        },
        groups,
        offset_groups,
    };
    let taps = kh * kw;
    if m.offsets.c1 - m.offsets.c0 != 2 * offset_groups * taps {
        return Err(err(
            node,
            format!(
                "offsets have {} channels, not 2·{offset_groups}·{taps}",
                m.offsets.c1 - m.offsets.c0
            ),
        ));
    }
    if let Some((r, _)) = &m.mask {
        if r.c1 - r.c0 != offset_groups * taps {
            return Err(err(
                node,
                "the mask's channels are not offset groups × taps",
            ));
        }
    }

    // Offsets: i16, symmetric over the calibrated range.
    let (lo, hi) = range(cx, &m.offsets.value);
    let offset_scale = symmetric_scale(lo.abs().max(hi.abs()), 32767.0);
    let off = emit_rows(cx, &m.offsets, DType::I16, (offset_scale, 0))?;
    // Mask: int8 logits, then the sigmoid table to u8 at 1/256.
    let mask = match &m.mask {
        None => None,
        Some((rows, sigmoid)) => {
            let qm = cx.quant(&rows.value);
            let logits = emit_rows(cx, rows, DType::I8, qm)?;
            let plan = LutPlan::new(
                LutFunction::Sigmoid,
                QuantParams::new(qm.0, qm.1).map_err(|e| err(node, e.to_string()))?,
                QuantParams::new(1.0 / 256.0, -128).map_err(|e| err(node, e.to_string()))?,
            )
            .map_err(|e| err(node, e.to_string()))?;
            // The u8 table: the int8 entries at zero point −128, plus 128.
            let table = cx.constant(
                &format!("{sigmoid}/table"),
                DType::U8,
                vec![256],
                plan.table.iter().map(|&v| v as u8 ^ 0x80).collect(),
                QuantSpec::None,
            );
            let dims = cx.spec.tensors[logits].dims.clone();
            let y = cx.spec.add(TensorSpec {
                name: sigmoid.clone(),
                dtype: DType::U8,
                dims,
                quant: QuantSpec::PerTensor(1.0 / 256.0, 0),
                data: None,
            });
            cx.spec.nodes.push(NodeSpec {
                second_output: None,
                op: Op::Lut,
                inputs: vec![logits, table],
                output: y,
                params: vec![],
                scratch: 0,
            });
            Some(y)
        }
    };

    // The deformable conv, with a following ReLU / Clip(0, ·) fused as its clamp.
    let mut out = node.outputs[0].clone();
    let mut clamp = (f32::NEG_INFINITY, f32::INFINITY);
    if let Some((j, o, a, b)) = cx.fused_activation(&out, i) {
        skip[j] = true;
        out = o;
        clamp = (a, b);
    }
    let qo = cx.quant(&out);
    let (act_min, act_max) = fused_clamp(qo, clamp);
    let w = cx.initializer(node, 1)?;
    if w.len() != mo * cg * kh * kw {
        return Err(err(node, "weights disagree with their shape"));
    }
    let (wq, ws) = quantize_weights(&oihw_to_ohwi(&w, mo, cg, kh, kw), mo);
    let bias = if node.inputs.len() > 3 && !node.inputs[3].is_empty() {
        cx.initializer(node, 3)?
    } else {
        vec![0.0; mo]
    };
    if bias.len() != mo {
        return Err(err(node, "bias length differs from the output channels"));
    }
    let bq = quantize_bias(&bias, sx, &ws);
    let (mut mult, mut shift) = (vec![0i32; mo], vec![0i32; mo]);
    deform::requant_multipliers(sx, &ws, qo.0, &mut mult, &mut shift)
        .map_err(|e| err(node, e.to_string()))?;
    let plan = DeformPlan::new(
        params,
        Shape4::new(xd[0], xd[1], xd[2], xd[3]),
        zx,
        Shape4::new(mo, kh, kw, cg),
        &wq,
        Some(&bq),
        offset_scale,
        mask.is_some(),
        Requant {
            multipliers: &mult,
            shifts: &shift,
            output_zero_point: qo.1,
            act_min,
            act_max,
        },
    )
    .map_err(|e| err(node, e.to_string()))?;
    let name = node.name.clone();
    let [wid, bid, mid, sid] =
        cx.layer_constants(&name, vec![mo, kh, kw, cg], &wq, ws, &bq, &mult, &shift);
    let y = cx.arena(&out, qo).map_err(|e| err(node, e))?;
    let mut inputs = vec![x, off, wid, bid, mid, sid];
    inputs.extend(mask);
    let words = [
        s[0],
        s[1],
        d[0],
        d[1],
        p[0],
        p[2],
        p[1],
        p[3],
        groups,
        offset_groups,
    ]
    .iter()
    .map(|&v| v as i32)
    .chain([act_min, act_max])
    .collect();
    cx.spec.nodes.push(NodeSpec {
        second_output: None,
        op: Op::DeformConv2d,
        inputs,
        output: y,
        params: words,
        // The portable paths' scratch: the AMX tile's extra bytes would grow every target's
        // arena (15 KiB for a 3×3×32 kernel on a Cortex-M7) for one host ISA.
        scratch: plan.scratch_bytes,
    });
    Ok(())
}
