//! `xalign check MODEL.xam --onnx MODEL.onnx INPUTS...`: the quantization debugger. Runs the
//! int8 model in the core interpreter and the ONNX model on the f32 reference engine on the
//! same inputs, and reports every node's output SQNR (int8 dequantized against f32, matched by
//! value name), worst first, with each output's stored precision (int8, or the uint8 / int16
//! tensors some ops write) and the max error in output LSB.

use super::builder::AlignedBytes;
use super::compile::to_model_layout;
use crate::int8::sqnr_db;
use crate::onnx::Graph;
use crate::reference;
use crate::tensor::Tensor;
use std::collections::HashMap;
use std::fmt::Write;
use xalign_core::model::{DType, Interpreter, Model, Op};

/// One node's error over all inputs.
#[derive(Debug, Clone)]
pub struct LayerError {
    /// Node index.
    pub node: usize,
    /// Op name.
    pub op: &'static str,
    /// Output value name.
    pub name: String,
    /// The output's precision as stored: `int8`, `uint8` (a mask, a u8 softmax) or `int16` (a
    /// deformable conv's offsets).
    pub precision: &'static str,
    /// SQNR in dB over all inputs (signal and noise summed).
    pub sqnr_db: f64,
    /// Largest |quantized − f32| in output steps.
    pub max_lsb: f64,
    /// Whether the f32 model has a value of that name and size (the compiler's own tensors,
    /// e.g. the Q, K, V blocks it cuts from one projection, have none).
    pub compared: bool,
}

/// Per-layer errors of `xam` against `graph` on `samples`, in node order.
pub fn check(
    xam: &[u8],
    graph: &Graph,
    samples: &[Vec<(String, Tensor)>],
) -> Result<Vec<LayerError>, String> {
    let owned = AlignedBytes::new(xam);
    let m = Model::parse(owned.as_slice()).map_err(|e| e.to_string())?;
    let h = *m.header();
    let mut arena = AlignedBytes::zeroed(m.arena_bytes());
    let mut it = Interpreter::new(m, arena.as_mut_slice()).map_err(|e| e.to_string())?;
    // Per node: (signal, noise, max lsb).
    let mut acc = vec![(0.0f64, 0.0f64, 0.0f64); h.node_count];
    let mut compared = vec![false; h.node_count];
    for sample in samples {
        let f32_values: HashMap<String, Tensor> =
            reference::run_all(graph, sample).map_err(|e| e.to_string())?;
        for i in 0..h.input_count {
            let info = it.input_info(i).map_err(|e| e.to_string())?;
            let name = m
                .tensor_name(m.input_id(i).map_err(|e| e.to_string())?)
                .to_string();
            let t = sample
                .iter()
                .find(|(n, _)| *n == name)
                .map(|(_, t)| t)
                .ok_or_else(|| format!("no input named '{name}'"))?;
            let (s, z) = info.per_tensor().ok_or("input without quantization")?;
            let v = to_model_layout(t.as_f32().ok_or("inputs must be f32")?, &t.shape);
            let dst = it.input_mut(i).map_err(|e| e.to_string())?;
            if dst.len() != v.len() {
                return Err(format!(
                    "input '{name}': {} values, model takes {}",
                    v.len(),
                    dst.len()
                ));
            }
            for (d, &x) in dst.iter_mut().zip(&v) {
                *d = ((x / s).round() as i32 + z).clamp(-128, 127) as i8 as u8;
            }
        }
        let mut failure = None;
        it.invoke_with(|n, bytes| {
            let Ok(node) = m.node(n) else { return };
            let out = m.node_tensor(&node, node.inputs);
            let Ok(info) = m.tensor(out) else { return };
            let Some(want) = f32_values.get(m.tensor_name(out)) else {
                return;
            };
            let Some((s, z)) = info.per_tensor() else {
                return;
            };
            // Stored integers by type: int8, uint8 (a mask, a u8 softmax), int16 (offsets).
            let q: Vec<i32> = match info.dtype {
                DType::U8 => bytes.iter().map(|&b| b as i32).collect(),
                DType::I16 => bytes
                    .chunks_exact(2)
                    .map(|b| i16::from_le_bytes([b[0], b[1]]) as i32)
                    .collect(),
                _ => bytes.iter().map(|&b| b as i8 as i32).collect(),
            };
            let v: Vec<f32> = q.iter().map(|&x| s * (x - z) as f32).collect();
            // Both sides in the model's layout (NHWC for 4-D; a token view of a 4-D map is
            // row-major in both).
            let Some(w) = want.as_f32() else {
                return;
            };
            // A channels-last ONNX value ([N, H, W, C], the model's own dims) is already in the
            // model's layout; an NCHW one has model dims [N, H, W, C] ≠ its own. Where both
            // readings fit the dims (C = H = W) the value is compared in the one it matches
            // better: the other is a permutation of it, far off.
            let dims = &info.dims[..info.rank];
            let ws = &want.shape;
            let own = ws.len() == 4 && dims == ws.as_slice();
            let nchw = ws.len() == 4 && [ws[0], ws[2], ws[3], ws[1]] == dims;
            let w = match (own, nchw) {
                (true, false) => w.to_vec(),
                (true, true) => {
                    let t = to_model_layout(w, ws);
                    if w.len() == v.len() && sqnr_db(w, &v) > sqnr_db(&t, &v) {
                        w.to_vec()
                    } else {
                        t
                    }
                }
                _ => to_model_layout(w, ws),
            };
            if w.len() != v.len() {
                failure = Some(format!(
                    "node {n}: {} values vs {} in f32",
                    v.len(),
                    w.len()
                ));
                return;
            }
            compared[n] = true;
            let e = &mut acc[n];
            for (&a, &b) in w.iter().zip(&v) {
                e.0 += (a as f64).powi(2);
                e.1 += (a as f64 - b as f64).powi(2);
                e.2 = e.2.max((a as f64 - b as f64).abs() / s as f64);
            }
        })
        .map_err(|e| e.to_string())?;
        if let Some(f) = failure {
            return Err(f);
        }
    }
    (0..h.node_count)
        .map(|n| {
            let node = m.node(n).map_err(|e| e.to_string())?;
            let (signal, noise, max_lsb) = acc[n];
            let out = m.node_tensor(&node, node.inputs);
            let precision = match m.tensor(out).map(|t| t.dtype) {
                Ok(DType::U8) => "uint8",
                Ok(DType::I16) => "int16",
                Ok(DType::I32) => "int32",
                _ => "int8",
            };
            Ok(LayerError {
                node: n,
                op: Op::from_code(node.op).map_or("?", |o| o.name()),
                name: m.tensor_name(out).to_string(),
                precision,
                sqnr_db: if noise == 0.0 {
                    f64::INFINITY
                } else {
                    10.0 * (signal / noise).log10()
                },
                max_lsb,
                compared: compared[n],
            })
        })
        .collect()
}

/// The report, worst layer first.
pub fn report(layers: &[LayerError], samples: usize) -> String {
    let mut sorted: Vec<LayerError> = layers.iter().filter(|l| l.compared).cloned().collect();
    sorted.sort_by(|a, b| a.sqnr_db.total_cmp(&b.sqnr_db));
    let mut r = String::new();
    let _ = writeln!(
        r,
        "per-layer int8 vs f32 over {samples} input(s), worst first:"
    );
    let _ = writeln!(
        r,
        "  node  op                 type   SQNR dB   max err (LSB)  output"
    );
    for l in &sorted {
        let _ = writeln!(
            r,
            "  {:>4}  {:<18} {:<6} {:>7.1}   {:>13.2}  {}",
            l.node, l.op, l.precision, l.sqnr_db, l.max_lsb, l.name
        );
    }
    for l in layers.iter().filter(|l| !l.compared) {
        let _ = writeln!(
            r,
            "  {:>4}  {:<18} {:<6} (no f32 value of that name: made by the compiler)  {}",
            l.node, l.op, l.precision, l.name
        );
    }
    r
}

/// SQNR of a whole-output comparison (for `onnx-test --int8`).
pub fn output_sqnr(want: &Tensor, got: &Tensor) -> Option<f64> {
    Some(sqnr_db(want.as_f32()?, got.as_f32()?))
}
