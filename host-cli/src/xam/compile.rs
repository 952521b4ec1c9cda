//! `xalign compile` for a single ONNX file: fold constants and BatchNormalization, calibrate
//! every value's range on the f32 reference engine, map ONNX nodes onto core ops (fusing a
//! Relu / Clip(0, ·) into the conv or FC before it), quantize weights per output channel,
//! plan memory, write `.xam`.
//!
//! Layout: 4-D values are NHWC int8 in the model (ONNX's NCHW is transposed at the edges by
//! [`run_f32`]); 2-D values stay `[rows, features]`. Activations are per-tensor asymmetric int8
//! covering the calibrated `[min, max]` widened to include 0 (`int8::int8_params`); pools and
//! resizes keep their input's quantization (TFLite's rule); softmax writes 1/256, −128.
//!
//! Supported ONNX ops (anything else is an error naming the node; the table is in docs/onnx.md,
//! "int8"): Conv, Gemm / MatMul with a constant right-hand side, ConvTranspose (group 1),
//! LayerNormalization (last axis), GridSample (a constant grid, zero padding), any pointwise
//! chain of one activation (GELU, SiLU, hard-swish, Sub/Div/Mul/Add with scalar constants…: one
//! table each, `compile/pointwise.rs`), per-channel constant Mul / Add / Sub / Div as depthwise
//! 1×1 convs (`compile/affine.rs`), Slice and Split (`compile/slice.rs`), `F.normalize` and
//! LpNormalization (`compile/l2norm.rs`), Add, Mul, MaxPool,
//! AveragePool,
//! GlobalAveragePool, ReduceMean over H and W, Resize, Concat, Softmax (last axis), Flatten / Reshape
//! of an N×C×1×1 map to N×C, Identity; chains of Reshape / Transpose / Squeeze / Unsqueeze /
//! Flatten / Gather that are views of the NHWC layout (e.g. a patch grid read as tokens: no
//! bytes move, tokens of a 4-D map stay 4-D); and multi-head attention,
//! `MatMul(Softmax(MatMul(Q·a, Kᵀ·b)), V)` with Q, K, V head blocks of constant projections
//! however the exporter splits them, onto the core's attention op with Q, K, V as separate
//! int8 projections ([`super::views`]).
//!
//! A map permuted channels-last (`[N, H, W, C]`, timm's `LayerNorm2d`, ConvNeXt blocks) keeps its
//! NHWC tensor: ops over its last axis (LayerNormalization, MatMul, pointwise, per-channel
//! constants) read its channels; any op that would take its axes as NCHW is refused.

mod affine;
mod deform;
mod l2norm;
mod pointwise;
mod slice;
mod xca;

use super::builder::{ModelSpec, NodeSpec, QuantSpec, TensorSpec};
use crate::int8::{int8_params, quantize_bias, quantize_weights};
use crate::onnx::{passes, Error, Graph, Node};
use crate::reference;
use crate::tensor::{Data, Tensor};
use std::collections::HashMap;
use xalign_core::fixed::quantize_multiplier;
use xalign_core::kernels::conv::{Conv2dParams, Conv2dPlan};
use xalign_core::kernels::fully_connected::MatMulPlan;
use xalign_core::model::{DType, Op};
use xalign_core::tensor::{QuantParams, Requant};
use xalign_core::{Padding, Shape4};

/// A compiled model and what the compiler learned.
#[derive(Debug, Clone)]
pub struct Compiled {
    /// The `.xam` bytes.
    pub bytes: Vec<u8>,
    /// The model before writing.
    pub spec: ModelSpec,
    /// The memory plan.
    pub plan: super::planner::Plan,
    /// Calibrated `[min, max]` per ONNX value.
    pub ranges: HashMap<String, (f32, f32)>,
    /// Per graph output: `Some(ONNX shape)` where its ONNX row-major order is the model's bytes
    /// (a channels-last `[N, H, W, C]` value, or tokens `[.., H·W, C]` of a 4-D map), so reading
    /// it back must reshape, not transpose ([`run_f32_layouts`]); `None` for the usual NCHW ↔
    /// NHWC rule.
    pub output_shapes: Vec<Option<Vec<usize>>>,
}

fn err(node: &Node, detail: impl Into<String>) -> Error {
    node.op_error(detail)
}

/// A pattern the int8 lowering does not cover (reported as UNSUPPORTED, not as a failure).
fn unsupported(node: &Node, detail: impl Into<String>) -> Error {
    node.unsupported_attr("int8 lowering", detail)
}

/// How activation ranges are taken from the calibration values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RangeRule {
    /// The smallest and largest value seen.
    MinMax,
    /// Per sample, the `p`-th and `(100 − p)`-th percentiles of the values (e.g. 99.99); the
    /// range is the widest over the samples. Rare outliers saturate instead of costing every
    /// other value its resolution (LSS sums and attention logits are long-tailed).
    Percentile(f64),
    /// Per sample, the range whose int8 quantization of the sample's values has the least mean
    /// squared error (the MSE rule of TensorRT and ONNX Runtime's calibrators), scored on a
    /// [`MSE_BINS`]-bin histogram: from the min/max range, each end in turn takes the best of
    /// [`MSE_STEPS`] shrinking factors 1, 0.99, … with the other end fixed, twice over; the range
    /// is the widest over the samples.
    Mse,
}

/// Candidate ranges of [`RangeRule::Mse`].
pub const MSE_STEPS: usize = 100;
/// Histogram bins of [`RangeRule::Mse`] (eight per int8 step at the full range).
pub const MSE_BINS: usize = 2048;

/// The MSE rule on finite values `v` whose min/max is `(lo, hi)`.
fn mse_range(v: &[f32], lo: f32, hi: f32) -> (f32, f32) {
    let (lo, hi) = (lo.min(0.0), hi.max(0.0));
    if hi <= lo {
        return (lo, hi);
    }
    let width = (hi - lo) as f64 / MSE_BINS as f64;
    let mut hist = vec![0u64; MSE_BINS];
    for &x in v {
        let b = (((x - lo) as f64 / width) as usize).min(MSE_BINS - 1);
        hist[b] += 1;
    }
    let bins: Vec<(f64, f64)> = hist
        .iter()
        .enumerate()
        .filter(|(_, &n)| n > 0)
        .map(|(b, &n)| (lo as f64 + (b as f64 + 0.5) * width, n as f64))
        .collect();
    // Squared error of the int8 round trip of every bin centre under the range's parameters.
    let error = |clo: f32, chi: f32| -> f64 {
        let (s, z) = int8_params(clo, chi);
        let (s, z) = (s as f64, z as f64);
        bins.iter()
            .map(|&(c, n)| {
                let q = ((c / s).round() + z).clamp(-128.0, 127.0);
                (c - s * (q - z)).powi(2) * n
            })
            .sum()
    };
    let (mut best_lo, mut best_hi) = (lo, hi);
    let mut best = error(lo, hi);
    for _ in 0..2 {
        for end in [1, 0] {
            for k in 1..MSE_STEPS {
                let a = 1.0 - k as f32 / MSE_STEPS as f32;
                let (clo, chi) = if end == 1 {
                    (best_lo, hi * a)
                } else {
                    (lo * a, best_hi)
                };
                let e = error(clo, chi);
                // Ties keep the wider range.
                if e < best {
                    (best, best_lo, best_hi) = (e, clo, chi);
                }
            }
        }
    }
    (best_lo, best_hi)
}

/// Calibrated ranges of every value over `samples` (each one set of graph inputs), by min/max.
pub fn calibrate(
    graph: &Graph,
    samples: &[Vec<(String, Tensor)>],
    progress: impl FnMut(usize),
) -> Result<HashMap<String, (f32, f32)>, Error> {
    calibrate_with(graph, samples, RangeRule::MinMax, progress)
}

/// The `(lo, hi)` of `v` under `rule` (finite values only; `None` if there are none).
pub fn value_range(v: &[f32], rule: RangeRule) -> Option<(f32, f32)> {
    let mut finite: Vec<f32> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if finite.is_empty() {
        return None;
    }
    match rule {
        RangeRule::MinMax => Some(
            finite
                .iter()
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &x| {
                    (a.min(x), b.max(x))
                }),
        ),
        RangeRule::Mse => {
            let (lo, hi) = finite
                .iter()
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &x| {
                    (a.min(x), b.max(x))
                });
            Some(mse_range(&finite, lo, hi))
        }
        RangeRule::Percentile(p) => {
            let n = finite.len();
            let q = |frac: f64| ((n - 1) as f64 * frac).round() as usize;
            let (lo_k, hi_k) = (q(1.0 - p / 100.0), q(p / 100.0));
            let (_, lo, _) = finite.select_nth_unstable_by(lo_k, f32::total_cmp);
            let lo = *lo;
            let (_, hi, _) = finite.select_nth_unstable_by(hi_k, f32::total_cmp);
            Some((lo, *hi))
        }
    }
}

/// Calibrated ranges under `rule`.
pub fn calibrate_with(
    graph: &Graph,
    samples: &[Vec<(String, Tensor)>],
    rule: RangeRule,
    mut progress: impl FnMut(usize),
) -> Result<HashMap<String, (f32, f32)>, Error> {
    let mut ranges: HashMap<String, (f32, f32)> = HashMap::new();
    for (k, s) in samples.iter().enumerate() {
        let values = reference::run_all(graph, s)?;
        add_ranges(&mut ranges, values, s, rule);
        progress(k + 1);
    }
    Ok(ranges)
}

/// Widens `ranges` by one sample's computed `values` and its graph inputs `sample`, under
/// `rule` (f32 values only).
pub fn add_ranges(
    ranges: &mut HashMap<String, (f32, f32)>,
    mut values: HashMap<String, Tensor>,
    sample: &[(String, Tensor)],
    rule: RangeRule,
) {
    for (name, t) in sample {
        values.insert(name.clone(), t.clone());
    }
    for (name, t) in values {
        if let Some((lo, hi)) = t.as_f32().and_then(|v| value_range(v, rule)) {
            let e = ranges
                .entry(name)
                .or_insert((f32::INFINITY, f32::NEG_INFINITY));
            e.0 = e.0.min(lo);
            e.1 = e.1.max(hi);
        }
    }
}

struct Ctx<'g> {
    graph: &'g Graph,
    shapes: HashMap<String, passes::ValueShape>,
    ranges: HashMap<String, (f32, f32)>,
    spec: ModelSpec,
    ids: HashMap<String, usize>,
    uses: HashMap<String, usize>,
    /// Values computed by layout ops, and where their elements come from.
    origins: HashMap<String, super::views::Origin>,
    /// Attention patterns lowered onto the core's attention op.
    attention: Vec<super::views::AttentionMatch>,
    /// Attention output value → its int8 tensor (token-major).
    attention_out: HashMap<String, (usize, usize)>,
    /// Leading model dims for the outputs of the node being lowered, when its input is a 4-D
    /// map seen as tokens (`[1, H, W, ·]` for ONNX `[.., H·W, ·]`).
    like: Option<Vec<usize>>,
    /// The Q, K, V tensors made for attention `m`: `(m, 0 | 1 | 2)` → tensor.
    part_ids: HashMap<(usize, usize), usize>,
    /// Values whose tensor is a 4-D map while ONNX sees `[.., tokens, C]`.
    token_views: std::cell::RefCell<std::collections::HashSet<String>>,
    /// Rank-4 ONNX values laid out `[N, H, W, C]` (a map permuted channels-last, as timm's
    /// `LayerNorm2d` and ConvNeXt blocks do): their row-major order is the model's NHWC, so the
    /// model tensor has their ONNX dims and ops over their last axis work on the channels.
    channel_last: std::cell::RefCell<std::collections::HashSet<String>>,
}

impl Ctx<'_> {
    fn shape(&self, name: &str) -> Option<&[usize]> {
        self.shapes.get(name).map(|s| s.shape.as_slice())
    }

    fn quant(&self, name: &str) -> (f32, i32) {
        let (lo, hi) = self.ranges.get(name).copied().unwrap_or((0.0, 0.0));
        let (lo, hi) = if lo > hi { (0.0, 0.0) } else { (lo, hi) };
        int8_params(lo, hi)
    }

    /// The model dims of an ONNX value: NCHW → NHWC for rank 4.
    fn dims(&self, name: &str) -> Option<Vec<usize>> {
        let s = self.shape(name)?;
        if self.channel_last.borrow().contains(name) {
            return Some(s.to_vec());
        }
        if let (Some(like), true) = (&self.like, s.len() != 4 && !s.is_empty()) {
            let lead: usize = s[..s.len() - 1].iter().product();
            if lead == like.iter().product::<usize>() {
                let mut d = like.clone();
                d.push(s[s.len() - 1]);
                self.token_views.borrow_mut().insert(name.to_string());
                return Some(d);
            }
        }
        Some(if s.len() == 4 {
            vec![s[0], s[2], s[3], s[1]]
        } else {
            s.to_vec()
        })
    }

    fn arena(&mut self, name: &str, q: (f32, i32)) -> Result<usize, String> {
        let dims = self
            .dims(name)
            .ok_or_else(|| format!("value '{name}' has no static shape"))?;
        if dims.is_empty() || dims.len() > 4 {
            return Err(format!("value '{name}' has rank {}", dims.len()));
        }
        let id = self.spec.add(TensorSpec {
            name: name.to_string(),
            dtype: DType::I8,
            dims,
            quant: QuantSpec::PerTensor(q.0, q.1),
            data: None,
        });
        self.ids.insert(name.to_string(), id);
        Ok(id)
    }

    fn constant(
        &mut self,
        name: &str,
        dtype: DType,
        dims: Vec<usize>,
        data: Vec<u8>,
        quant: QuantSpec,
    ) -> usize {
        self.spec.add(TensorSpec {
            name: name.to_string(),
            dtype,
            dims,
            quant,
            data: Some(data),
        })
    }

    /// A layer's int8 weights (symmetric per output channel, `scales`), int32 bias and
    /// per-channel requantization as the four constants conv2d, fully_connected and
    /// deform_conv2d read, named `{name}/weights`, `/bias`, `/multipliers`, `/shifts`.
    #[allow(clippy::too_many_arguments)]
    fn layer_constants(
        &mut self,
        name: &str,
        dims: Vec<usize>,
        weights: &[i8],
        scales: Vec<f32>,
        bias: &[i32],
        multipliers: &[i32],
        shifts: &[i32],
    ) -> [usize; 4] {
        let rows = bias.len();
        let w = self.constant(
            &format!("{name}/weights"),
            DType::I8,
            dims,
            weights.iter().map(|&v| v as u8).collect(),
            QuantSpec::PerChannel { axis: 0, scales },
        );
        let mut words = |what: &str, v: &[i32]| {
            self.constant(
                &format!("{name}/{what}"),
                DType::I32,
                vec![rows],
                le_bytes_i32(v),
                QuantSpec::None,
            )
        };
        [
            w,
            words("bias", bias),
            words("multipliers", multipliers),
            words("shifts", shifts),
        ]
    }

    fn input(&mut self, node: &Node, k: usize) -> Result<usize, Error> {
        let name = node
            .inputs
            .get(k)
            .ok_or_else(|| err(node, "missing input"))?
            .clone();
        if let Some(&id) = self.ids.get(&name) {
            return Ok(id);
        }
        // A value made by layout ops: the tensor it is a view of, if it is one.
        if let Some(o) = self.origins.get(&name) {
            let (vs, ss) = (
                self.shape(&name).map(|s| s.to_vec()),
                self.shape(&o.source).map(|s| s.to_vec()),
            );
            if let Some(&(id, m)) = self.attention_out.get(&o.source) {
                if super::views::is_token_major(o, &self.attention[m]) {
                    if self.spec.tensors[id].dims.len() == 4 {
                        self.token_views.borrow_mut().insert(name.clone());
                    }
                    self.ids.insert(name, id);
                    return Ok(id);
                }
            } else if let (Some(&id), Some(vs), Some(ss)) = (self.ids.get(&o.source), vs, ss) {
                // The source's model order: NHWC of an NCHW map, or its own row-major order if
                // it is channels-last already.
                let source_last = self.channel_last.borrow().contains(&o.source);
                let source_order = if source_last {
                    (0..ss.iter().product()).collect()
                } else {
                    super::views::model_order(&ss)
                };
                // A map permuted channels-last: its row-major order is the source's NHWC and its
                // dims are the model tensor's. Tried first: where both readings hold (a
                // `[N, C, 1, 1]` map permuted to `[N, 1, 1, C]`) the ONNX value has its
                // channels last.
                let identity: Vec<usize> = (0..vs.iter().product()).collect();
                if vs.len() == 4
                    && !source_last
                    && self.spec.tensors[id].dims == vs
                    && vs[3] > 1
                    && super::views::is_view_of(o, &identity, &source_order)
                {
                    self.channel_last.borrow_mut().insert(name.clone());
                    self.ids.insert(name, id);
                    return Ok(id);
                }
                if super::views::is_view_of(o, &super::views::model_order(&vs), &source_order) {
                    if self.spec.tensors[id].dims.len() == 4 && vs.len() != 4 {
                        self.token_views.borrow_mut().insert(name.clone());
                    }
                    self.ids.insert(name, id);
                    return Ok(id);
                }
            }
            return Err(unsupported(
                node,
                format!("input '{name}' rearranges '{}' in a way the int8 model does not keep (only views of the NHWC layout and attention heads)", o.source),
            ));
        }
        Err(unsupported(
            node,
            format!(
                "input '{name}' is not an int8 activation (constant operands are not supported)"
            ),
        ))
    }

    /// `to` is laid out as `from` (a fused op's output replacing its producer's).
    fn inherit_channel_last(&self, from: &str, to: &str) {
        if self.channel_last.borrow().contains(from) {
            self.channel_last.borrow_mut().insert(to.to_string());
        }
    }

    fn tensor_quant(&self, id: usize) -> (f32, i32) {
        match self.spec.tensors[id].quant {
            QuantSpec::PerTensor(s, z) => (s, z),
            _ => (1.0, 0),
        }
    }

    /// The consumer of `value` if it is a single Relu / Clip(0, hi) node: (its index, output,
    /// clamp in real units).
    /// The one node after `from` that reads `value`, if `value` has exactly one reader and is
    /// not a graph output (the condition for fusing that reader into the producer).
    fn single_consumer(&self, value: &str, from: usize) -> Option<(usize, &Node)> {
        if self.uses.get(value) != Some(&1) || self.graph.outputs.iter().any(|o| o.name == value) {
            return None;
        }
        self.graph
            .nodes
            .iter()
            .enumerate()
            .skip(from + 1)
            .find(|(_, n)| n.inputs.iter().any(|x| x == value))
    }

    fn fused_activation(&self, value: &str, from: usize) -> Option<(usize, String, f32, f32)> {
        let (i, n) = self.single_consumer(value, from)?;
        match n.op.as_str() {
            "Relu" => Some((i, n.outputs[0].clone(), 0.0, f32::INFINITY)),
            "Clip" => {
                let lo = self.const_scalar(n.inputs.get(1)?)?;
                let hi = n
                    .inputs
                    .get(2)
                    .and_then(|h| self.const_scalar(h))
                    .unwrap_or(f32::INFINITY);
                (lo == 0.0).then(|| (i, n.outputs[0].clone(), lo, hi))
            }
            _ => None,
        }
    }

    /// The consumer of `value` if it is a single Add of a constant vector: (its index, output,
    /// the vector).
    fn fused_bias(&self, value: &str, from: usize) -> Option<(usize, String, Vec<f32>)> {
        let (i, n) = self.single_consumer(value, from)?;
        if n.op != "Add" || n.inputs.len() != 2 {
            return None;
        }
        let other = if n.inputs[0] == value {
            &n.inputs[1]
        } else {
            &n.inputs[0]
        };
        let t = self
            .graph
            .initializers
            .get(other)
            .or_else(|| self.shapes.get(other)?.constant.as_ref())?;
        (t.shape.len() == 1).then(|| {
            (
                i,
                n.outputs[0].clone(),
                t.data.to_f64().into_iter().map(|v| v as f32).collect(),
            )
        })
    }

    /// The compile-time value of `name`: an initializer or a value constant folding computed.
    fn constant_tensor(&self, name: &str) -> Option<&Tensor> {
        self.graph
            .initializers
            .get(name)
            .or_else(|| self.shapes.get(name)?.constant.as_ref())
    }

    fn const_scalar(&self, name: &str) -> Option<f32> {
        let t = self
            .graph
            .initializers
            .get(name)
            .or_else(|| self.shapes.get(name)?.constant.as_ref())?;
        t.data.to_f64().first().map(|&v| v as f32)
    }

    fn initializer(&self, node: &Node, k: usize) -> Result<Vec<f32>, Error> {
        let name = node
            .inputs
            .get(k)
            .ok_or_else(|| err(node, "missing input"))?;
        let t = self
            .graph
            .initializers
            .get(name)
            .or_else(|| self.shapes.get(name).and_then(|s| s.constant.as_ref()))
            .ok_or_else(|| err(node, format!("'{name}' must be a constant")))?;
        Ok(t.data.to_f64().into_iter().map(|v| v as f32).collect())
    }
}

fn le_bytes_i32(v: &[i32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Why a compile failed: typed, up to the CLI.
#[derive(Debug, Clone, PartialEq)]
pub enum CompileError {
    /// A node the int8 lowering (or the f32 engine it calibrates on) has no rule for: the ONNX
    /// error naming the node, the op and the reason ([`Error::UnsupportedOp`],
    /// [`Error::UnsupportedAttribute`], an unsupported opset or tensor form).
    Unsupported(Error),
    /// A graph the ONNX side rejects: import, validation, shape inference, a calibration run.
    Onnx(Error),
    /// No calibration sample was given.
    NoCalibration,
    /// The written model is one the core refuses (a quantization it cannot represent).
    Model(xalign_core::model::ModelError),
    /// Anything else (a manifest, a frame, a sensor stage), described.
    Failed(String),
}

impl CompileError {
    /// Whether the graph needs a rule the compiler does not have (UNSUPPORTED in
    /// `onnx-test --int8`), rather than being wrong.
    pub fn is_unsupported(&self) -> bool {
        matches!(self, CompileError::Unsupported(_))
    }
}

impl std::fmt::Display for CompileError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CompileError::Unsupported(e) | CompileError::Onnx(e) => write!(f, "{e}"),
            CompileError::NoCalibration => {
                f.write_str("compile needs at least one calibration sample")
            }
            CompileError::Model(e) => write!(f, "the compiled model does not parse: {e}"),
            CompileError::Failed(s) => f.write_str(s),
        }
    }
}

impl std::error::Error for CompileError {}

impl From<String> for CompileError {
    fn from(s: String) -> Self {
        CompileError::Failed(s)
    }
}

impl From<Error> for CompileError {
    fn from(e: Error) -> Self {
        if e.is_unsupported() {
            CompileError::Unsupported(e)
        } else {
            CompileError::Onnx(e)
        }
    }
}

/// Compiles `graph` (already loaded) with calibration `samples`.
pub fn compile(graph: &Graph, samples: &[Vec<(String, Tensor)>]) -> Result<Compiled, CompileError> {
    compile_with_progress(graph, samples, |_| {})
}

/// [`compile`] with a progress callback (samples calibrated so far).
pub fn compile_with_progress(
    graph: &Graph,
    samples: &[Vec<(String, Tensor)>],
    progress: impl FnMut(usize),
) -> Result<Compiled, CompileError> {
    compile_with(graph, samples, RangeRule::MinMax, progress)
}

/// [`compile`] with a range rule and a progress callback.
pub fn compile_with(
    graph: &Graph,
    samples: &[Vec<(String, Tensor)>],
    rule: RangeRule,
    progress: impl FnMut(usize),
) -> Result<Compiled, CompileError> {
    if samples.is_empty() {
        return Err(CompileError::NoCalibration);
    }
    let prepared = prepare(graph, &samples[0])?;
    let ranges = calibrate_with(&prepared.graph, samples, rule, progress)?;
    let (mut spec, lowered) = lower_into(ModelSpec::default(), &prepared, ranges, &HashMap::new())?;
    spec.outputs = lowered.outputs;
    let (bytes, plan) = spec.write()?;
    check_written(&bytes)?;
    Ok(Compiled {
        bytes,
        spec,
        plan,
        ranges: lowered.ranges,
        output_shapes: lowered.output_shapes,
    })
}

/// The written model must be one the core reads: a quantization the core refuses (a scale that
/// overflowed on a hostile graph's huge values, say) is a compile error, never a file that
/// fails on the target.
pub fn check_written(bytes: &[u8]) -> Result<(), CompileError> {
    let owned = super::builder::AlignedBytes::new(bytes);
    xalign_core::model::Model::parse(owned.as_slice())
        .map(|_| ())
        .map_err(CompileError::Model)
}

/// A graph ready to lower: constants and BatchNormalization folded, shapes inferred for the
/// input shapes of one sample.
#[derive(Debug, Clone)]
pub struct Prepared {
    pub graph: Graph,
    pub shapes: HashMap<String, passes::ValueShape>,
}

/// Folds and infers shapes for inputs shaped like `sample`.
pub fn prepare(graph: &Graph, sample: &[(String, Tensor)]) -> Result<Prepared, CompileError> {
    let mut g = graph.clone();
    let input_shapes: HashMap<String, Vec<usize>> = sample
        .iter()
        .map(|(n, t)| (n.clone(), t.shape.clone()))
        .collect();
    passes::fold_constants(&mut g, &input_shapes)?;
    passes::fold_batch_norm(&mut g);
    let shapes = passes::infer_shapes(&g, &input_shapes)?;
    Ok(Prepared { graph: g, shapes })
}

/// What [`lower_into`] produced.
#[derive(Debug, Clone)]
pub struct Lowered {
    /// Tensor id of every ONNX value that became an arena tensor.
    pub ids: HashMap<String, usize>,
    /// The graph outputs' tensor ids, in order.
    pub outputs: Vec<usize>,
    /// The ranges the lowering used.
    pub ranges: HashMap<String, (f32, f32)>,
    /// Per graph output: its ONNX shape where its row-major order is the model's bytes.
    pub output_shapes: Vec<Option<Vec<usize>>>,
}

/// Lowers a prepared graph into `spec` with calibrated `ranges`. A graph input named in `bound`
/// reads that existing tensor (whose quantization it keeps: the producer's, e.g. voxel pooling);
/// every other graph input becomes a new model input.
pub fn lower_into(
    spec: ModelSpec,
    prepared: &Prepared,
    ranges: HashMap<String, (f32, f32)>,
    bound: &HashMap<String, usize>,
) -> Result<(ModelSpec, Lowered), CompileError> {
    let g = &prepared.graph;
    let mut ranges = ranges;
    share_concat_ranges(g, &mut ranges);
    let uses = g
        .use_counts()
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
    let origins = super::views::origins(g, &prepared.shapes);
    let attention = super::views::attention_matches(g, &prepared.shapes, &origins);
    let mut cx = Ctx {
        graph: g,
        shapes: prepared.shapes.clone(),
        ranges,
        spec,
        ids: HashMap::new(),
        uses,
        origins,
        attention,
        attention_out: HashMap::new(),
        like: None,
        part_ids: HashMap::new(),
        token_views: Default::default(),
        channel_last: Default::default(),
    };
    for v in &g.inputs {
        if let Some(&id) = bound.get(&v.name) {
            cx.ids.insert(v.name.clone(), id);
            continue;
        }
        let q = cx.quant(&v.name);
        let id = cx.arena(&v.name, q)?;
        cx.spec.inputs.push(id);
    }
    let mut skip = vec![false; g.nodes.len()];
    for m in &cx.attention {
        for &n in m.scalings.iter().chain([&m.scores, &m.softmax]) {
            skip[n] = true;
        }
    }
    let normalize = l2norm::find(&cx);
    for m in &normalize {
        for &n in &m.parts {
            skip[n] = true;
        }
    }
    let xcas = xca::find(&cx, &normalize);
    for m in &xcas {
        for &n in &m.parts_nodes {
            skip[n] = true;
        }
    }
    let deforms = deform::find(&cx);
    for m in &deforms {
        for &n in &m.parts {
            skip[n] = true;
        }
    }
    for (i, node) in g.nodes.iter().enumerate() {
        if skip[i] {
            continue;
        }
        // Layout ops are resolved where their values are read (`Ctx::input`), except the
        // N×C×1×1 flatten, which has its own lowering.
        if super::views::LAYOUT_OPS.contains(&node.op.as_str())
            && node.op != "Identity"
            && !is_flatten_nc11(&cx, node)
        {
            continue;
        }
        // Tokens of a 4-D map stay 4-D: outputs of ops on them take the map's leading dims.
        cx.like = None;
        for k in 0..node.inputs.len() {
            let Ok(id) = cx.input(node, k) else { continue };
            if cx.token_views.borrow().contains(&node.inputs[k]) {
                cx.like = Some(cx.spec.tensors[id].dims[..3].to_vec());
                break;
            }
        }
        channel_last_outputs(&mut cx, node)?;
        if let Some(m) = normalize.iter().find(|m| m.div == i) {
            l2norm::lower_normalize(&mut cx, node, m)?;
            continue;
        }
        if let Some(m) = cx.attention.iter().position(|m| m.pv == i) {
            lower_attention(&mut cx, m, node)?;
            continue;
        }
        if let Some(m) = xcas.iter().find(|m| m.pv == i) {
            xca::lower(&mut cx, node, m, &mut skip)?;
            continue;
        }
        if let Some(m) = deforms.iter().find(|m| m.node == i) {
            deform::lower(&mut cx, i, node, m, &mut skip)?;
            continue;
        }
        if let Some(parts) = attention_parts(&cx, i, node) {
            for (m, which) in parts {
                let block = attention_block(&cx, m, which);
                lower_linear_part(&mut cx, i, node, &mut skip, Some(block))?;
            }
            // The whole projection too, if anything besides the attention reads it.
            if !only_read_by_attention(&cx, &node.outputs[0]) {
                lower(&mut cx, i, node, &mut skip)?;
            }
            continue;
        }
        lower(&mut cx, i, node, &mut skip)?;
    }
    cx.like = None;
    let mut outputs = Vec::new();
    for o in &g.outputs {
        let probe = Node {
            name: format!("graph output {}", o.name),
            op: "Output".into(),
            domain: String::new(),
            inputs: vec![o.name.clone()],
            outputs: vec![],
            attrs: vec![],
        };
        let id = cx
            .input(&probe, 0)
            .map_err(|e| format!("graph output '{}' was not produced: {e}", o.name))?;
        outputs.push(id);
    }
    let output_shapes = g
        .outputs
        .iter()
        .map(|o| {
            let model_order = cx.channel_last.borrow().contains(&o.name)
                || cx.token_views.borrow().contains(&o.name);
            model_order
                .then(|| cx.shape(&o.name).map(|s| s.to_vec()))
                .flatten()
        })
        .collect();
    Ok((
        cx.spec,
        Lowered {
            output_shapes,
            ids: cx.ids,
            outputs,
            ranges: cx.ranges,
        },
    ))
}

fn ints(node: &Node, name: &str, default: &[i64]) -> Result<Vec<usize>, Error> {
    let v = node.ints(name)?.unwrap_or_else(|| default.to_vec());
    v.iter()
        .map(|&x| usize::try_from(x).map_err(|_| node.invalid_attr(name, "negative")))
        .collect()
}

/// A convolution's parameter words: stride h, w, dilation h, w, padding top, bottom, left,
/// right (from ONNX's `[top, left, bottom, right]` pads), then `extra`, then the clamp.
fn conv_words(s: &[usize], d: &[usize], p: &[usize], extra: &[usize], act: (i32, i32)) -> Vec<i32> {
    [s[0], s[1], d[0], d[1], p[0], p[2], p[1], p[3]]
        .iter()
        .chain(extra)
        .map(|&v| v as i32)
        .chain([act.0, act.1])
        .collect()
}

/// A fused clamp `[lo, hi]` in real units (infinite: none) as int8 output steps at `q`.
fn fused_clamp(q: (f32, i32), (lo, hi): (f32, f32)) -> (i32, i32) {
    let step = |v: f32, none: i32| {
        if v.is_finite() {
            ((v / q.0).round() as i32 + q.1).clamp(-128, 127)
        } else {
            none
        }
    };
    (step(lo, -128), step(hi, 127))
}

fn no_auto_pad(node: &Node) -> Result<(), Error> {
    let a = node.string("auto_pad", "NOTSET")?;
    if a != "NOTSET" && a != "VALID" {
        return Err(node.unsupported_attr("auto_pad", a));
    }
    Ok(())
}

fn lower(cx: &mut Ctx<'_>, i: usize, node: &Node, skip: &mut [bool]) -> Result<(), Error> {
    if pointwise::lower(cx, i, skip)? || affine::lower(cx, i, node, skip)? {
        return Ok(());
    }
    let out = node.outputs[0].clone();
    match node.op.as_str() {
        "Identity" => {
            let id = cx.input(node, 0)?;
            cx.ids.insert(out, id);
        }
        "Conv" | "Gemm" | "MatMul" | "ConvTranspose" => lower_linear(cx, i, node, skip)?,
        "Slice" => slice::lower_slice(cx, node)?,
        "Pad" => slice::lower_pad(cx, node)?,
        "DeformConv" => {
            return Err(unsupported(
                node,
                "DeformConv needs offsets (and a sigmoid mask) computed by convolutions, directly or through a channel Slice / Split",
            ))
        }
        "LpNormalization" => l2norm::lower_lp(cx, node)?,
        "Split" => slice::lower_split(cx, node)?,
        "GridSample" => {
            node.check_attrs(&["align_corners", "mode", "padding_mode"])?;
            if node.string("padding_mode", "zeros")? != "zeros" {
                return Err(unsupported(node, "GridSample padding other than zeros"));
            }
            let mode = match node.string("mode", "linear")?.as_str() {
                "linear" | "bilinear" => xalign_core::kernels::grid_sample::SampleMode::Bilinear,
                "nearest" => xalign_core::kernels::grid_sample::SampleMode::Nearest,
                m => return Err(unsupported(node, format!("GridSample mode {m}"))),
            };
            let align = node.int("align_corners", 0)? != 0;
            let x = cx.input(node, 0)?;
            let grid = cx.initializer(node, 1)?;
            let gs = cx
                .shape(&node.inputs[1])
                .map(|s| s.to_vec())
                .unwrap_or_default();
            let xdims = cx.spec.tensors[x].dims.clone();
            if gs.len() != 4 || gs[0] != 1 || gs[3] != 2 || xdims.len() != 4 {
                return Err(unsupported(node, "GridSample with one constant 2-D grid"));
            }
            let (oh, ow) = (gs[1], gs[2]);
            let (sx, zx) = cx.tensor_quant(x);
            let qo = cx.quant(&out);
            let mut table = vec![xalign_core::kernels::grid_sample::GridTap::default(); oh * ow];
            xalign_core::kernels::grid_sample::GridSamplePlan::new(
                Shape4::new(xdims[0], xdims[1], xdims[2], xdims[3]),
                QuantParams {
                    scale: sx,
                    zero_point: zx,
                },
                QuantParams {
                    scale: qo.0,
                    zero_point: qo.1,
                },
                &grid,
                oh,
                ow,
                mode,
                align,
                &mut table,
            )
            .map_err(|e| err(node, e.to_string()))?;
            let bytes: Vec<u8> = bytemuck::cast_slice(&table).to_vec();
            let tid = cx.constant(
                &format!("{}/taps", node.name),
                DType::I32,
                vec![oh * ow, 6],
                bytes,
                QuantSpec::None,
            );
            let y = cx.arena(&out, qo).map_err(|e| err(node, e))?;
            cx.spec.nodes.push(NodeSpec {
                second_output: None,
                op: Op::GridSample,
                inputs: vec![x, tid],
                output: y,
                params: vec![],
                scratch: 0,
            });
        }
        "LayerNormalization" => {
            node.check_attrs(&["axis", "epsilon", "stash_type"])?;
            let rank = cx.shape(&node.inputs[0]).map_or(0, |s| s.len());
            let axis = node.int("axis", -1)?;
            let channel_last = cx.channel_last.borrow().contains(&node.inputs[0]);
            if (rank == 4 && !channel_last) || !(axis == -1 || axis == rank as i64 - 1) {
                return Err(unsupported(
                    node,
                    "LayerNormalization only over the last axis of a token tensor",
                ));
            }
            let x = cx.input(node, 0)?;
            let gamma = cx.initializer(node, 1)?;
            let c = gamma.len();
            let beta = if node.inputs.len() > 2 && !node.inputs[2].is_empty() {
                cx.initializer(node, 2)?
            } else {
                vec![0.0; c]
            };
            let qo = cx.quant(&out);
            let mut g = vec![0i32; c];
            let mut b = vec![0i64; c];
            let k = xalign_core::kernels::layer_norm::layer_norm_params(
                &gamma, &beta, qo.0, &mut g, &mut b,
            )
            .map_err(|e| err(node, e.to_string()))?;
            let name = node.name.clone();
            let gid = cx.constant(
                &format!("{name}/gamma"),
                DType::I32,
                vec![c],
                le_bytes_i32(&g),
                QuantSpec::None,
            );
            let bid = cx.constant(
                &format!("{name}/beta"),
                DType::I64,
                vec![c],
                b.iter().flat_map(|v| v.to_le_bytes()).collect(),
                QuantSpec::None,
            );
            let y = cx.arena(&out, qo).map_err(|e| err(node, e))?;
            let eps = node.float("epsilon", 1e-5)?;
            cx.spec.nodes.push(NodeSpec {
                second_output: None,
                op: Op::LayerNorm,
                inputs: vec![x, gid, bid],
                output: y,
                params: vec![k as i32, eps.to_bits() as i32],
                scratch: 0,
            });
        }
        "Relu" | "Clip" | "Sigmoid" | "Tanh" => {
            return Err(unsupported(
                node,
                "an activation function needs one int8 input and constant bounds",
            ))
        }
        "Add" | "Mul" => {
            // An operand may be a constant of the other's shape (a positional encoding):
            // an int8 constant in the model's layout, quantized over its own range.
            let a = binary_operand(cx, node, 0)?;
            let b = binary_operand(cx, node, 1)?;
            let qo = cx.quant(&out);
            let y = cx.arena(&out, qo).map_err(|e| err(node, e))?;
            let op = if node.op == "Add" { Op::Add } else { Op::Mul };
            cx.spec.nodes.push(NodeSpec {
                second_output: None,
                op,
                inputs: vec![a, b],
                output: y,
                params: vec![-128, 127],
                scratch: 0,
            });
        }
        "MaxPool" | "AveragePool" | "GlobalAveragePool" | "ReduceMean" => {
            let x = cx.input(node, 0)?;
            let xs = cx
                .shape(&node.inputs[0])
                .map(|s| s.to_vec())
                .unwrap_or_default();
            if node.op == "ReduceMean" {
                // Only the spatial mean of an NCHW map (adaptive_avg_pool2d(·, 1)).
                let axes: Vec<i64> = match node.ints("axes")? {
                    Some(a) => a,
                    None => node
                        .inputs
                        .get(1)
                        .and_then(|n| {
                            cx.graph
                                .initializers
                                .get(n)
                                .or_else(|| cx.shapes.get(n)?.constant.as_ref())
                        })
                        .map(|t| t.data.to_i64())
                        .unwrap_or_default(),
                };
                let mut axes: Vec<i64> = axes
                    .iter()
                    .map(|&a| if a < 0 { a + 4 } else { a })
                    .collect();
                axes.sort();
                if xs.len() != 4 || axes != [2, 3] {
                    return Err(unsupported(
                        node,
                        "ReduceMean only over the spatial axes of a 4-D map",
                    ));
                }
            }
            let (k, s, p) = if node.op == "GlobalAveragePool" || node.op == "ReduceMean" {
                (vec![xs[2], xs[3]], vec![1, 1], vec![0, 0, 0, 0])
            } else {
                node.check_attrs(&[
                    "kernel_shape",
                    "strides",
                    "pads",
                    "auto_pad",
                    "ceil_mode",
                    "count_include_pad",
                    "dilations",
                    "storage_order",
                ])?;
                no_auto_pad(node)?;
                if node.int("ceil_mode", 0)? != 0 {
                    return Err(node.unsupported_attr("ceil_mode", "1"));
                }
                if node.op == "AveragePool" && node.int("count_include_pad", 0)? != 0 {
                    return Err(node.unsupported_attr(
                        "count_include_pad",
                        "1 (TFLite averages the in-bounds taps)",
                    ));
                }
                if ints(node, "dilations", &[1, 1])?.iter().any(|&d| d != 1) {
                    return Err(node.unsupported_attr("dilations", "≠ 1"));
                }
                (
                    ints(node, "kernel_shape", &[])?,
                    ints(node, "strides", &[1, 1])?,
                    ints(node, "pads", &[0, 0, 0, 0])?,
                )
            };
            if k.len() != 2 || s.len() != 2 || p.len() != 4 {
                return Err(unsupported(node, "only 2-D pooling"));
            }
            let q = cx.tensor_quant(x);
            let y = cx.arena(&out, q).map_err(|e| err(node, e))?;
            let op = if node.op == "MaxPool" {
                Op::MaxPool
            } else {
                Op::AveragePool
            };
            let w = |v: usize| v as i32;
            cx.spec.nodes.push(NodeSpec {
                second_output: None,
                op,
                inputs: vec![x],
                output: y,
                params: vec![
                    w(k[0]),
                    w(k[1]),
                    w(s[0]),
                    w(s[1]),
                    w(p[0]),
                    w(p[2]),
                    w(p[1]),
                    w(p[3]),
                    -128,
                    127,
                ],
                scratch: 0,
            });
        }
        "Resize" => {
            let x = cx.input(node, 0)?;
            let mode = node.string("mode", "nearest")?;
            let ct = node.string("coordinate_transformation_mode", "half_pixel")?;
            let (method, align, half) = match (mode.as_str(), ct.as_str()) {
                ("linear", "half_pixel") | ("linear", "pytorch_half_pixel") => (1, 0, 1),
                ("linear", "align_corners") => (1, 1, 0),
                ("linear", "asymmetric") => (1, 0, 0),
                ("nearest", "asymmetric")
                    if node.string("nearest_mode", "round_prefer_floor")? == "floor" =>
                {
                    (0, 0, 0)
                }
                _ => {
                    return Err(unsupported(
                        node,
                        format!("Resize mode {mode} with {ct} has no int8 kernel"),
                    ))
                }
            };
            let q = cx.tensor_quant(x);
            let y = cx.arena(&out, q).map_err(|e| err(node, e))?;
            cx.spec.nodes.push(NodeSpec {
                second_output: None,
                op: Op::Resize,
                inputs: vec![x],
                output: y,
                params: vec![method, align, half],
                scratch: 0,
            });
        }
        "Concat" => {
            let rank = cx.shape(&node.inputs[0]).map_or(0, |s| s.len());
            let axis = node.int("axis", 0)?;
            let axis = if axis < 0 { axis + rank as i64 } else { axis } as usize;
            // NCHW axis → NHWC axis of the 4-D view; lower ranks are right-aligned in it.
            let view = if rank == 4 {
                [0, 3, 1, 2][axis.min(3)]
            } else {
                4 - rank + axis
            };
            let inputs = (0..node.inputs.len())
                .map(|k| cx.input(node, k))
                .collect::<Result<Vec<_>, _>>()?;
            let qo = cx.quant(&out);
            let y = cx.arena(&out, qo).map_err(|e| err(node, e))?;
            cx.spec.nodes.push(NodeSpec {
                second_output: None,
                op: Op::Concat,
                inputs,
                output: y,
                params: vec![view as i32],
                scratch: 0,
            });
        }
        "Softmax" => {
            let rank = cx.shape(&node.inputs[0]).map_or(0, |s| s.len());
            let axis = node.int("axis", -1)?;
            // The last axis in the model's layout: ONNX's last axis below rank 4, the channel
            // axis (1) of an NCHW map (a depth softmax), which NHWC stores last.
            let last = if rank == 4 {
                axis == 1 || axis == -3
            } else {
                axis == -1 || axis == rank as i64 - 1
            };
            if !last {
                return Err(unsupported(
                    node,
                    "softmax over the channels of a map or the last axis of a tensor",
                ));
            }
            let x = cx.input(node, 0)?;
            let y = cx
                .arena(&out, (1.0 / 256.0, -128))
                .map_err(|e| err(node, e))?;
            cx.spec.nodes.push(NodeSpec {
                second_output: None,
                op: Op::Softmax,
                inputs: vec![x],
                output: y,
                params: vec![1.0f32.to_bits() as i32],
                scratch: 0,
            });
        }
        "Flatten" | "Reshape" => {
            let xs = cx
                .shape(&node.inputs[0])
                .map(|s| s.to_vec())
                .unwrap_or_default();
            let ys = cx.shape(&out).map(|s| s.to_vec()).unwrap_or_default();
            let flat = xs.len() == 4 && xs[2] == 1 && xs[3] == 1 && ys == [xs[0], xs[1]];
            if !flat {
                return Err(unsupported(
                    node,
                    "only Flatten / Reshape of an N×C×1×1 map to N×C",
                ));
            }
            // NHWC [N, 1, 1, C] and [N, C] hold the same bytes: alias the tensor with new dims.
            let x = cx.input(node, 0)?;
            let (s, z) = cx.tensor_quant(x);
            let y = cx.arena(&out, (s, z)).map_err(|e| err(node, e))?;
            // A 1×1 average pool is the identity copy into the 2-D tensor's bytes.
            cx.spec.tensors[y].dims = vec![xs[0], 1, 1, xs[1]];
            cx.spec.nodes.push(NodeSpec {
                second_output: None,
                op: Op::AveragePool,
                inputs: vec![x],
                output: y,
                params: vec![1, 1, 1, 1, 0, 0, 0, 0, -128, 127],
                scratch: 0,
            });
        }
        _ => {
            return Err(Error::UnsupportedOp {
                node: node.name.clone(),
                op: node.op.clone(),
                domain: node.domain.clone(),
            })
        }
    }
    Ok(())
}

/// Input `k` of a binary op: an activation, or a constant with the other operand's ONNX shape
/// (one-element and per-channel constants are the pointwise and affine rules').
fn binary_operand(cx: &mut Ctx<'_>, node: &Node, k: usize) -> Result<usize, Error> {
    let name = node
        .inputs
        .get(k)
        .ok_or_else(|| err(node, "missing input"))?;
    let Some(c) = cx.constant_tensor(name).cloned() else {
        return cx.input(node, k);
    };
    let other = cx.input(node, 1 - k)?;
    let oname = &node.inputs[1 - k];
    if cx.shape(oname) != Some(c.shape.as_slice()) {
        return Err(unsupported(
            node,
            format!(
                "constant '{name}' {:?} against {:?}: only a constant of the other operand's shape (or one element, or one per channel)",
                c.shape,
                cx.shape(oname).unwrap_or(&[])
            ),
        ));
    }
    let v: Vec<f32> = c.data.to_f64().into_iter().map(|x| x as f32).collect();
    // The other operand's model layout: NHWC of an NCHW map, row-major otherwise (tokens kept
    // as a map, channels-last maps).
    let dims = cx.spec.tensors[other].dims.clone();
    let nchw = c.shape.len() == 4
        && !cx.channel_last.borrow().contains(oname)
        && dims == [c.shape[0], c.shape[2], c.shape[3], c.shape[1]];
    let v = if nchw {
        to_model_layout(&v, &c.shape)
    } else {
        v
    };
    let (lo, hi) = v
        .iter()
        .fold((0f32, 0f32), |(lo, hi), &x| (lo.min(x), hi.max(x)));
    let (s, z) = int8_params(lo, hi);
    let q: Vec<u8> = v
        .iter()
        .map(|&x| ((x / s).round() as i32 + z).clamp(-128, 127) as i8 as u8)
        .collect();
    Ok(cx.constant(name, DType::I8, dims, q, QuantSpec::PerTensor(s, z)))
}

/// Ops that keep a channels-last `[N, H, W, C]` value channels-last and read it correctly:
/// elementwise ops and those over the last axis.
fn keeps_channel_last(op: &str) -> bool {
    pointwise::POINTWISE.contains(&op) || matches!(op, "LayerNormalization" | "MatMul" | "Pad")
}

/// Marks `node`'s rank-4 outputs channels-last when it reads a channels-last value, and refuses
/// an op that would read one as NCHW (a conv, pool, resize, concat or slice takes its axes as
/// `[N, C, H, W]`), or that mixes one with an NCHW map.
fn channel_last_outputs(cx: &mut Ctx<'_>, node: &Node) -> Result<(), Error> {
    // Resolving the inputs records which are channels-last views; an input that does not
    // resolve is the lowering's to report.
    for k in 0..node.inputs.len() {
        let _ = cx.input(node, k);
    }
    let last = cx.channel_last.borrow();
    let (mut cl, mut nchw) = (false, false);
    for n in node.inputs.iter().filter(|n| !n.is_empty()) {
        if last.contains(n) {
            cl = true;
        } else if cx.ids.contains_key(n) && cx.shape(n).is_some_and(|s| s.len() == 4) {
            nchw = true;
        }
    }
    if !cl {
        return Ok(());
    }
    if !keeps_channel_last(&node.op) || nchw {
        return Err(unsupported(
            node,
            "reads a map permuted channels-last ([N, H, W, C]) with an op that takes NCHW axes",
        ));
    }
    drop(last);
    for o in &node.outputs {
        if cx.shape(o).is_some_and(|s| s.len() == 4) {
            cx.channel_last.borrow_mut().insert(o.clone());
        }
    }
    Ok(())
}

/// Conv, Gemm and MatMul with constant weights, with a following Relu / Clip(0, ·) fused.
/// The N×C×1×1 → N×C Flatten / Reshape that has its own lowering (a copy into 2-D dims).
fn is_flatten_nc11(cx: &Ctx<'_>, node: &Node) -> bool {
    if !matches!(node.op.as_str(), "Flatten" | "Reshape") {
        return false;
    }
    let xs = cx
        .shape(&node.inputs[0])
        .map(|s| s.to_vec())
        .unwrap_or_default();
    let ys = cx
        .shape(&node.outputs[0])
        .map(|s| s.to_vec())
        .unwrap_or_default();
    xs.len() == 4 && xs[2] == 1 && xs[3] == 1 && ys == [xs[0], xs[1]]
}

/// The attention blocks `(match, 0 = Q | 1 = K | 2 = V)` cut from the output of the projection
/// `node` (its own output, or that of the bias Add fused into it).
fn attention_parts(cx: &Ctx<'_>, i: usize, node: &Node) -> Option<Vec<(usize, usize)>> {
    if !matches!(node.op.as_str(), "MatMul" | "Gemm") || cx.attention.is_empty() {
        return None;
    }
    let mut out = node.outputs[0].clone();
    if node.op == "MatMul" {
        if let Some((_, o, _)) = cx.fused_bias(&out, i) {
            out = o;
        }
    }
    let parts: Vec<(usize, usize)> = cx
        .attention
        .iter()
        .enumerate()
        .flat_map(|(m, a)| [(m, 0, &a.q), (m, 1, &a.k), (m, 2, &a.v)])
        .filter(|(_, _, p)| p.source == out)
        .map(|(m, w, _)| (m, w))
        .collect();
    (!parts.is_empty()).then_some(parts)
}

/// Whether only layout ops read `value` (the attention's head splitting).
fn only_read_by_attention(cx: &Ctx<'_>, value: &str) -> bool {
    let value = {
        // Through a fused bias Add.
        let add = cx
            .graph
            .nodes
            .iter()
            .find(|n| n.op == "Add" && n.inputs.iter().any(|x| x == value));
        match add {
            Some(a) if cx.uses.get(value) == Some(&1) => a.outputs[0].clone(),
            _ => value.to_string(),
        }
    };
    !cx.graph.outputs.iter().any(|o| o.name == value)
        && cx
            .graph
            .nodes
            .iter()
            .filter(|n| n.inputs.contains(&value))
            .all(|n| super::views::LAYOUT_OPS.contains(&n.op.as_str()))
}

/// The core attention op for match `m` at its `P·V` MatMul.
fn lower_attention(cx: &mut Ctx<'_>, m: usize, node: &Node) -> Result<(), Error> {
    let a = cx.attention[m].clone();
    let id = |cx: &Ctx<'_>, w: usize| {
        cx.part_ids.get(&(m, w)).copied().ok_or_else(|| {
            unsupported(
                node,
                "attention whose Q, K, V are not projections of an int8 activation",
            )
        })
    };
    let (q, k, v) = (id(cx, 0)?, id(cx, 1)?, id(cx, 2)?);
    let qo = cx.quant(&a.output);
    let dims = cx.spec.tensors[q].dims.clone();
    // Named after a token-major view of the output when the graph has one (what `xalign
    // check` compares against); the output itself is heads-major.
    let view = cx
        .origins
        .iter()
        .filter(|(_, o)| o.source == a.output && super::views::is_token_major(o, &a))
        .map(|(n, _)| n.clone())
        .min()
        .unwrap_or_else(|| format!("{}/tokens", a.output));
    let y = cx.spec.add(TensorSpec {
        name: view,
        dtype: DType::I8,
        dims,
        quant: QuantSpec::PerTensor(qo.0, qo.1),
        data: None,
    });
    let qp = |cx: &Ctx<'_>, t: usize| {
        let (scale, zero_point) = cx.tensor_quant(t);
        QuantParams { scale, zero_point }
    };
    let (pq, pk, pv) = (qp(cx, q), qp(cx, k), qp(cx, v));
    let mq = xalign_core::kernels::attention::pv_multiplier(pv.scale, qo.0)
        .map_err(|e| err(node, e.to_string()))?;
    let (mult, shift) = ([mq.multiplier], [mq.shift]);
    let plan = xalign_core::kernels::attention::AttentionPlan::new(
        a.tokens,
        a.heads,
        a.head_dim,
        pq,
        pk,
        pv,
        a.beta,
        Requant {
            multipliers: &mult,
            shifts: &shift,
            output_zero_point: qo.1,
            act_min: -128,
            act_max: 127,
        },
    )
    .map_err(|e| err(node, e.to_string()))?;
    let mid = cx.constant(
        &format!("{}/multiplier", a.output),
        DType::I32,
        vec![1],
        le_bytes_i32(&mult),
        QuantSpec::None,
    );
    let sid = cx.constant(
        &format!("{}/shift", a.output),
        DType::I32,
        vec![1],
        le_bytes_i32(&shift),
        QuantSpec::None,
    );
    cx.spec.nodes.push(NodeSpec {
        second_output: None,
        op: Op::Attention,
        inputs: vec![q, k, v, mid, sid],
        output: y,
        params: vec![a.heads as i32, a.beta.to_bits() as i32],
        scratch: plan.scratch_bytes,
    });
    cx.attention_out.insert(a.output, (y, m));
    Ok(())
}

fn lower_linear(cx: &mut Ctx<'_>, i: usize, node: &Node, skip: &mut [bool]) -> Result<(), Error> {
    lower_linear_part(cx, i, node, skip, None).map(|_| ())
}

/// Output columns `column .. column + width` of a projection, as a tensor of their own.
#[derive(Debug, Clone)]
struct Block {
    column: usize,
    width: usize,
    /// The value whose calibrated range the block takes.
    range_of: String,
    /// Tensor name.
    name: String,
    /// Tensor dims (default: the projection output's, last dim `width`).
    dims: Option<Vec<usize>>,
    /// Where the tensor id is recorded: attention `m`'s part `w`.
    key: Option<(usize, usize)>,
}

/// Attention `m`'s Q (w = 0), K or V block.
fn attention_block(cx: &Ctx<'_>, m: usize, w: usize) -> Block {
    let a = &cx.attention[m];
    let p = [&a.q, &a.k, &a.v][w];
    Block {
        column: p.column,
        width: a.heads * a.head_dim,
        range_of: p.range_of.clone(),
        name: format!("{}/{}", p.source, ["q", "k", "v"][w]),
        dims: None,
        key: Some((m, w)),
    }
}

/// A Conv / ConvTranspose / Gemm / MatMul with constant weights; with `part = (m, w)`, only the
/// output columns of attention `m`'s Q (w = 0), K or V, as its own tensor and quantization.
fn lower_linear_part(
    cx: &mut Ctx<'_>,
    i: usize,
    node: &Node,
    skip: &mut [bool],
    part: Option<Block>,
) -> Result<Option<usize>, Error> {
    let x = cx.input(node, 0)?;
    let (sx, zx) = cx.tensor_quant(x);
    let mut out = node.outputs[0].clone();
    // MatMul + Add(constant vector), as PyTorch exports a Linear on a 3-D input: the Add is the
    // FC's bias.
    let mut matmul_bias = None;
    let mut last = i;
    if node.op == "MatMul" {
        if let Some((j, o, b)) = cx.fused_bias(&out, i) {
            skip[j] = true;
            cx.inherit_channel_last(&out, &o);
            out = o;
            matmul_bias = Some(b);
            last = j;
        }
    }
    let (mut lo, mut hi) = (f32::NEG_INFINITY, f32::INFINITY);
    if part.is_none() {
        if let Some((j, o, a, b)) = cx.fused_activation(&out, last) {
            skip[j] = true;
            cx.inherit_channel_last(&out, &o);
            out = o;
            lo = a;
            hi = b;
            last = j;
        }
    }
    // A Linear whose output is reshaped into an NCHW map (a pose embedding `[N, C·h·w]` →
    // `[N, C, h, w]`): its rows are permuted so that it writes the map's NHWC bytes, and its
    // output tensor is the map.
    let fc_map = if part.is_none() && matches!(node.op.as_str(), "Gemm" | "MatMul") {
        fc_as_map(cx, &out, last)
    } else {
        None
    };
    // A block of the projection: its own name and its calibrated range.
    let block = part.map(|b| {
        (
            b.column,
            b.width,
            b.range_of.clone(),
            b.name.clone(),
            b.dims.clone(),
            b.key,
        )
    });
    let qo = match &block {
        Some((_, _, range_of, ..)) => cx.quant(range_of),
        None => cx.quant(&out),
    };
    let (act_lo, act_hi) = fused_clamp(qo, (lo, hi));
    let w = cx.initializer(node, 1)?;
    let wshape = cx
        .graph
        .initializers
        .get(&node.inputs[1])
        .map(|t| t.shape.clone())
        .or_else(|| cx.shape(&node.inputs[1]).map(|s| s.to_vec()))
        .ok_or_else(|| err(node, "weights without a shape"))?;
    let (rows_w, ohwi, dims, params, op): (usize, Vec<f32>, Vec<usize>, Vec<i32>, Op) =
        if node.op == "ConvTranspose" {
            node.check_attrs(&[
                "strides",
                "pads",
                "dilations",
                "group",
                "kernel_shape",
                "auto_pad",
                "output_padding",
            ])?;
            no_auto_pad(node)?;
            if node.int("group", 1)? != 1 {
                return Err(unsupported(node, "grouped ConvTranspose"));
            }
            let [ci, o, kh, kw] = wshape[..] else {
                return Err(unsupported(node, "only 2-D ConvTranspose"));
            };
            let s = ints(node, "strides", &[1, 1])?;
            let d = ints(node, "dilations", &[1, 1])?;
            let p = ints(node, "pads", &[0, 0, 0, 0])?;
            let op_ = ints(node, "output_padding", &[0, 0])?;
            let t = crate::int8::convt_to_ohwi(&w, ci, o, kh, kw);
            let words = conv_words(&s, &d, &p, &[op_[0], op_[1]], (act_lo, act_hi));
            (o, t, vec![o, kh, kw, ci], words, Op::TransposeConv2d)
        } else if node.op == "Conv" {
            node.check_attrs(&[
                "strides",
                "pads",
                "dilations",
                "group",
                "kernel_shape",
                "auto_pad",
            ])?;
            no_auto_pad(node)?;
            let [o, ci, kh, kw] = wshape[..] else {
                return Err(unsupported(node, "only 2-D convolution"));
            };
            let s = ints(node, "strides", &[1, 1])?;
            let d = ints(node, "dilations", &[1, 1])?;
            let p = ints(node, "pads", &[0, 0, 0, 0])?;
            let g = node.int("group", 1)? as usize;
            let t = crate::int8::oihw_to_ohwi(&w, o, ci, kh, kw);
            let words = conv_words(&s, &d, &p, &[g], (act_lo, act_hi));
            (o, t, vec![o, kh, kw, ci], words, Op::Conv2d)
        } else {
            let trans_b = if node.op == "Gemm" {
                node.check_attrs(&["alpha", "beta", "transA", "transB"])?;
                if node.float("alpha", 1.0)? != 1.0
                    || node.float("beta", 1.0)? != 1.0
                    || node.int("transA", 0)? != 0
                {
                    return Err(unsupported(
                        node,
                        "only Gemm with alpha = beta = 1, transA = 0",
                    ));
                }
                node.int("transB", 0)? != 0
            } else {
                false
            };
            let [a, b] = wshape[..] else {
                return Err(unsupported(node, "weights must be 2-D"));
            };
            // Rows [units, depth].
            let (units, depth) = if trans_b { (a, b) } else { (b, a) };
            let mut t = vec![0.0f32; w.len()];
            for u in 0..units {
                for k in 0..depth {
                    t[u * depth + k] = if trans_b {
                        w[u * depth + k]
                    } else {
                        w[k * units + u]
                    };
                }
            }
            (
                units,
                t,
                vec![units, depth],
                vec![act_lo, act_hi],
                Op::FullyConnected,
            )
        };
    let bias_f = if let Some(b) = matmul_bias {
        b
    } else if node.inputs.len() > 2 && !node.inputs[2].is_empty() {
        cx.initializer(node, 2)?
    } else {
        vec![0.0; rows_w]
    };
    if bias_f.len() != rows_w {
        return Err(err(node, "bias length differs from the output channels"));
    }
    // An attention block keeps only its output rows.
    let (rows_w, ohwi, dims, bias_f) = match &block {
        Some((col, width, ..)) => {
            if op != Op::FullyConnected || col + width > rows_w {
                return Err(unsupported(node, "attention block outside the projection"));
            }
            let depth = dims[1];
            (
                *width,
                ohwi[col * depth..(col + width) * depth].to_vec(),
                vec![*width, depth],
                bias_f[*col..col + width].to_vec(),
            )
        }
        None => (rows_w, ohwi, dims, bias_f),
    };
    let (ohwi, bias_f) = match &fc_map {
        Some((_, c, hw)) if c * hw == rows_w => {
            let depth = dims[1];
            let (mut w2, mut b2) = (vec![0.0; ohwi.len()], vec![0.0; rows_w]);
            for ch in 0..*c {
                for px in 0..*hw {
                    let (src, dst) = (ch * hw + px, px * c + ch);
                    w2[dst * depth..(dst + 1) * depth]
                        .copy_from_slice(&ohwi[src * depth..(src + 1) * depth]);
                    b2[dst] = bias_f[src];
                }
            }
            (w2, b2)
        }
        Some(_) => return Err(err(node, "reshaped output differs from the FC's width")),
        None => (ohwi, bias_f),
    };
    let (wq, ws) = quantize_weights(&ohwi, rows_w);
    let bq = quantize_bias(&bias_f, sx, &ws);
    let mut mult = vec![0i32; rows_w];
    let mut shift = vec![0i32; rows_w];
    for c in 0..rows_w {
        let q = quantize_multiplier(sx as f64 * ws[c] as f64 / qo.0 as f64)
            .map_err(|e| err(node, e.to_string()))?;
        mult[c] = q.multiplier;
        shift[c] = q.shift;
    }
    let name = &block.as_ref().map_or(node.name.clone(), |b| b.3.clone());
    let [wid, bid, mid, sid] = cx.layer_constants(name, dims.clone(), &wq, ws, &bq, &mult, &shift);
    let y = match &block {
        Some((_, width, _, name, dims, key)) => {
            let mut d = match dims {
                Some(d) => d.clone(),
                None => cx
                    .dims(&out)
                    .ok_or_else(|| err(node, "projection without a static shape"))?,
            };
            if let Some(last) = d.last_mut() {
                *last = *width;
            }
            let id = cx.spec.add(TensorSpec {
                name: name.clone(),
                dtype: DType::I8,
                dims: d,
                quant: QuantSpec::PerTensor(qo.0, qo.1),
                data: None,
            });
            if let Some(k) = key {
                cx.part_ids.insert(*k, id);
            }
            id
        }
        None => match &fc_map {
            Some((map, _, _)) => cx.arena(map, qo).map_err(|e| err(node, e))?,
            None => cx.arena(&out, qo).map_err(|e| err(node, e))?,
        },
    };
    let requant = Requant {
        multipliers: &mult,
        shifts: &shift,
        output_zero_point: qo.1,
        act_min: act_lo,
        act_max: act_hi,
    };
    let xdims = cx.spec.tensors[x].dims.clone();
    // The kernel's scratch, from its own plan. Both convolutions' words start with stride h,
    // w, dilation h, w, padding t, b, l, r.
    let p: Vec<usize> = params.iter().map(|&v| v as usize).collect();
    let padding = || Padding {
        top: p[4],
        bottom: p[5],
        left: p[6],
        right: p[7],
    };
    let shape = |d: &[usize]| Shape4::new(d[0], d[1], d[2], d[3]);
    let scratch = if op == Op::TransposeConv2d {
        let tp = xalign_core::kernels::transpose_conv::TransposeConvParams {
            stride_h: p[0],
            stride_w: p[1],
            dilation_h: p[2],
            dilation_w: p[3],
            padding: padding(),
            output_padding_h: p[8],
            output_padding_w: p[9],
        };
        xalign_core::kernels::transpose_conv::TransposeConvPlan::new(
            tp,
            shape(&xdims),
            zx,
            shape(&dims),
            &wq,
            Some(&bq),
            requant,
        )
        .map_err(|e| err(node, e.to_string()))?
        .scratch_bytes
    } else if op == Op::Conv2d {
        let cp = Conv2dParams {
            stride_h: p[0],
            stride_w: p[1],
            dilation_h: p[2],
            dilation_w: p[3],
            padding: padding(),
            groups: p[8],
        };
        Conv2dPlan::new(cp, shape(&xdims), zx, shape(&dims), &wq, Some(&bq), requant)
            .map_err(|e| err(node, e.to_string()))?
            .scratch_bytes
    } else {
        let depth = dims[1];
        let rows = xdims.iter().product::<usize>() / depth;
        MatMulPlan::fully_connected(rows, depth, rows_w, zx, &wq, 0, Some(&bq), requant)
            .map_err(|e| err(node, e.to_string()))?
            .scratch_bytes
    };
    cx.spec.nodes.push(NodeSpec {
        second_output: None,
        op,
        inputs: vec![x, wid, bid, mid, sid],
        output: y,
        params,
        scratch,
    });
    Ok(Some(y))
}

/// A value that only a Concat reads is quantized as the concat's output, TFLite's rule: the
/// concat would requantize it to that scale anyway, so its producer writes it there directly and
/// the concat copies bytes — one rounding instead of two, and nothing lost, since only the
/// concat's scale is ever read. Followed back through ops whose output keeps its input's
/// quantization (resize, max pool, slices, layout views) while each value has that one reader.
fn share_concat_ranges(g: &Graph, ranges: &mut HashMap<String, (f32, f32)>) {
    let uses = g.use_counts();
    let sole = |v: &str| uses.get(v) == Some(&1) && !g.outputs.iter().any(|o| o.name == v);
    let producer = |v: &str| g.nodes.iter().find(|n| n.outputs.iter().any(|o| o == v));
    let keeps_quant = |op: &str| {
        matches!(op, "Resize" | "MaxPool" | "Slice" | "Identity")
            || super::views::LAYOUT_OPS.contains(&op)
    };
    for node in g.nodes.iter().filter(|n| n.op == "Concat") {
        let Some(&r) = node.outputs.first().and_then(|o| ranges.get(o)) else {
            continue;
        };
        for input in &node.inputs {
            let mut v = input.as_str();
            while sole(v) && ranges.contains_key(v) {
                ranges.insert(v.to_string(), r);
                match producer(v) {
                    Some(p) if keeps_quant(&p.op) && p.outputs.len() == 1 => {
                        v = p.inputs.first().map_or("", |s| s.as_str());
                    }
                    _ => break,
                }
            }
        }
    }
}

/// If the one reader of FC output `out` (`[N, units]`) is a Reshape to an NCHW map
/// `[N, C, h, w]`: the map's name, `C` and `h·w`.
fn fc_as_map(cx: &Ctx<'_>, out: &str, from: usize) -> Option<(String, usize, usize)> {
    let (_, n) = cx.single_consumer(out, from)?;
    if n.op != "Reshape" {
        return None;
    }
    let (xs, ys) = (cx.shape(out)?, cx.shape(n.outputs.first()?)?);
    match (xs, ys) {
        (&[rows, units], &[n0, c, h, w]) if n0 == rows && c * h * w == units => {
            Some((n.outputs[0].clone(), c, h * w))
        }
        _ => None,
    }
}

/// Runs compiled `bytes` on f32 inputs in the ONNX layout (NCHW for 4-D), returning f32 outputs
/// in the ONNX layout: quantize, invoke the core interpreter, dequantize.
pub fn run_f32(bytes: &[u8], inputs: &[Tensor]) -> Result<Vec<Tensor>, String> {
    run_f32_timed(bytes, inputs).map(|(outs, _)| outs)
}

/// [`run_f32`], with the wall time of the interpreter's `invoke` alone (no quantization, layout
/// or parsing).
pub fn run_f32_timed(
    bytes: &[u8],
    inputs: &[Tensor],
) -> Result<(Vec<Tensor>, std::time::Duration), String> {
    run_f32_layouts(bytes, inputs, &[])
}

/// [`run_f32_timed`] where output `k` is the model's bytes in row-major order with shape
/// `shapes[k]` when that is `Some` ([`Compiled::output_shapes`]); the others are NHWC → NCHW
/// for rank 4, as [`run_f32`] reads them.
pub fn run_f32_layouts(
    bytes: &[u8],
    inputs: &[Tensor],
    shapes: &[Option<Vec<usize>>],
) -> Result<(Vec<Tensor>, std::time::Duration), String> {
    use super::builder::AlignedBytes;
    use xalign_core::model::{Interpreter, Model};
    let model_bytes = AlignedBytes::new(bytes);
    let model = Model::parse(model_bytes.as_slice()).map_err(|e| e.to_string())?;
    let mut arena = AlignedBytes::zeroed(model.arena_bytes());
    let mut it = Interpreter::new(model, arena.as_mut_slice()).map_err(|e| e.to_string())?;
    for (i, t) in inputs.iter().enumerate() {
        let info = it.input_info(i).map_err(|e| e.to_string())?;
        let (s, z) = info.per_tensor().ok_or("input without quantization")?;
        let v = t.as_f32().ok_or("inputs must be f32")?;
        let v = to_model_layout(v, &t.shape);
        let dst = it.input_mut(i).map_err(|e| e.to_string())?;
        if dst.len() != v.len() {
            return Err(format!(
                "input {i}: {} values, model takes {}",
                v.len(),
                dst.len()
            ));
        }
        for (d, &x) in dst.iter_mut().zip(&v) {
            *d = ((x / s).round() as i32 + z).clamp(-128, 127) as i8 as u8;
        }
    }
    let t0 = std::time::Instant::now();
    it.invoke().map_err(|e| e.to_string())?;
    let elapsed = t0.elapsed();
    let mut outs = Vec::new();
    for o in 0..model.header().output_count {
        let info = it.output_info(o).map_err(|e| e.to_string())?;
        let (s, z) = info.per_tensor().ok_or("output without quantization")?;
        let q = it.output(o).map_err(|e| e.to_string())?;
        let v: Vec<f32> = q.iter().map(|&b| s * (b as i8 as i32 - z) as f32).collect();
        let dims = info.dims[..info.rank].to_vec();
        outs.push(match shapes.get(o) {
            Some(Some(shape)) if shape.iter().product::<usize>() == v.len() => {
                Tensor::f32(shape.clone(), v)
            }
            _ => from_model_layout(&v, &dims),
        });
    }
    Ok((outs, elapsed))
}

/// NCHW → NHWC for rank 4; other ranks unchanged.
pub fn to_model_layout(v: &[f32], shape: &[usize]) -> Vec<f32> {
    if shape.len() != 4 {
        return v.to_vec();
    }
    let (n, c, h, w) = (shape[0], shape[1], shape[2], shape[3]);
    let mut out = vec![0.0; v.len()];
    for b in 0..n {
        for ch in 0..c {
            for y in 0..h {
                for x in 0..w {
                    out[((b * h + y) * w + x) * c + ch] = v[((b * c + ch) * h + y) * w + x];
                }
            }
        }
    }
    out
}

/// NHWC model dims → an NCHW tensor for rank 4.
pub fn from_model_layout(v: &[f32], dims: &[usize]) -> Tensor {
    if dims.len() != 4 {
        return Tensor {
            shape: dims.to_vec(),
            data: Data::F32(v.to_vec()),
        };
    }
    let (n, h, w, c) = (dims[0], dims[1], dims[2], dims[3]);
    let mut out = vec![0.0; v.len()];
    for b in 0..n {
        for y in 0..h {
            for x in 0..w {
                for ch in 0..c {
                    out[((b * c + ch) * h + y) * w + x] = v[((b * h + y) * w + x) * c + ch];
                }
            }
        }
    }
    Tensor {
        shape: vec![n, c, h, w],
        data: Data::F32(out),
    }
}
