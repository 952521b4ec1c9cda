//! EdgeNeXt's Split-Depth Transpose Attention block (timm `SplitTransposeBlock`, X-FF variant 2)
//! in int8, composed from core kernels, from its PyTorch export (`edgenext_sdta_block`):
//!
//! ```text
//! x [H, W, C] ─ split channels ─ depthwise 3×3 on the first part ─ concat ─► tokens t [N, C]
//! t + P (Fourier positional encoding: a constant of the plan) ─ LayerNorm ─ FC ─► Q, K, V
//! per head: q̂, k̂ = L2-normalized along tokens; A = softmax(τ_h · q̂ k̂ᵀ) [C_h × C_h]; A·v
//! FC (out projection, γ_xca folded in) + residual ─ LayerNorm ─ FC (×4) ─ GELU table ─ FC
//! (γ folded in) + x
//! ```
//!
//! Cross-covariance attention is C_h×C_h per head (here 8×8), so the 8-bit TFLite softmax is
//! enough; its input is the cosine matrix at scale 1/127 (the L2-normalized vectors are at
//! 1/127) and each head's temperature becomes that head's softmax β. This version handles the
//! exported configuration of two scales (one depthwise conv); more scales chain the same ops.

use super::{int8_params, nchw_to_nhwc, quantize_i8, range, Layer, Q};
use crate::onnx::{Error, Graph, Node};
use crate::reference;
use crate::tensor::Tensor;
use std::collections::HashMap;
use xalign_core::kernels::concat::{self, Axis, ConcatPlan};
use xalign_core::kernels::conv::{self, Conv2dParams, Conv2dPlan};
use xalign_core::kernels::elementwise::{self, AddParams, BinaryOp, BinaryPlan};
use xalign_core::kernels::fully_connected::{self, MatMulPlan, MatMulShape};
use xalign_core::kernels::l2_norm::{self, L2NormPlan};
use xalign_core::kernels::layer_norm::{self, layer_norm_params, LayerNormPlan};
use xalign_core::kernels::lut::{self, LutFunction, LutPlan};
use xalign_core::kernels::softmax::{self, SoftmaxPlan};
use xalign_core::tensor::{QuantParams, Requant};
use xalign_core::{Padding, Shape4};

fn err(m: impl Into<String>) -> Error {
    Error::Model(format!("SDTA block: {}", m.into()))
}

fn core_err(e: xalign_core::Error) -> Error {
    err(format!("core: {e}"))
}

/// Per-tensor requantization arrays of a matmul (one multiplier).
#[derive(Debug, Clone)]
struct Scalar {
    m: [i32; 1],
    s: [i32; 1],
    out: Q,
}

impl Scalar {
    fn new(real: f64, out: Q) -> Result<Self, Error> {
        let q = xalign_core::fixed::quantize_multiplier(real).map_err(core_err)?;
        Ok(Scalar {
            m: [q.multiplier],
            s: [q.shift],
            out,
        })
    }
    fn requant(&self) -> Requant<'_> {
        Requant {
            multipliers: &self.m,
            shifts: &self.s,
            output_zero_point: self.out.1,
            act_min: -128,
            act_max: 127,
        }
    }
}

/// Dequantized per-stage values, by stage name.
pub type Stages = Vec<(&'static str, Vec<f32>)>;

/// An int8 LayerNorm's parameters.
#[derive(Debug, Clone)]
struct Norm {
    g: Vec<i32>,
    b: Vec<i64>,
    k: u32,
    eps: f32,
    out: Q,
}

impl Norm {
    fn new(graph: &Graph, n: &Node, out: Q) -> Result<Self, Error> {
        let f = |i: usize| -> Result<&[f32], Error> {
            graph
                .initializers
                .get(&n.inputs[i])
                .and_then(|t| t.as_f32())
                .ok_or_else(|| err("LayerNorm parameters must be constants"))
        };
        let (gamma, beta) = (f(1)?, f(2)?);
        let (mut g, mut b) = (vec![0; gamma.len()], vec![0; gamma.len()]);
        let k = layer_norm_params(gamma, beta, out.0, &mut g, &mut b).map_err(core_err)?;
        Ok(Norm {
            g,
            b,
            k,
            eps: n.float("epsilon", 1e-5)?,
            out,
        })
    }
}

/// The whole block, quantized.
#[derive(Debug, Clone)]
pub struct SdtaInt8 {
    h: usize,
    w: usize,
    c: usize,
    heads: usize,
    split: usize,
    q_in: Q,
    dw: Layer,
    q_cat: Q,
    pos: Vec<i8>,
    q_pos: Q,
    q_t: Q,
    norm1: Norm,
    qkv: [Layer; 3],
    temperature: Vec<f32>,
    scores: Scalar,
    attn_v: Scalar,
    proj: Layer,
    q_res1: Q,
    norm2: Norm,
    fc1: Layer,
    gelu: LutPlan,
    q_gelu: Q,
    fc2: Layer,
    q_out: Q,
}

fn init<'g>(g: &'g Graph, name: &str) -> Result<&'g Tensor, Error> {
    g.initializers
        .get(name)
        .ok_or_else(|| err(format!("'{name}' is not a constant")))
}

fn f32s(t: &Tensor) -> Result<&[f32], Error> {
    t.as_f32().ok_or_else(|| err("f32 constant expected"))
}

/// The node producing `value`.
fn producer<'g>(g: &'g Graph, value: &str) -> Result<&'g Node, Error> {
    g.nodes
        .iter()
        .find(|n| n.outputs.iter().any(|o| o == value))
        .ok_or_else(|| err(format!("nothing produces '{value}'")))
}

/// `x · W + b` where the MatMul's weight is `[depth, units]`: weights as FC rows `[units, depth]`
/// scaled per unit by `gamma` (1 when absent).
fn linear(
    g: &Graph,
    add: &Node,
    gamma: Option<&[f32]>,
) -> Result<(Vec<f32>, Vec<f32>, usize), Error> {
    let mm = producer(g, &add.inputs[0])?;
    if mm.op != "MatMul" {
        return Err(err(format!("'{}' is not MatMul + Add", add.name)));
    }
    let wt = init(g, &mm.inputs[1])?;
    let [depth, units] = super::dims(wt, "a projection weight")?;
    let w = f32s(wt)?;
    let b = f32s(init(g, &add.inputs[1])?)?;
    let gm = |u: usize| gamma.map_or(1.0, |v| v[u]);
    let rows = (0..units * depth)
        .map(|i| w[(i % depth) * units + i / depth] * gm(i / depth))
        .collect();
    let bias = (0..units).map(|u| b[u] * gm(u)).collect();
    Ok((rows, bias, units))
}

impl SdtaInt8 {
    /// Quantizes the export, calibrating on `calibration` frames; `heads` as in the block.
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
        // The block is found by its structure, so it works standalone or inside a fuser:
        // entry = the Split's input, exit = the residual Add of the entry.
        let norms: Vec<&Node> = graph
            .nodes
            .iter()
            .filter(|n| n.op == "LayerNormalization")
            .collect();
        if norms.len() != 2 {
            return Err(err("expected the two LayerNorms of one SDTA block"));
        }
        let split_n = graph
            .nodes
            .iter()
            .find(|n| n.op == "Split")
            .ok_or_else(|| err("no channel split"))?;
        let entry = split_n.inputs[0].clone();
        let exit = graph
            .nodes
            .iter()
            .find(|n| n.op == "Add" && n.inputs[0] == entry)
            .ok_or_else(|| err("no residual add of the block input"))?;
        let dw_n = graph
            .nodes
            .iter()
            .find(|n| n.op == "Conv" && n.inputs[0] == split_n.outputs[0])
            .ok_or_else(|| err("no depthwise conv on the first split"))?;
        let [split, _, _, _] = super::dims(init(graph, &dw_n.inputs[1])?, "the depthwise weight")?;
        // A value over the calibration frames: computed, or a graph input.
        let values = |name: &str| -> Result<Vec<&Tensor>, Error> {
            runs.iter()
                .zip(calibration)
                .map(|(r, f)| {
                    r.get(name)
                        .or_else(|| f.iter().find(|(n, _)| n == name).map(|(_, t)| t))
                        .ok_or_else(|| err(format!("no value '{name}'")))
                })
                .collect()
        };
        let q_of = |name: &str| -> Result<Q, Error> {
            let (lo, hi) = range(&values(name)?);
            Ok(int8_params(lo, hi))
        };
        let x0 = *values(&entry)?
            .first()
            .ok_or_else(|| err("no calibration frames"))?;
        if x0.rank() != 4 {
            return Err(err("the block input must be NCHW"));
        }
        let (c, h, w) = (x0.shape[1], x0.shape[2], x0.shape[3]);
        let q_in = q_of(&entry)?;
        let cat_n = graph
            .nodes
            .iter()
            .find(|n| n.op == "Concat" && n.inputs[0] == dw_n.outputs[0])
            .ok_or_else(|| err("no concat after the depthwise conv"))?;
        let q_cat = q_of(&cat_n.outputs[0])?;
        // Depthwise conv straight into the concat's quantization (that half then copies).
        let dwt = init(graph, &dw_n.inputs[1])?; // [split, 1, 3, 3]
        let dw = Layer::new(
            f32s(dwt)?,
            f32s(init(graph, super::nth(dw_n, 2)?)?)?,
            split,
            q_in.0,
            q_cat,
        )?;
        // The positional encoding, token-major [1, N, C], is the second input of the add before
        // the first LayerNorm: a constant (folded by the exporter) or computed from constants.
        let pos_add = producer(graph, &norms[0].inputs[0])?;
        let pos_name = &pos_add.inputs[1];
        let pos_tok: Vec<f32> = match graph.initializers.get(pos_name) {
            Some(t) => f32s(t)?.to_vec(),
            None => values(pos_name)?[0]
                .as_f32()
                .ok_or_else(|| err("positional encoding"))?
                .to_vec(),
        };
        if pos_tok.len() != h * w * c {
            return Err(err("positional encoding size"));
        }
        let (plo, phi) = pos_tok
            .iter()
            .fold((0f32, 0f32), |(a, b), &v| (a.min(v), b.max(v)));
        let q_pos = int8_params(plo, phi);
        let pos = quantize_i8(&pos_tok, q_pos.0, q_pos.1);
        let (norm1_n, norm2_n) = (norms[0], norms[1]);
        let q_t = q_of(&norm1_n.inputs[0])?;
        let norm1 = Norm::new(graph, norm1_n, q_of(&norm1_n.outputs[0])?)?;
        // QKV: the MatMul + Add reading the first LayerNorm.
        let qkv_add = graph
            .nodes
            .iter()
            .find(|n| {
                n.op == "Add"
                    && producer(graph, &n.inputs[0])
                        .is_ok_and(|p| p.op == "MatMul" && p.inputs[0] == norm1_n.outputs[0])
            })
            .ok_or_else(|| err("no QKV projection"))?;
        let (wqkv, bqkv, units) = linear(graph, qkv_add, None)?;
        if units != 3 * c || c % heads != 0 {
            return Err(err("QKV must be C → 3C with C divisible by the heads"));
        }
        let mut qkv = Vec::new();
        for part in 0..3 {
            let (lo, hi) = runs
                .iter()
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), r| {
                    r[&qkv_add.outputs[0]]
                        .as_f32()
                        .unwrap_or(&[])
                        .chunks(3 * c)
                        .fold((lo, hi), |(lo, hi), row| {
                            row[part * c..(part + 1) * c]
                                .iter()
                                .fold((lo, hi), |(a, b), &v| (a.min(v), b.max(v)))
                        })
                });
            qkv.push(Layer::new(
                &wqkv[part * c * c..(part + 1) * c * c],
                &bqkv[part * c..(part + 1) * c],
                c,
                norm1.out.0,
                int8_params(lo, hi),
            )?);
        }
        let qkv: [Layer; 3] = qkv.try_into().map_err(|_| err("three projections"))?;
        // The per-head temperature: the constant input of the Mul feeding the softmax.
        let sm_n = graph
            .nodes
            .iter()
            .find(|n| n.op == "Softmax")
            .ok_or_else(|| err("no softmax"))?;
        let tmul = producer(graph, &sm_n.inputs[0])?;
        let temperature = tmul
            .inputs
            .iter()
            .find_map(|i| graph.initializers.get(i))
            .and_then(|t| t.as_f32())
            .ok_or_else(|| err("no temperature"))?
            .to_vec();
        if temperature.len() != heads || temperature.iter().any(|&t| t.is_nan() || t <= 0.0) {
            return Err(err("one positive temperature per head"));
        }
        // Scores: cosines of 1/127-scaled vectors, requantized to 1/127.
        let scores = Scalar::new(1.0 / 127.0, (1.0 / 127.0, 0))?;
        // A·V output: the attention output before the out projection.
        let av = graph
            .nodes
            .iter()
            .find(|n| n.op == "MatMul" && n.inputs[0] == sm_n.outputs[0])
            .ok_or_else(|| err("no A·V"))?;
        let q_av = q_of(&av.outputs[0])?;
        let attn_v = Scalar::new(qkv[2].out.0 as f64 / (256.0 * q_av.0 as f64), q_av)?;
        // Out projection (γ_xca folded in), first residual.
        let res1 = graph
            .nodes
            .iter()
            .find(|n| n.op == "Add" && n.inputs[0] == norm1_n.inputs[0])
            .ok_or_else(|| err("no first residual"))?;
        let gmul = producer(graph, &res1.inputs[1])?; // Mul(gamma_xca, linear_1)
        let gamma_xca = f32s(init(graph, &gmul.inputs[0])?)?.to_vec();
        let proj_add = producer(graph, &gmul.inputs[1])?;
        let (wp, bp, _) = linear(graph, proj_add, Some(&gamma_xca))?;
        let proj = Layer::new(&wp, &bp, c, q_av.0, q_of(&gmul.outputs[0])?)?;
        let q_res1 = q_of(&res1.outputs[0])?;
        let norm2 = Norm::new(graph, norm2_n, q_of(&norm2_n.outputs[0])?)?;
        // MLP: FC1 + GELU + FC2 (γ folded in).
        let fc1_add = graph
            .nodes
            .iter()
            .find(|n| {
                n.op == "Add"
                    && producer(graph, &n.inputs[0])
                        .is_ok_and(|p| p.op == "MatMul" && p.inputs[0] == norm2_n.outputs[0])
            })
            .ok_or_else(|| err("no first MLP layer"))?;
        let (w1, b1, u1) = linear(graph, fc1_add, None)?;
        let q_fc1 = q_of(&fc1_add.outputs[0])?;
        let fc1 = Layer::new(&w1, &b1, u1, norm2.out.0, q_fc1)?;
        let out_add = exit;
        let perm = producer(graph, &out_add.inputs[1])?;
        let gmul2 = producer(graph, &perm.inputs[0])?; // Mul(gamma, linear_3)
        let gamma = f32s(init(graph, &gmul2.inputs[0])?)?.to_vec();
        let fc2_add = producer(graph, &gmul2.inputs[1])?;
        let fc2_mm = producer(graph, &fc2_add.inputs[0])?;
        let q_gelu = q_of(&fc2_mm.inputs[0])?;
        let gelu = LutPlan::new(
            LutFunction::Gelu,
            QuantParams::new(q_fc1.0, q_fc1.1).map_err(core_err)?,
            QuantParams::new(q_gelu.0, q_gelu.1).map_err(core_err)?,
        )
        .map_err(core_err)?;
        let (w2, b2, _) = linear(graph, fc2_add, Some(&gamma))?;
        let fc2 = Layer::new(&w2, &b2, c, q_gelu.0, q_of(&gmul2.outputs[0])?)?;
        let q_out = q_of(&out_add.outputs[0])?;
        Ok(SdtaInt8 {
            h,
            w,
            c,
            heads,
            split,
            q_in,
            dw,
            q_cat,
            pos,
            q_pos,
            q_t,
            norm1,
            qkv,
            temperature,
            scores,
            attn_v,
            proj,
            q_res1,
            norm2,
            fc1,
            gelu,
            q_gelu,
            fc2,
            q_out,
        })
    }

    /// Runs the block in int8 on an f32 NCHW input; returns the dequantized NCHW output.
    pub fn run(&self, x: &Tensor) -> Result<Tensor, Error> {
        let mut stages = self.run_stages(x)?;
        let (_, y) = stages.pop().ok_or_else(|| err("no output"))?;
        Ok(Tensor::f32(vec![1, self.c, self.h, self.w], y))
    }

    /// [`SdtaInt8::run`] with every stage dequantized, token-major `[N, C]` (`[N, 4C]` for the
    /// MLP hidden layer) except the NCHW `output`: `tokens`, `tokens+pos`, `norm1`, `q`, `k`,
    /// `v`, `attention`, `proj`, `residual1`, `norm2`, `fc1`, `gelu`, `fc2`, `output`.
    pub fn run_stages(&self, x: &Tensor) -> Result<Stages, Error> {
        let (h, w, c) = (self.h, self.w, self.c);
        let xt = nchw_to_nhwc(x.as_f32().ok_or_else(|| err("f32 input"))?, c, h, w);
        let x8 = quantize_i8(&xt, self.q_in.0, self.q_in.1);
        Ok(self.forward_i8(&x8)?.1)
    }

    /// Input quantization (the block input, NHWC int8).
    pub fn input_quant(&self) -> Q {
        self.q_in
    }

    /// Output quantization.
    pub fn output_quant(&self) -> Q {
        self.q_out
    }

    /// `(H, W, C)` of the block input and output.
    pub fn shape(&self) -> (usize, usize, usize) {
        (self.h, self.w, self.c)
    }

    /// The block on an int8 NHWC input at [`SdtaInt8::input_quant`]: the int8 NHWC output at
    /// [`SdtaInt8::output_quant`] and the dequantized stages of [`SdtaInt8::run_stages`].
    pub fn forward_i8(&self, x8: &[i8]) -> Result<(Vec<i8>, Stages), Error> {
        let (h, w, c, n) = (self.h, self.w, self.c, self.h * self.w);
        if x8.len() != n * c {
            return Err(err("input size"));
        }
        let ok = |r: xalign_core::Result<()>| r.map_err(core_err);
        let qp = |q: Q| QuantParams::new(q.0, q.1).map_err(core_err);
        let mut scratch = vec![0u8; 1 << 20];
        // Split: depthwise 3×3 on the first `split` channels.
        let first: Vec<i8> = x8
            .chunks(c)
            .flat_map(|p| p[..self.split].to_vec())
            .collect();
        let second: Vec<i8> = x8
            .chunks(c)
            .flat_map(|p| p[self.split..].to_vec())
            .collect();
        let dp = Conv2dPlan::new(
            Conv2dParams {
                padding: Padding {
                    top: 1,
                    bottom: 1,
                    left: 1,
                    right: 1,
                },
                groups: self.split,
                ..Conv2dParams::default()
            },
            Shape4::new(1, h, w, self.split),
            self.q_in.1,
            Shape4::new(self.split, 3, 3, 1),
            &self.dw.weights,
            Some(&self.dw.bias),
            self.dw.requant(),
        )
        .map_err(core_err)?;
        let mut dwo = vec![0i8; n * self.split];
        scratch.resize(dp.scratch_bytes.max(scratch.len()), 0);
        ok(conv::eval(&dp, &first, &mut dwo, &mut scratch))?;
        let cp = ConcatPlan::new(
            Axis::C,
            &[
                (Shape4::new(1, h, w, self.split), qp(self.q_cat)?),
                (Shape4::new(1, h, w, c - self.split), qp(self.q_in)?),
            ],
            qp(self.q_cat)?,
        )
        .map_err(core_err)?;
        let mut tok = vec![0i8; n * c];
        ok(concat::eval(&cp, &[&dwo, &second], &mut tok))?;
        let shape = Shape4::new(1, h, w, c);
        let add = |a: &[i8], qa: Q, b: &[i8], qb: Q, qo: Q| -> Result<Vec<i8>, Error> {
            let p = AddParams::from_scales(qa.0, qa.1, qb.0, qb.1, qo.0, qo.1).map_err(core_err)?;
            let plan =
                BinaryPlan::new(BinaryOp::Add(p), shape, shape, -128, 127).map_err(core_err)?;
            let mut o = vec![0i8; a.len()];
            elementwise::eval(&plan, a, b, &mut o).map_err(core_err)?;
            Ok(o)
        };
        let t = add(&tok, self.q_cat, &self.pos, self.q_pos, self.q_t)?;
        let norm = |v: &[i8], qin: Q, nm: &Norm| -> Result<Vec<i8>, Error> {
            let p = LayerNormPlan::new(n, c, qp(qin)?, nm.eps, &nm.g, &nm.b, nm.k, nm.out.1)
                .map_err(core_err)?;
            let mut o = vec![0i8; v.len()];
            layer_norm::eval(&p, v, &mut o).map_err(core_err)?;
            Ok(o)
        };
        let t1 = norm(&t, self.q_t, &self.norm1)?;
        let mut fc = |v: &[i8], zin: i32, l: &Layer, depth: usize| -> Result<Vec<i8>, Error> {
            let units = l.bias.len();
            let p = MatMulPlan::fully_connected(
                n,
                depth,
                units,
                zin,
                &l.weights,
                0,
                Some(&l.bias),
                l.requant(),
            )
            .map_err(core_err)?;
            scratch.resize(p.scratch_bytes.max(scratch.len()), 0);
            let mut o = vec![0i8; n * units];
            fully_connected::eval(&p, v, &mut o, &mut scratch).map_err(core_err)?;
            Ok(o)
        };
        let q = fc(&t1, self.norm1.out.1, &self.qkv[0], c)?;
        let k = fc(&t1, self.norm1.out.1, &self.qkv[1], c)?;
        let v = fc(&t1, self.norm1.out.1, &self.qkv[2], c)?;
        // L2-normalize q and k per channel along the tokens.
        let l2 = |x: &[i8], zp: i32| -> Result<Vec<i8>, Error> {
            let p = L2NormPlan::new(1, n, c, zp).map_err(core_err)?;
            let mut o = vec![0i8; x.len()];
            l2_norm::eval(&p, x, &mut o).map_err(core_err)?;
            Ok(o)
        };
        let (qh, kh) = (l2(&q, self.qkv[0].out.1)?, l2(&k, self.qkv[1].out.1)?);
        let ch = c / self.heads;
        let mut av = vec![0i8; n * c];
        let mut scratch2 = vec![0u8; 1 << 16];
        for head in 0..self.heads {
            // Channel-major [C_h, N] views of this head's q̂, k̂ and token-major [N, C_h] of v.
            let cm = |x: &[i8]| -> Vec<i8> {
                (0..ch)
                    .flat_map(|i| (0..n).map(move |t| (i, t)))
                    .map(|(i, t)| x[t * c + head * ch + i])
                    .collect()
            };
            let (qc, kc) = (cm(&qh), cm(&kh));
            let vt: Vec<i8> = (0..n)
                .flat_map(|t| v[t * c + head * ch..t * c + (head + 1) * ch].to_vec())
                .collect();
            let sp = MatMulPlan::matmul(
                MatMulShape {
                    batches: 1,
                    rows: ch,
                    depth: n,
                    units: ch,
                },
                0,
                0,
                None,
                self.scores.requant(),
            )
            .map_err(core_err)?;
            let mut s = vec![0i8; ch * ch];
            scratch2.resize(sp.scratch_bytes.max(scratch2.len()), 0);
            ok(fully_connected::eval_matmul(
                &sp,
                &qc,
                &kc,
                &mut s,
                &mut scratch2,
            ))?;
            let smp =
                SoftmaxPlan::new(ch, ch, 1.0 / 127.0, self.temperature[head]).map_err(core_err)?;
            let mut p = vec![0i8; ch * ch];
            ok(softmax::eval(&smp, &s, &mut p))?;
            // (A·V)[i, t] = Σ_j (p[i, j] + 128)/256 · v[t, j]: rows i, depth j, units t.
            let ap = MatMulPlan::matmul(
                MatMulShape {
                    batches: 1,
                    rows: ch,
                    depth: ch,
                    units: n,
                },
                -128,
                self.qkv[2].out.1,
                None,
                self.attn_v.requant(),
            )
            .map_err(core_err)?;
            let mut o = vec![0i8; ch * n];
            scratch2.resize(ap.scratch_bytes.max(scratch2.len()), 0);
            ok(fully_connected::eval_matmul(
                &ap,
                &p,
                &vt,
                &mut o,
                &mut scratch2,
            ))?;
            for i in 0..ch {
                for t in 0..n {
                    av[t * c + head * ch + i] = o[i * n + t];
                }
            }
        }
        let pr = fc(&av, self.attn_v.out.1, &self.proj, c)?;
        let r1 = add(&t, self.q_t, &pr, self.proj.out, self.q_res1)?;
        let t2 = norm(&r1, self.q_res1, &self.norm2)?;
        let f1 = fc(&t2, self.norm2.out.1, &self.fc1, c)?;
        let mut g = vec![0i8; f1.len()];
        ok(lut::eval(&self.gelu, &f1, &mut g))?;
        let f2 = fc(&g, self.q_gelu.1, &self.fc2, self.fc1.bias.len())?;
        let out = add(x8, self.q_in, &f2, self.fc2.out, self.q_out)?;
        let mut y = vec![0f32; out.len()];
        for p in 0..n {
            for ch_i in 0..c {
                y[ch_i * n + p] = self.q_out.0 * (out[p * c + ch_i] as i32 - self.q_out.1) as f32;
            }
        }
        let d = |v: &[i8], q: Q| -> Vec<f32> {
            v.iter().map(|&e| q.0 * (e as i32 - q.1) as f32).collect()
        };
        let stages = vec![
            ("tokens", d(&tok, self.q_cat)),
            ("tokens+pos", d(&t, self.q_t)),
            ("norm1", d(&t1, self.norm1.out)),
            ("q", d(&q, self.qkv[0].out)),
            ("k", d(&k, self.qkv[1].out)),
            ("v", d(&v, self.qkv[2].out)),
            ("attention", d(&av, self.attn_v.out)),
            ("proj", d(&pr, self.proj.out)),
            ("residual1", d(&r1, self.q_res1)),
            ("norm2", d(&t2, self.norm2.out)),
            ("fc1", d(&f1, self.fc1.out)),
            ("gelu", d(&g, self.q_gelu)),
            ("fc2", d(&f2, self.fc2.out)),
            ("output", y),
        ];
        Ok((out, stages))
    }
}
