//! The f32 reference engine: runs a [`Graph`] node by node on host tensors. It is the referee of
//! the int8 kernels and the engine that calibrates them, so it is written for exactness first:
//! every float op computes in f64 and rounds once to the tensor's type. Its dense products (conv,
//! transposed and deformable conv, MatMul, Gemm, Einsum contractions) are f64 GEMMs through faer
//! ([`ops::gemm`]), so that calibration and every f32 column run at GEMM speed; everything else
//! is plain loops. It shares no code with the int8 core it judges.
//!
//! Values are dropped after their last reader, so peak memory is the live set, not the graph.

pub mod lss;
pub mod ops;
pub mod pillars;

pub use ops::gemm::{set_threads, threads};

use crate::onnx::{Error, Graph};
use crate::tensor::Tensor;
use std::collections::HashMap;

/// Runs `graph` on `inputs` (by graph input name) and returns the graph outputs in order.
///
/// Every declared graph input must be given, with the declared element type and, where the
/// graph fixes a dimension, that dimension. Extra inputs are an error (a misspelt name would
/// otherwise be silently ignored). An initializer may be overridden by an input of the same name.
pub fn run(graph: &Graph, inputs: &[(String, Tensor)]) -> Result<Vec<Tensor>, Error> {
    let mut values: HashMap<&str, Tensor> = HashMap::new();
    for (name, t) in inputs {
        let declared = graph.inputs.iter().find(|v| &v.name == name);
        match declared {
            Some(v) => check_input(v, t)?,
            None if graph.initializers.contains_key(name) => {}
            None => {
                return Err(Error::Input {
                    name: name.clone(),
                    detail: "the graph has no such input".into(),
                })
            }
        }
        values.insert(name.as_str(), t.clone());
    }
    for v in &graph.inputs {
        if !values.contains_key(v.name.as_str()) {
            return Err(Error::Input {
                name: v.name.clone(),
                detail: "not given".into(),
            });
        }
    }

    let mut remaining = graph.use_counts();
    for node in &graph.nodes {
        let mut args: Vec<Option<&Tensor>> = Vec::with_capacity(node.inputs.len());
        for name in &node.inputs {
            if name.is_empty() {
                args.push(None);
                continue;
            }
            let t = values
                .get(name.as_str())
                .or_else(|| graph.initializers.get(name))
                .ok_or_else(|| node.op_error(format!("input '{name}' has no value")))?;
            args.push(Some(t));
        }
        let outs = ops::run(node, graph.opset, &args)?;
        if outs.len() < node.outputs.iter().filter(|o| !o.is_empty()).count() {
            return Err(node.op_error(format!(
                "declares {} outputs, the op makes {}",
                node.outputs.len(),
                outs.len()
            )));
        }
        for name in node.inputs.iter().filter(|n| !n.is_empty()) {
            if let Some(c) = remaining.get_mut(name.as_str()) {
                *c -= 1;
                if *c == 0 {
                    values.remove(name.as_str());
                }
            }
        }
        for (name, t) in node.outputs.iter().zip(outs) {
            if !name.is_empty() && remaining.get(name.as_str()).copied().unwrap_or(0) > 0 {
                values.insert(name.as_str(), t);
            }
        }
    }
    graph
        .outputs
        .iter()
        .map(|o| {
            values
                .get(o.name.as_str())
                .or_else(|| graph.initializers.get(&o.name))
                .cloned()
                .ok_or_else(|| Error::Model(format!("output '{}' has no value", o.name)))
        })
        .collect()
}

/// Runs `graph` and returns every value it computes (inputs, initializers excluded), by name:
/// what calibration and per-layer error reports need.
pub fn run_all(
    graph: &Graph,
    inputs: &[(String, Tensor)],
) -> Result<HashMap<String, Tensor>, Error> {
    let mut g = graph.clone();
    g.outputs = graph
        .nodes
        .iter()
        .flat_map(|n| n.outputs.iter())
        .filter(|o| !o.is_empty())
        .map(|o| crate::onnx::ValueInfo {
            name: o.clone(),
            dtype: None,
            shape: None,
        })
        .collect();
    let values = run(&g, inputs)?;
    Ok(g.outputs.into_iter().map(|v| v.name).zip(values).collect())
}

fn check_input(v: &crate::onnx::ValueInfo, t: &Tensor) -> Result<(), Error> {
    use crate::onnx::Dim;
    if let Some(d) = v.dtype {
        if d != t.dtype() {
            return Err(Error::Input {
                name: v.name.clone(),
                detail: format!("declared {d}, given {}", t.dtype()),
            });
        }
    }
    if let Some(shape) = &v.shape {
        let fits = shape.len() == t.shape.len()
            && shape
                .iter()
                .zip(&t.shape)
                .all(|(d, &n)| !matches!(d, Dim::Fixed(m) if *m != n));
        if !fits {
            return Err(Error::Input {
                name: v.name.clone(),
                detail: format!("declared shape {shape:?}, given {:?}", t.shape),
            });
        }
    }
    Ok(())
}
