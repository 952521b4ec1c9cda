//! Shape and data-movement ops. Each builds an index map from output element to input element
//! and applies it with [`Data::gather`], so every element type moves the same way. Ops whose
//! output size comes from a tensor's values (Expand, Tile, Pad, Range, ConstantOfShape) refuse
//! outputs above [`MAX_ELEMENTS`], so a hostile file cannot make the host allocate without bound.

use super::{norm_axis, Ctx};
use crate::onnx::{Attr, Error};
use crate::tensor::{element_count, strides, DType, Data, Tensor};

/// Largest output an op may make from values it reads (2^28 elements: 1 GiB of f32, 2 GiB of
/// the f64 accumulators some ops keep; 2^30 let a hostile conv ask for 16 GiB of tap tables and
/// 8 GiB of accumulators, which the fuzzer's 4 GiB limit caught). Real exports stay far below:
/// the shipped X-Align_all's largest node output is 1 120 000 elements, about 2^20 (`xalign
/// inspect weights/all/model.xam`).
pub const MAX_ELEMENTS: usize = 1 << 28;

pub(crate) fn checked_count(cx: &Ctx, shape: &[usize]) -> Result<usize, Error> {
    match element_count(shape) {
        Some(n) if n <= MAX_ELEMENTS => Ok(n),
        _ => Err(cx.err(format!(
            "output shape {shape:?} exceeds {MAX_ELEMENTS} elements"
        ))),
    }
}

/// Calls `f` with every multi-index of `shape` in row-major order.
pub fn for_each_index(shape: &[usize], mut f: impl FnMut(&[usize])) {
    let n = element_count(shape).unwrap_or(0);
    let mut idx = vec![0usize; shape.len()];
    for _ in 0..n {
        f(&idx);
        for ax in (0..shape.len()).rev() {
            idx[ax] += 1;
            if idx[ax] < shape[ax] {
                break;
            }
            idx[ax] = 0;
        }
    }
}

fn dims_from(cx: &Ctx, v: &[i64], what: &str) -> Result<Vec<usize>, Error> {
    v.iter()
        .map(|&d| {
            usize::try_from(d).map_err(|_| cx.err(format!("{what} has negative dimension {d}")))
        })
        .collect()
}

pub fn identity(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&[])?;
    cx.count(1, 1)?;
    Ok(cx.input(0)?.clone())
}

pub fn constant(cx: &Ctx) -> Result<Tensor, Error> {
    cx.count(0, 0)?;
    let node = cx.node;
    if node.attrs.len() != 1 {
        return Err(node.invalid_attr("value", "Constant needs exactly one value attribute"));
    }
    let (name, a) = &node.attrs[0];
    Ok(match (name.as_str(), a) {
        ("value", Attr::Tensor(t)) => t.clone(),
        ("value_float", Attr::Float(f)) => Tensor::scalar_f32(*f),
        ("value_floats", Attr::Floats(f)) => Tensor::f32(vec![f.len()], f.clone()),
        ("value_int", Attr::Int(i)) => Tensor::i64(vec![], vec![*i]),
        ("value_ints", Attr::Ints(i)) => Tensor::i64(vec![i.len()], i.clone()),
        (n, a) => {
            return Err(
                node.unsupported_attr(n, format!("a {} constant is not supported", a.kind()))
            )
        }
    })
}

fn cast_data(data: &Data, to: DType) -> Data {
    if data.dtype() == to {
        return data.clone();
    }
    if data.dtype().is_float() {
        // Float → float rounds to nearest even; float → int truncates toward zero and saturates
        // (ONNX leaves out-of-range values undefined); NaN → 0 for integers.
        Data::from_f64(to, &data.to_f64())
    } else if to.is_float() {
        match data {
            Data::U64(v) => Data::from_f64(to, &v.iter().map(|&x| x as f64).collect::<Vec<_>>()),
            Data::I64(v) => Data::from_f64(to, &v.iter().map(|&x| x as f64).collect::<Vec<_>>()),
            d => Data::from_f64(to, &d.to_f64()),
        }
    } else {
        // Integer → integer keeps the low bits (two's complement), bool is x != 0.
        match data {
            Data::U64(v) => Data::from_i64(to, &v.iter().map(|&x| x as i64).collect::<Vec<_>>()),
            d => Data::from_i64(to, &d.to_i64()),
        }
    }
}

pub fn cast(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&["to", "saturate", "round_mode"])?;
    cx.count(1, 1)?;
    let x = cx.input(0)?;
    let code = cx.node.int("to", 0)?;
    let to = DType::from_onnx(code as i32).ok_or_else(|| {
        cx.node.unsupported_attr(
            "to",
            format!(
                "cast to {} is not supported",
                crate::tensor::onnx_type_name(code as i32)
            ),
        )
    })?;
    Ok(Tensor {
        shape: x.shape.clone(),
        data: cast_data(&x.data, to),
    })
}

pub fn cast_like(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&["saturate", "round_mode"])?;
    cx.count(2, 2)?;
    let x = cx.input(0)?;
    let to = cx.input(1)?.dtype();
    Ok(Tensor {
        shape: x.shape.clone(),
        data: cast_data(&x.data, to),
    })
}

pub fn shape(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&["start", "end"])?;
    cx.count(1, 1)?;
    let x = cx.input(0)?;
    let r = x.rank() as i64;
    let clampi = |v: i64| if v < 0 { (v + r).max(0) } else { v.min(r) } as usize;
    let start = clampi(cx.node.int("start", 0)?);
    let end = clampi(cx.node.int("end", r)?);
    let dims: Vec<i64> = x.shape[start..end.max(start)]
        .iter()
        .map(|&d| d as i64)
        .collect();
    Ok(Tensor::i64(vec![dims.len()], dims))
}

pub fn size(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&[])?;
    cx.count(1, 1)?;
    Ok(Tensor::i64(vec![], vec![cx.input(0)?.len() as i64]))
}

pub fn constant_of_shape(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&["value"])?;
    cx.count(1, 1)?;
    let shape = dims_from(cx, &cx.int_list(0)?, "shape")?;
    let n = checked_count(cx, &shape)?;
    let data = match cx.node.attr("value") {
        None => Data::F32(vec![0.0; n]),
        Some(Attr::Tensor(t)) if t.len() == 1 => t.data.gather(&vec![0; n]),
        Some(_) => {
            return Err(cx
                .node
                .invalid_attr("value", "must be a one-element tensor"))
        }
    };
    Ok(Tensor { shape, data })
}

pub fn reshape(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&["allowzero"])?;
    cx.count(2, 2)?;
    let x = cx.input(0)?;
    let spec = cx.int_list(1)?;
    let allowzero = cx.node.int("allowzero", 0)? != 0;
    let mut out = Vec::with_capacity(spec.len());
    let mut infer = None;
    for (i, &d) in spec.iter().enumerate() {
        match d {
            -1 if infer.is_none() => {
                infer = Some(i);
                out.push(1);
            }
            -1 => return Err(cx.err("more than one -1 in the shape")),
            0 if !allowzero => out.push(
                *x.shape
                    .get(i)
                    .ok_or_else(|| cx.err(format!("0 at axis {i} beyond the input rank")))?,
            ),
            d if d >= 0 => out.push(d as usize),
            d => return Err(cx.err(format!("invalid dimension {d}"))),
        }
    }
    if allowzero && infer.is_some() && spec.contains(&0) {
        return Err(cx.err("allowzero with both 0 and -1 in the shape"));
    }
    if let Some(i) = infer {
        let known = element_count(&out).ok_or_else(|| cx.err("shape overflows"))?;
        if known == 0 || x.len() % known != 0 {
            return Err(cx.err(format!(
                "cannot infer -1: {} elements into {:?}",
                x.len(),
                spec
            )));
        }
        out[i] = x.len() / known;
    }
    if element_count(&out) != Some(x.len()) {
        return Err(cx.err(format!(
            "cannot reshape {:?} ({} elements) to {:?}",
            x.shape,
            x.len(),
            out
        )));
    }
    Ok(Tensor {
        shape: out,
        data: x.data.clone(),
    })
}

pub fn flatten(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&["axis"])?;
    cx.count(1, 1)?;
    let x = cx.input(0)?;
    let r = x.rank() as i64;
    let a = cx.node.int("axis", 1)?;
    if a < -r || a > r {
        return Err(cx
            .node
            .invalid_attr("axis", format!("{a} outside [-{r}, {r}]")));
    }
    let a = if a < 0 { a + r } else { a } as usize;
    let outer: usize = x.shape[..a].iter().product();
    let inner: usize = x.shape[a..].iter().product();
    Ok(Tensor {
        shape: vec![outer, inner],
        data: x.data.clone(),
    })
}

/// Axes from the attribute (older opsets) or from input 1 (newer).
fn axes_input_or_attr(cx: &Ctx, input_from: i64) -> Result<Option<Vec<i64>>, Error> {
    if cx.opset >= input_from {
        cx.node.check_attrs(&[])?;
        match cx.opt(1) {
            Some(_) => Ok(Some(cx.int_list(1)?)),
            None => Ok(None),
        }
    } else {
        cx.node.check_attrs(&["axes"])?;
        cx.node.ints("axes")
    }
}

pub fn squeeze(cx: &Ctx) -> Result<Tensor, Error> {
    cx.count(1, 2)?;
    let x = cx.input(0)?;
    let axes = axes_input_or_attr(cx, 13)?;
    let drop: Vec<usize> = match axes {
        None => (0..x.rank()).filter(|&i| x.shape[i] == 1).collect(),
        Some(a) => {
            let mut v = Vec::new();
            for &ax in &a {
                let ax = norm_axis(cx.node, ax, x.rank())?;
                if x.shape[ax] != 1 {
                    return Err(cx.err(format!("cannot squeeze axis {ax} of size {}", x.shape[ax])));
                }
                v.push(ax);
            }
            v
        }
    };
    let shape = (0..x.rank())
        .filter(|i| !drop.contains(i))
        .map(|i| x.shape[i])
        .collect();
    Ok(Tensor {
        shape,
        data: x.data.clone(),
    })
}

pub fn unsqueeze(cx: &Ctx) -> Result<Tensor, Error> {
    cx.count(1, 2)?;
    let x = cx.input(0)?;
    let axes = axes_input_or_attr(cx, 13)?.ok_or_else(|| cx.err("axes are required"))?;
    let out_rank = x.rank() + axes.len();
    let mut insert = vec![false; out_rank];
    for &a in &axes {
        let a = norm_axis(cx.node, a, out_rank)?;
        if insert[a] {
            return Err(cx.err(format!("axis {a} given twice")));
        }
        insert[a] = true;
    }
    let mut src = x.shape.iter();
    let shape = insert
        .iter()
        .map(|&ins| if ins { 1 } else { *src.next().unwrap_or(&1) })
        .collect();
    Ok(Tensor {
        shape,
        data: x.data.clone(),
    })
}

pub fn transpose(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&["perm"])?;
    cx.count(1, 1)?;
    let x = cx.input(0)?;
    let r = x.rank();
    let perm: Vec<usize> = match cx.node.ints("perm")? {
        None => (0..r).rev().collect(),
        Some(p) => {
            let mut seen = vec![false; r];
            let mut out = Vec::with_capacity(r);
            for &a in &p {
                let a = norm_axis(cx.node, a, r)?;
                if seen[a] {
                    return Err(cx
                        .node
                        .invalid_attr("perm", format!("{p:?} is not a permutation")));
                }
                seen[a] = true;
                out.push(a);
            }
            if out.len() != r {
                return Err(cx.node.invalid_attr("perm", format!("{p:?} for rank {r}")));
            }
            out
        }
    };
    let shape: Vec<usize> = perm.iter().map(|&p| x.shape[p]).collect();
    let st = strides(&x.shape);
    let mut index = Vec::with_capacity(x.len());
    for_each_index(&shape, |idx| {
        index.push(idx.iter().zip(&perm).map(|(&i, &p)| i * st[p]).sum());
    });
    Ok(Tensor {
        shape,
        data: x.data.gather(&index),
    })
}

pub fn concat(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&["axis"])?;
    let ts: Vec<&Tensor> = (0..cx.inputs.len())
        .map(|i| cx.input(i))
        .collect::<Result<_, _>>()?;
    let first = *ts
        .first()
        .ok_or_else(|| cx.err("needs at least one input"))?;
    let axis_attr = cx
        .node
        .attr("axis")
        .ok_or_else(|| cx.node.invalid_attr("axis", "required"))?;
    let Attr::Int(axis) = axis_attr else {
        return Err(cx.node.invalid_attr("axis", "must be INT"));
    };
    let r = first.rank();
    let axis = norm_axis(cx.node, *axis, r)?;
    let mut shape = first.shape.clone();
    shape[axis] = 0;
    for t in &ts {
        let same = t.rank() == r
            && (0..r).all(|i| i == axis || t.shape[i] == first.shape[i])
            && t.dtype() == first.dtype();
        if !same {
            return Err(cx.err(format!(
                "input {} {:?} does not match {} {:?} off axis {axis}",
                t.dtype(),
                t.shape,
                first.dtype(),
                first.shape
            )));
        }
        shape[axis] += t.shape[axis];
    }
    let outer: usize = first.shape[..axis].iter().product();
    let inner: usize = first.shape[axis + 1..].iter().product();
    let mut index = Vec::with_capacity(element_count(&shape).unwrap_or(0));
    let mut bases = Vec::with_capacity(ts.len());
    let mut base = 0;
    for t in &ts {
        bases.push(base);
        base += t.len();
    }
    for o in 0..outer {
        for (t, b) in ts.iter().zip(&bases) {
            let block = t.shape[axis] * inner;
            index.extend(b + o * block..b + (o + 1) * block);
        }
    }
    let parts: Vec<&Data> = ts.iter().map(|t| &t.data).collect();
    let all = Data::concat(&parts).ok_or_else(|| cx.err("input types differ"))?;
    Ok(Tensor {
        shape,
        data: all.gather(&index),
    })
}

pub fn split(cx: &Ctx) -> Result<Vec<Tensor>, Error> {
    let x = cx.input(0)?;
    let n_out = cx.node.outputs.len();
    let axis_v = cx.node.int("axis", 0)?;
    let axis = norm_axis(cx.node, axis_v, x.rank())?;
    let dim = x.shape[axis];
    let sizes: Vec<usize> = if cx.opset >= 13 {
        if cx.opset >= 18 {
            cx.node.check_attrs(&["axis", "num_outputs"])?;
        } else {
            cx.node.check_attrs(&["axis"])?;
        }
        match cx.opt(1) {
            Some(_) => dims_from(cx, &cx.int_list(1)?, "split")?,
            None => {
                let parts = match cx.node.attr("num_outputs") {
                    Some(_) => cx.node.int("num_outputs", 0)? as usize,
                    None => n_out,
                };
                if parts == 0 || parts != n_out {
                    return Err(cx.node.invalid_attr(
                        "num_outputs",
                        format!("{parts} parts for {n_out} outputs"),
                    ));
                }
                if cx.node.attr("num_outputs").is_some() {
                    // Opset 18: ceil-sized chunks, the last one smaller.
                    let chunk = dim.div_ceil(parts);
                    (0..parts)
                        .map(|i| chunk.min(dim.saturating_sub(i * chunk)))
                        .collect()
                } else {
                    if dim % parts != 0 {
                        return Err(
                            cx.err(format!("{dim} does not split into {parts} equal parts"))
                        );
                    }
                    vec![dim / parts; parts]
                }
            }
        }
    } else {
        cx.node.check_attrs(&["axis", "split"])?;
        match cx.node.ints("split")? {
            Some(s) => dims_from(cx, &s, "split")?,
            None => {
                if n_out == 0 || dim % n_out != 0 {
                    return Err(cx.err(format!("{dim} does not split into {n_out} equal parts")));
                }
                vec![dim / n_out; n_out]
            }
        }
    };
    if sizes.iter().sum::<usize>() != dim || sizes.len() != n_out {
        return Err(cx.err(format!(
            "split {sizes:?} does not cover dimension {dim} with {n_out} outputs"
        )));
    }
    let outer: usize = x.shape[..axis].iter().product();
    let inner: usize = x.shape[axis + 1..].iter().product();
    let mut start = 0;
    let mut outs = Vec::with_capacity(n_out);
    for &s in &sizes {
        let mut index = Vec::with_capacity(outer * s * inner);
        for o in 0..outer {
            let base = (o * dim + start) * inner;
            index.extend(base..base + s * inner);
        }
        let mut shape = x.shape.clone();
        shape[axis] = s;
        outs.push(Tensor {
            shape,
            data: x.data.gather(&index),
        });
        start += s;
    }
    Ok(outs)
}

pub fn slice(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&[])?;
    cx.count(3, 5)?;
    let x = cx.input(0)?;
    let r = x.rank();
    let starts = cx.int_list(1)?;
    let ends = cx.int_list(2)?;
    let axes = match cx.opt(3) {
        Some(_) => cx.int_list(3)?,
        None => (0..starts.len() as i64).collect(),
    };
    let steps = match cx.opt(4) {
        Some(_) => cx.int_list(4)?,
        None => vec![1; starts.len()],
    };
    if ends.len() != starts.len() || axes.len() != starts.len() || steps.len() != starts.len() {
        return Err(cx.err("starts, ends, axes and steps differ in length"));
    }
    // Per axis: first index, step and count.
    let mut first = vec![0i64; r];
    let mut step = vec![1i64; r];
    let mut count: Vec<usize> = x.shape.clone();
    let mut seen = vec![false; r];
    for k in 0..starts.len() {
        let a = norm_axis(cx.node, axes[k], r)?;
        if seen[a] {
            return Err(cx.err(format!("axis {a} sliced twice")));
        }
        seen[a] = true;
        let d = x.shape[a] as i64;
        let s = steps[k];
        if s == 0 {
            return Err(cx.err("step 0"));
        }
        let norm = |v: i64| if v < 0 { v.saturating_add(d) } else { v };
        let (b, e) = (norm(starts[k]), norm(ends[k]));
        let (b, e) = if s > 0 {
            (b.clamp(0, d), e.clamp(0, d))
        } else {
            (b.clamp(0, d - 1), e.clamp(-1, d - 1))
        };
        let n = if s > 0 {
            if e > b {
                (e - b + s - 1) / s
            } else {
                0
            }
        } else if b > e {
            (b - e + (-s) - 1) / (-s)
        } else {
            0
        };
        first[a] = b;
        step[a] = s;
        count[a] = n as usize;
    }
    let st = strides(&x.shape);
    let mut index = Vec::with_capacity(element_count(&count).unwrap_or(0));
    for_each_index(&count, |idx| {
        let mut flat = 0i64;
        for ax in 0..r {
            flat += (first[ax] + idx[ax] as i64 * step[ax]) * st[ax] as i64;
        }
        index.push(flat as usize);
    });
    Ok(Tensor {
        shape: count,
        data: x.data.gather(&index),
    })
}

pub fn expand(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&[])?;
    cx.count(2, 2)?;
    let x = cx.input(0)?;
    let target = dims_from(cx, &cx.int_list(1)?, "shape")?;
    let shape = crate::tensor::broadcast_shapes(&x.shape, &target)
        .ok_or_else(|| cx.err(format!("{:?} does not broadcast to {:?}", x.shape, target)))?;
    checked_count(cx, &shape)?;
    let index = crate::tensor::broadcast_index(&x.shape, &shape);
    Ok(Tensor {
        shape,
        data: x.data.gather(&index),
    })
}

pub fn tile(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&[])?;
    cx.count(2, 2)?;
    let x = cx.input(0)?;
    let reps = dims_from(cx, &cx.int_list(1)?, "repeats")?;
    if reps.len() != x.rank() {
        return Err(cx.err("repeats must have one entry per axis"));
    }
    let shape: Vec<usize> = x
        .shape
        .iter()
        .zip(&reps)
        .map(|(&d, &r)| d.saturating_mul(r))
        .collect();
    checked_count(cx, &shape)?;
    let st = strides(&x.shape);
    let mut index = Vec::new();
    for_each_index(&shape, |idx| {
        index.push(
            idx.iter()
                .enumerate()
                .map(|(a, &i)| (i % x.shape[a]) * st[a])
                .sum(),
        );
    });
    Ok(Tensor {
        shape,
        data: x.data.gather(&index),
    })
}

pub fn gather(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&["axis"])?;
    cx.count(2, 2)?;
    let x = cx.input(0)?;
    let ind = cx.input(1)?;
    if !matches!(ind.dtype(), DType::I64 | DType::I32) {
        return Err(cx.err("indices must be int32 or int64"));
    }
    let axis = norm_axis(cx.node, cx.node.int("axis", 0)?, x.rank())?;
    let d = x.shape[axis] as i64;
    let indices: Vec<usize> = ind
        .data
        .to_i64()
        .iter()
        .map(|&i| {
            let j = if i < 0 { i + d } else { i };
            if (0..d).contains(&j) {
                Ok(j as usize)
            } else {
                Err(cx.err(format!("index {i} out of range for axis of size {d}")))
            }
        })
        .collect::<Result<_, _>>()?;
    let outer: usize = x.shape[..axis].iter().product();
    let inner: usize = x.shape[axis + 1..].iter().product();
    let mut shape = x.shape[..axis].to_vec();
    shape.extend_from_slice(&ind.shape);
    shape.extend_from_slice(&x.shape[axis + 1..]);
    let mut index = Vec::with_capacity(outer * indices.len() * inner);
    for o in 0..outer {
        for &j in &indices {
            let base = (o * x.shape[axis] + j) * inner;
            index.extend(base..base + inner);
        }
    }
    Ok(Tensor {
        shape,
        data: x.data.gather(&index),
    })
}

pub fn pad(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&["mode"])?;
    cx.count(2, 4)?;
    let x = cx.input(0)?;
    let r = x.rank();
    let pads = cx.int_list(1)?;
    let axes: Vec<usize> = match cx.opt(3) {
        Some(_) => cx
            .int_list(3)?
            .iter()
            .map(|&a| norm_axis(cx.node, a, r))
            .collect::<Result<_, _>>()?,
        None => (0..r).collect(),
    };
    if pads.len() != 2 * axes.len() {
        return Err(cx.err(format!("{} pads for {} axes", pads.len(), axes.len())));
    }
    let mut before = vec![0i64; r];
    let mut after = vec![0i64; r];
    for (k, &a) in axes.iter().enumerate() {
        before[a] = pads[k];
        after[a] = pads[k + axes.len()];
    }
    let fill = match cx.opt(2) {
        Some(t) if t.len() == 1 => t.data.to_f64()[0],
        Some(t) if t.is_empty() => 0.0,
        Some(_) => return Err(cx.err("constant_value must hold one element")),
        None => 0.0,
    };
    let mode = cx.node.string("mode", "constant")?;
    if !["constant", "edge", "reflect", "wrap"].contains(&mode.as_str()) {
        return Err(cx.node.unsupported_attr("mode", format!("'{mode}'")));
    }
    let mut shape = Vec::with_capacity(r);
    for a in 0..r {
        let d = x.shape[a] as i64 + before[a] + after[a];
        if d < 0 {
            return Err(cx.err(format!("padding makes axis {a} negative")));
        }
        shape.push(d as usize);
    }
    checked_count(cx, &shape)?;
    if mode != "constant" && x.shape.iter().zip(&shape).any(|(&d, &o)| d == 0 && o > 0) {
        return Err(cx.err(format!("{mode} padding of an empty axis")));
    }
    let st = strides(&x.shape);
    let mut index = Vec::new();
    for_each_index(&shape, |idx| {
        let mut flat = Some(0usize);
        for a in 0..r {
            let d = x.shape[a] as i64;
            let mut i = idx[a] as i64 - before[a];
            if !(0..d).contains(&i) {
                i = match mode.as_str() {
                    "edge" => i.clamp(0, d - 1),
                    "reflect" if d > 1 => {
                        let period = 2 * (d - 1);
                        let m = i.rem_euclid(period);
                        if m < d {
                            m
                        } else {
                            period - m
                        }
                    }
                    "reflect" => 0,
                    "wrap" => i.rem_euclid(d),
                    _ => {
                        flat = None;
                        break;
                    }
                };
            }
            if let Some(f) = flat.as_mut() {
                *f += i as usize * st[a];
            }
        }
        index.push(flat);
    });
    Ok(Tensor {
        shape,
        data: x.data.gather_or(&index, fill),
    })
}

pub fn range(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&[])?;
    cx.count(3, 3)?;
    let (s, l, d) = (cx.input(0)?, cx.input(1)?, cx.input(2)?);
    if s.len() != 1 || l.len() != 1 || d.len() != 1 {
        return Err(cx.err("start, limit and delta must be scalars"));
    }
    let dtype = s.dtype();
    let (start, limit, delta) = (s.data.to_f64()[0], l.data.to_f64()[0], d.data.to_f64()[0]);
    if delta == 0.0 || !delta.is_finite() {
        return Err(cx.err("delta must be finite and non-zero"));
    }
    let n = ((limit - start) / delta).ceil().max(0.0);
    if n.is_nan() || n > MAX_ELEMENTS as f64 {
        return Err(cx.err("range too long"));
    }
    let v: Vec<f64> = (0..n as usize).map(|i| start + i as f64 * delta).collect();
    Ok(Tensor {
        shape: vec![v.len()],
        data: Data::from_f64(dtype, &v),
    })
}
