//! The f32 reference engine: runs a [`Graph`] node by node on host tensors. It is the referee of
//! the int8 kernels and the engine that calibrates them, so it is written for exactness first:
//! every float op computes in f64 and rounds once to the tensor's type. Its dense products (conv,
//! transposed and deformable conv, MatMul, Gemm, Einsum contractions) are f64 GEMMs through faer
//! ([`ops::gemm`]), so that calibration and every f32 column run at GEMM speed; everything else
//! is plain loops. It shares no code with the int8 core it judges.
//!
//! Values are dropped after their last reader, so peak memory is the live set, not the graph;
//! the live set is capped ([`set_memory_limit`], 4 GiB by default) with a typed error.

pub mod lss;
pub mod ops;
pub mod pillars;

pub use ops::gemm::{set_threads, threads};

use std::sync::atomic::{AtomicUsize, Ordering};

/// The default of [`set_memory_limit`]: 4 GiB of live values, a sixth of the machines this runs
/// on and over 60 times what the shipped model's calibration keeps alive (under 64 MiB:
/// `xalign --max-memory 64 compile weights/all/manifest.toml …` passes). One op's own working
/// copies come on top, bounded per op by `ops::shape::MAX_ELEMENTS`.
pub const DEFAULT_MEMORY_LIMIT: usize = 4 << 30;

static MEMORY_LIMIT: AtomicUsize = AtomicUsize::new(DEFAULT_MEMORY_LIMIT);

/// Sets the most bytes the values alive at once may hold in every later [`run`] (graph
/// inputs and computed values; initializers are the model's own and not counted). A node whose
/// outputs would take the live set past it ends the run with [`Error::Memory`].
pub fn set_memory_limit(bytes: usize) {
    MEMORY_LIMIT.store(bytes, Ordering::Relaxed);
}

/// The limit [`set_memory_limit`] last set.
pub fn memory_limit() -> usize {
    MEMORY_LIMIT.load(Ordering::Relaxed)
}

thread_local! {
    /// The op times of the runs on this thread while [`with_op_times`] records.
    static OP_TIMES: std::cell::RefCell<Option<Vec<(String, f64)>>> =
        const { std::cell::RefCell::new(None) };
}

/// Runs `body` and returns, beside its result, the op type and wall time (ms) of every node
/// that [`run`] executed on this thread meanwhile, in order (`xalign profile --manifest`).
pub fn with_op_times<R>(body: impl FnOnce() -> R) -> (R, Vec<(String, f64)>) {
    let outer = OP_TIMES.with(|t| t.borrow_mut().replace(Vec::new()));
    let r = body();
    let times = OP_TIMES.with(|t| std::mem::replace(&mut *t.borrow_mut(), outer));
    (r, times.unwrap_or_default())
}

fn bytes_of(t: &Tensor) -> usize {
    t.len().saturating_mul(t.dtype().size())
}

use crate::onnx::{Error, Graph};
use crate::tensor::Tensor;
use std::collections::HashMap;

/// Runs `graph` on `inputs` (by graph input name) and returns the graph outputs in order.
///
/// Every declared graph input must be given, with the declared element type and, where the
/// graph fixes a dimension, that dimension. Extra inputs are an error (a misspelt name would
/// otherwise be silently ignored). An initializer may be overridden by an input of the same name.
pub fn run(graph: &Graph, inputs: &[(String, Tensor)]) -> Result<Vec<Tensor>, Error> {
    run_within(graph, inputs, memory_limit())
}

/// [`run`] with its own cap on the live values' bytes instead of [`memory_limit`].
pub fn run_within(
    graph: &Graph,
    inputs: &[(String, Tensor)],
    limit: usize,
) -> Result<Vec<Tensor>, Error> {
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

    let mut live: usize = values.values().map(bytes_of).sum();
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
        let started = std::time::Instant::now();
        let outs = ops::run(node, graph.opset, &args)?;
        OP_TIMES.with(|t| {
            if let Some(times) = t.borrow_mut().as_mut() {
                times.push((node.op.clone(), started.elapsed().as_secs_f64() * 1e3));
            }
        });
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
                    if let Some(t) = values.remove(name.as_str()) {
                        live -= bytes_of(&t);
                    }
                }
            }
        }
        for (name, t) in node.outputs.iter().zip(outs) {
            if !name.is_empty() && remaining.get(name.as_str()).copied().unwrap_or(0) > 0 {
                live = live.saturating_add(bytes_of(&t));
                if live > limit {
                    return Err(Error::Memory {
                        node: node.name.clone(),
                        op: node.op.clone(),
                        live_bytes: live,
                        limit,
                    });
                }
                if let Some(old) = values.insert(name.as_str(), t) {
                    live -= bytes_of(&old);
                }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::onnx::{Node, ValueInfo};

    fn add(a: &str, b: &str, out: &str) -> Node {
        Node {
            name: out.into(),
            op: "Add".into(),
            domain: String::new(),
            inputs: vec![a.into(), b.into()],
            outputs: vec![out.into()],
            attrs: Default::default(),
        }
    }

    /// A chain that keeps its intermediates alive (each read again at the end) grows the live
    /// set by 4 MiB per node; a 10 MiB cap stops it at the node that would pass it, by name,
    /// and the same graph runs under the default cap.
    #[test]
    fn the_live_set_is_capped_with_a_typed_error() {
        let x = Tensor::f32(vec![1024, 1024], vec![1.0; 1 << 20]);
        let g = Graph {
            name: "chain".into(),
            opset: 17,
            inputs: vec![ValueInfo {
                name: "x".into(),
                dtype: None,
                shape: None,
            }],
            outputs: vec![ValueInfo {
                name: "e".into(),
                dtype: None,
                shape: None,
            }],
            initializers: Default::default(),
            nodes: vec![
                add("x", "x", "a"),
                add("a", "x", "b"),
                add("b", "a", "c"),
                add("c", "b", "d"),
                add("d", "x", "e"),
            ],
        };
        let ins = [("x".to_string(), x)];
        match run_within(&g, &ins, 10 << 20) {
            Err(Error::Memory {
                node, live_bytes, ..
            }) => {
                assert_eq!(node, "b");
                assert_eq!(live_bytes, 12 << 20);
            }
            other => panic!("{other:?}"),
        }
        let out = run_within(&g, &ins, DEFAULT_MEMORY_LIMIT).unwrap();
        // a = 2, b = 3, c = 5, d = 8, e = 9.
        assert!(out[0].as_f32().unwrap().iter().all(|&v| v == 9.0));
    }
}
