//! The self-attention X-FF fuser (PAPER.md, X-FF variant 1) in int8, composed from core
//! kernels, from its PyTorch export (`tests/golden/onnx/generate.py`, `AttentionFuser`):
//!
//! ```text
//! camera ‖ LiDAR BEV [H, W, 2C] ─ conv 3×3 stride 2 ─► tokens x [H/2·W/2, E]
//!   ─ FC ─► Q, K, V (one FC each, own quantization) ─ attention (heads, one query row at a time)
//!   ─ FC (out proj) ─► a;  x + a ─ LayerNorm ─ transposed conv 2×2 stride 2 ─► [H, W, E]
//! ```
//!
//! The token matrix is the NHWC patch grid itself, so no transposes run. Weights per output
//! channel symmetric int8; activations per-tensor asymmetric int8 from min/max over calibration
//! frames on the f32 reference engine (camera and LiDAR share one quantization so their concat
//! copies bytes).

use super::{int8_params, oihw_to_ohwi, range};
use crate::onnx::{Error, Graph};
use crate::reference;
use crate::tensor::Tensor;
use std::collections::HashMap;
use xalign_core::kernels::attention::{self, pv_multiplier, AttentionPlan};
use xalign_core::kernels::conv::{self, Conv2dParams, Conv2dPlan};
use xalign_core::kernels::elementwise::{self, AddParams, BinaryOp, BinaryPlan};
use xalign_core::kernels::fully_connected::{self, MatMulPlan};
use xalign_core::kernels::layer_norm::{self, layer_norm_params, LayerNormPlan};
use xalign_core::kernels::transpose_conv::{self, TransposeConvParams, TransposeConvPlan};
use xalign_core::tensor::{QuantParams, Requant};
use xalign_core::{Padding, Shape4};

fn err(m: impl Into<String>) -> Error {
    Error::Model(format!("attention fuser: {}", m.into()))
}

fn core_err(e: xalign_core::Error) -> Error {
    err(format!("core: {e}"))
}

use super::{Layer, Q};

/// The whole block, quantized.
#[derive(Debug, Clone)]
pub struct AttentionFuserInt8 {
    h: usize,
    w: usize,
    c_in: usize,
    c_cam: usize,
    embed: usize,
    heads: usize,
    q_in: Q,
    patch: Layer,
    qkv: [Layer; 3],
    attn_out: Q,
    out_proj: Layer,
    q_add: Q,
    ln_g: Vec<i32>,
    ln_b: Vec<i64>,
    ln_k: u32,
    ln_eps: f32,
    q_ln: Q,
    up: Layer,
    up_out_c: usize,
}

fn init<'g>(g: &'g Graph, name: &str) -> Result<&'g Tensor, Error> {
    g.initializers
        .get(name)
        .ok_or_else(|| err(format!("no initializer '{name}'")))
}

fn f32s(t: &Tensor) -> Result<&[f32], Error> {
    t.as_f32().ok_or_else(|| err("f32 weights expected"))
}

impl AttentionFuserInt8 {
    /// Quantizes the export, calibrating on `calibration` frames (inputs named as the graph's).
    pub fn from_onnx(
        graph: &Graph,
        calibration: &[Vec<(String, Tensor)>],
        heads: usize,
    ) -> Result<Self, Error> {
        // Calibrate first: running every frame through the reference engine also validates
        // every node (input counts, shapes) before anything below indexes into them.
        if calibration.is_empty() {
            return Err(err("at least one calibration frame is needed"));
        }
        let runs: Vec<HashMap<String, Tensor>> = calibration
            .iter()
            .map(|f| reference::run_all(graph, f))
            .collect::<Result<_, _>>()?;
        let node = |op: &str| {
            graph
                .nodes
                .iter()
                .find(|n| n.op == op)
                .ok_or_else(|| err(format!("no {op}")))
        };
        let (conv_n, ln_n, up_n) = (
            node("Conv")?,
            node("LayerNormalization")?,
            node("ConvTranspose")?,
        );
        // Q/K/V projection: the MatMul feeding the in-projection bias Add.
        let in_bias = init(graph, "attn.in_proj_bias")?;
        let add_in = graph
            .nodes
            .iter()
            .find(|n| {
                n.op == "Add" && n.inputs.get(1).map(String::as_str) == Some("attn.in_proj_bias")
            })
            .ok_or_else(|| err("no in-projection bias add"))?;
        let mm_in = graph
            .nodes
            .iter()
            .find(|n| n.op == "MatMul" && n.outputs[0] == add_in.inputs[0])
            .ok_or_else(|| err("no in-projection MatMul"))?;
        let w_in = init(graph, &mm_in.inputs[1])?; // [E, 3E]
        let [embed, three_e] = super::dims(w_in, "the in-projection")?;
        if three_e != 3 * embed || heads == 0 || embed % heads != 0 {
            return Err(err(
                "in-projection must be [E, 3E] with E divisible by the heads",
            ));
        }
        // The attention output (softmax · V) reshaped to [tokens, E] feeds the out-projection Gemm.
        let gemm = graph
            .nodes
            .iter()
            .find(|n| {
                n.op == "Gemm"
                    && n.inputs.get(1).map(String::as_str) == Some("attn.out_proj.weight")
            })
            .ok_or_else(|| err("no out-projection Gemm"))?;
        let residual = graph
            .nodes
            .iter()
            .find(|n| n.op == "Add" && n.outputs[0] == ln_n.inputs[0])
            .ok_or_else(|| err("no residual add before the LayerNorm"))?;
        let shape = graph.inputs[0]
            .static_shape()
            .ok_or_else(|| err("static input shapes"))?;
        let (c1, h, w) = (shape[1], shape[2], shape[3]);
        let c2 = graph.inputs[1]
            .static_shape()
            .ok_or_else(|| err("static input shapes"))?[1];

        let q_of = |name: &str| -> Result<Q, Error> {
            let ts: Vec<&Tensor> = runs
                .iter()
                .map(|r| r.get(name).ok_or_else(|| err(format!("no value '{name}'"))))
                .collect::<Result<_, _>>()?;
            let (lo, hi) = range(&ts);
            Ok(int8_params(lo, hi))
        };
        let q_in = {
            let ts: Vec<&Tensor> = calibration
                .iter()
                .flat_map(|f| [&f[0].1, &f[1].1])
                .collect();
            let (lo, hi) = range(&ts);
            int8_params(lo, hi)
        };
        let q_x = q_of(&conv_n.outputs[0])?;
        // Q, K, V ranges: columns of the in-projection output.
        let qkv_q: Vec<Q> = (0..3)
            .map(|part| {
                let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
                for r in &runs {
                    let t = &r[&add_in.outputs[0]];
                    for row in t.as_f32().unwrap_or(&[]).chunks(3 * embed) {
                        for &v in &row[part * embed..(part + 1) * embed] {
                            lo = lo.min(v);
                            hi = hi.max(v);
                        }
                    }
                }
                int8_params(lo, hi)
            })
            .collect();
        let attn_out = q_of(&gemm.inputs[0])?;
        let q_proj = q_of(&gemm.outputs[0])?;
        let q_add = q_of(&residual.outputs[0])?;
        let q_ln = q_of(&ln_n.outputs[0])?;
        let q_up = q_of(&up_n.outputs[0])?;

        // Patch conv.
        let cw = init(graph, &conv_n.inputs[1])?;
        let [co, ci, kh, kw] = super::dims(cw, "the patch conv weight")?;
        if (kh, kw) != (3, 3) || co != embed || ci != c1 + c2 {
            return Err(err(
                "patch embedding must be a 3×3 conv from camera ‖ LiDAR to E",
            ));
        }
        let patch = Layer::new(
            &oihw_to_ohwi(f32s(cw)?, co, ci, kh, kw),
            f32s(init(graph, super::nth(conv_n, 2)?)?)?,
            co,
            q_in.0,
            q_x,
        )?;
        // In-projection [E, 3E] (x · W) → three FCs with [units, depth] rows.
        let wv = f32s(w_in)?;
        let bv = f32s(in_bias)?;
        let mut qkv = Vec::with_capacity(3);
        for (part, &q) in qkv_q.iter().enumerate() {
            let rows: Vec<f32> = (0..embed)
                .flat_map(|u| (0..embed).map(move |d| (u, d)))
                .map(|(u, d)| wv[d * 3 * embed + part * embed + u])
                .collect();
            qkv.push(Layer::new(
                &rows,
                &bv[part * embed..(part + 1) * embed],
                embed,
                q_x.0,
                q,
            )?);
        }
        let qkv: [Layer; 3] = qkv.try_into().map_err(|_| err("three projections"))?;
        // Out-projection: Gemm with transB = 1 (weights [units, depth]).
        let wo = init(graph, "attn.out_proj.weight")?;
        if gemm.int("transB", 0)? != 1 {
            return Err(err("out-projection Gemm must have transB = 1"));
        }
        let bo = match gemm.inputs.get(2) {
            Some(b) if !b.is_empty() => f32s(init(graph, b)?)?.to_vec(),
            _ => vec![0.0; embed],
        };
        let out_proj = Layer::new(f32s(wo)?, &bo, embed, attn_out.0, q_proj)?;
        // LayerNorm.
        let gamma = f32s(init(graph, &ln_n.inputs[1])?)?;
        let beta = f32s(init(graph, super::nth(ln_n, 2)?)?)?;
        let (mut ln_g, mut ln_b) = (vec![0; embed], vec![0; embed]);
        let ln_k =
            layer_norm_params(gamma, beta, q_ln.0, &mut ln_g, &mut ln_b).map_err(core_err)?;
        let ln_eps = ln_n.float("epsilon", 1e-5)?;
        // Transposed conv: ONNX [C_in, C_out, kh, kw] → OHWI [C_out, kh, kw, C_in].
        let uw = init(graph, &up_n.inputs[1])?;
        let [ui, uo, ukh, ukw] = super::dims(uw, "the transposed conv weight")?;
        let uv = f32s(uw)?;
        let ohwi = super::convt_to_ohwi(uv, ui, uo, ukh, ukw);
        let up = Layer::new(
            &ohwi,
            f32s(init(graph, super::nth(up_n, 2)?)?)?,
            uo,
            q_ln.0,
            q_up,
        )?;
        Ok(AttentionFuserInt8 {
            h,
            w,
            c_in: c1 + c2,
            c_cam: c1,
            embed,
            heads,
            q_in,
            patch,
            qkv,
            attn_out,
            out_proj,
            q_add,
            ln_g,
            ln_b,
            ln_k,
            ln_eps,
            q_ln,
            up,
            up_out_c: uo,
        })
    }

    /// Runs the block in int8 on f32 camera and LiDAR BEV (NCHW), returning the dequantized
    /// output NCHW as the ONNX graph's, and the per-stage dequantized values by the graph's
    /// value names for error reports (`x`, `q`, `k`, `v`, `attention`, `proj`, `add`, `norm`,
    /// `output`, token-major `[tokens, E]` except `output`).
    pub fn run_stages(
        &self,
        cam: &Tensor,
        lidar: &Tensor,
    ) -> Result<Vec<(&'static str, Vec<f32>)>, Error> {
        let (h, w, e) = (self.h, self.w, self.embed);
        let c = |r: xalign_core::Result<()>| r.map_err(core_err);
        let cat8 = super::concat_bev_i8(
            cam,
            lidar,
            (self.c_cam, self.c_in - self.c_cam, h, w),
            self.q_in,
        )?;
        let mut scratch = vec![0u8; 1 << 20];
        // Patch embedding.
        let pp = Conv2dPlan::new(
            Conv2dParams {
                stride_h: 2,
                stride_w: 2,
                padding: Padding {
                    top: 1,
                    bottom: 1,
                    left: 1,
                    right: 1,
                },
                ..Conv2dParams::default()
            },
            Shape4::new(1, h, w, self.c_in),
            self.q_in.1,
            Shape4::new(e, 3, 3, self.c_in),
            &self.patch.weights,
            Some(&self.patch.bias),
            self.patch.requant(),
        )
        .map_err(core_err)?;
        let (th, tw) = (pp.output.h, pp.output.w);
        let n = th * tw;
        let mut x = vec![0i8; n * e];
        scratch.resize(pp.scratch_bytes.max(scratch.len()), 0);
        c(conv::eval(&pp, &cat8, &mut x, &mut scratch))?;
        // Q, K, V.
        let mut qkv = [vec![0i8; n * e], vec![0i8; n * e], vec![0i8; n * e]];
        for (l, out) in self.qkv.iter().zip(qkv.iter_mut()) {
            let fp = MatMulPlan::fully_connected(
                n,
                e,
                e,
                self.patch.out.1,
                &l.weights,
                0,
                Some(&l.bias),
                l.requant(),
            )
            .map_err(core_err)?;
            scratch.resize(fp.scratch_bytes.max(scratch.len()), 0);
            c(fully_connected::eval(&fp, &x, out, &mut scratch))?;
        }
        // Attention.
        let qp = |q: Q| QuantParams::new(q.0, q.1).map_err(core_err);
        let pv = pv_multiplier(self.qkv[2].out.0, self.attn_out.0).map_err(core_err)?;
        let (pm, ps) = ([pv.multiplier], [pv.shift]);
        let ap = AttentionPlan::new(
            n,
            self.heads,
            e / self.heads,
            qp(self.qkv[0].out)?,
            qp(self.qkv[1].out)?,
            qp(self.qkv[2].out)?,
            1.0 / ((e / self.heads) as f32).sqrt(),
            Requant {
                multipliers: &pm,
                shifts: &ps,
                output_zero_point: self.attn_out.1,
                act_min: -128,
                act_max: 127,
            },
        )
        .map_err(core_err)?;
        let mut att = vec![0i8; n * e];
        scratch.resize(ap.scratch_bytes.max(scratch.len()), 0);
        c(attention::eval(
            &ap,
            &qkv[0],
            &qkv[1],
            &qkv[2],
            &mut att,
            &mut scratch,
        ))?;
        // Out projection, residual, LayerNorm.
        let op = MatMulPlan::fully_connected(
            n,
            e,
            e,
            self.attn_out.1,
            &self.out_proj.weights,
            0,
            Some(&self.out_proj.bias),
            self.out_proj.requant(),
        )
        .map_err(core_err)?;
        let mut proj = vec![0i8; n * e];
        c(fully_connected::eval(&op, &att, &mut proj, &mut scratch))?;
        let add = AddParams::from_scales(
            self.patch.out.0,
            self.patch.out.1,
            self.out_proj.out.0,
            self.out_proj.out.1,
            self.q_add.0,
            self.q_add.1,
        )
        .map_err(core_err)?;
        let tok = Shape4::new(1, th, tw, e);
        let bp = BinaryPlan::new(BinaryOp::Add(add), tok, tok, -128, 127).map_err(core_err)?;
        let mut sum = vec![0i8; n * e];
        c(elementwise::eval(&bp, &x, &proj, &mut sum))?;
        let lp = LayerNormPlan::new(
            n,
            e,
            qp(self.q_add)?,
            self.ln_eps,
            &self.ln_g,
            &self.ln_b,
            self.ln_k,
            self.q_ln.1,
        )
        .map_err(core_err)?;
        let mut norm = vec![0i8; n * e];
        c(layer_norm::eval(&lp, &sum, &mut norm))?;
        // Back to the BEV resolution.
        let up = TransposeConvPlan::new(
            TransposeConvParams {
                stride_h: 2,
                stride_w: 2,
                ..TransposeConvParams::default()
            },
            tok,
            self.q_ln.1,
            Shape4::new(self.up_out_c, 2, 2, e),
            &self.up.weights,
            Some(&self.up.bias),
            self.up.requant(),
        )
        .map_err(core_err)?;
        let os = up.output;
        let mut out = vec![0i8; os.h * os.w * os.c];
        scratch.resize(up.scratch_bytes.max(scratch.len()), 0);
        c(transpose_conv::eval(&up, &norm, &mut out, &mut scratch))?;
        let d = |v: &[i8], q: Q| -> Vec<f32> {
            v.iter().map(|&x| q.0 * (x as i32 - q.1) as f32).collect()
        };
        let out_f = d(&out, self.up.out);
        let mut nchw = vec![0f32; out_f.len()];
        for y in 0..os.h {
            for xx in 0..os.w {
                for ch in 0..os.c {
                    nchw[(ch * os.h + y) * os.w + xx] = out_f[(y * os.w + xx) * os.c + ch];
                }
            }
        }
        Ok(vec![
            ("x", d(&x, self.patch.out)),
            ("q", d(&qkv[0], self.qkv[0].out)),
            ("k", d(&qkv[1], self.qkv[1].out)),
            ("v", d(&qkv[2], self.qkv[2].out)),
            ("attention", d(&att, self.attn_out)),
            ("proj", d(&proj, self.out_proj.out)),
            ("add", d(&sum, self.q_add)),
            ("norm", d(&norm, self.q_ln)),
            ("output", nchw),
        ])
    }
}
