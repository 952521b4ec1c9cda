//! Reduce* ops. Axes come from the attribute before opset 18 (13 for ReduceSum) and from input 1
//! after. An empty reduction yields the op's identity (0 for sums, 1 for products, ∓inf for
//! max/min, NaN for the mean). Values compute in f64 (integers exact up to 2^53).

use super::{norm_axis, Ctx};
use crate::onnx::Error;
use crate::reference::ops::shape::for_each_index;
use crate::tensor::{strides, Data, Tensor};

pub fn reduce(cx: &Ctx) -> Result<Tensor, Error> {
    let op = cx.node.op.as_str();
    // ReduceLogSumExp sums exp(x) directly: fine for a referee in f64 (overflows past x ≈ 709).
    let axes_as_input = cx.opset >= if op == "ReduceSum" { 13 } else { 18 };
    let x = cx.input(0)?;
    let r = x.rank();
    let (axes, noop_empty) = if axes_as_input {
        cx.node.check_attrs(&["keepdims", "noop_with_empty_axes"])?;
        cx.count(1, 2)?;
        let axes = match cx.opt(1) {
            Some(_) => cx.int_list(1)?,
            None => vec![],
        };
        (axes, cx.node.int("noop_with_empty_axes", 0)? != 0)
    } else {
        cx.node.check_attrs(&["keepdims", "axes"])?;
        cx.count(1, 1)?;
        (cx.node.ints("axes")?.unwrap_or_default(), false)
    };
    let keep = cx.node.int("keepdims", 1)? != 0;
    if axes.is_empty() && noop_empty {
        return Ok(x.clone());
    }
    let mut reduced = vec![axes.is_empty(); r];
    for &a in &axes {
        reduced[norm_axis(cx.node, a, r)?] = true;
    }
    let out_full: Vec<usize> = (0..r)
        .map(|a| if reduced[a] { 1 } else { x.shape[a] })
        .collect();
    let n_out: usize = out_full.iter().product();
    let out_st = strides(&out_full);
    let v = x.data.to_f64();
    let bool_input = x.dtype() == crate::tensor::DType::Bool;
    let init = match op {
        "ReduceProd" => 1.0,
        // Boolean identities: max over nothing is false, min over nothing is true.
        "ReduceMax" if bool_input => 0.0,
        "ReduceMin" if bool_input => 1.0,
        "ReduceMax" => f64::NEG_INFINITY,
        "ReduceMin" => f64::INFINITY,
        _ => 0.0,
    };
    let mut acc = vec![init; n_out];
    let mut k = 0usize;
    for_each_index(&x.shape, |idx| {
        let o: usize = (0..r)
            .map(|a| if reduced[a] { 0 } else { idx[a] * out_st[a] })
            .sum();
        let e = v[k];
        k += 1;
        let s = &mut acc[o];
        *s = match op {
            "ReduceProd" => *s * e,
            "ReduceMax" if e.is_nan() || s.is_nan() => f64::NAN,
            "ReduceMax" => s.max(e),
            "ReduceMin" if e.is_nan() || s.is_nan() => f64::NAN,
            "ReduceMin" => s.min(e),
            "ReduceL2" | "ReduceSumSquare" => *s + e * e,
            "ReduceL1" => *s + e.abs(),
            "ReduceLogSumExp" => *s + e.exp(),
            _ => *s + e,
        };
    });
    let count: usize = (0..r).filter(|&a| reduced[a]).map(|a| x.shape[a]).product();
    match op {
        "ReduceMean" => acc.iter_mut().for_each(|s| *s /= count as f64),
        "ReduceL2" => acc.iter_mut().for_each(|s| *s = s.sqrt()),
        "ReduceLogSum" | "ReduceLogSumExp" => acc.iter_mut().for_each(|s| *s = s.ln()),
        _ => {}
    }
    let shape = if keep {
        out_full
    } else {
        (0..r)
            .filter(|&a| !reduced[a])
            .map(|a| x.shape[a])
            .collect()
    };
    Ok(Tensor {
        shape,
        data: Data::from_f64(x.dtype(), &acc),
    })
}
