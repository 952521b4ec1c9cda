//! Index-driven ops: ArgMax/ArgMin, TopK, CumSum, Trilu, OneHot, EyeLike, NonZero, Dropout (as
//! inference), DepthToSpace/SpaceToDepth, GatherElements, GatherND, ScatterND, ScatterElements.
//! Every index read from a tensor is range-checked (negative indices count from the end where the
//! spec allows them); an out-of-range index is an error, never an out-of-bounds read.

use super::shape::{checked_count, for_each_index};
use super::{norm_axis, Ctx};
use crate::onnx::Error;
use crate::tensor::{strides, DType, Data, Tensor};

fn index_in(cx: &Ctx, i: i64, d: usize) -> Result<usize, Error> {
    let j = if i < 0 { i + d as i64 } else { i };
    if j < 0 || j >= d as i64 {
        return Err(cx.err(format!("index {i} out of range for axis of size {d}")));
    }
    Ok(j as usize)
}

fn indices_of(cx: &Ctx, i: usize) -> Result<Vec<i64>, Error> {
    let t = cx.input(i)?;
    if !matches!(t.dtype(), DType::I64 | DType::I32) {
        return Err(cx.err(format!("input {i} must hold int32 or int64 indices")));
    }
    Ok(t.data.to_i64())
}

/// (outer, dim, inner) around `axis`.
fn split_at(shape: &[usize], axis: usize) -> (usize, usize, usize) {
    (
        shape[..axis].iter().product(),
        shape[axis],
        shape[axis + 1..].iter().product(),
    )
}

pub fn arg_extreme(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node
        .check_attrs(&["axis", "keepdims", "select_last_index"])?;
    cx.count(1, 1)?;
    let x = cx.input(0)?;
    let axis = norm_axis(cx.node, cx.node.int("axis", 0)?, x.rank())?;
    let keep = cx.node.int("keepdims", 1)? != 0;
    let last = cx.node.int("select_last_index", 0)? != 0;
    let max = cx.node.op == "ArgMax";
    let (outer, dim, inner) = split_at(&x.shape, axis);
    if dim == 0 {
        return Err(cx.err("ArgMax/ArgMin over an empty axis"));
    }
    let v = x.data.to_f64();
    let mut out = Vec::with_capacity(outer * inner);
    for o in 0..outer {
        for i in 0..inner {
            let mut best = 0usize;
            for k in 1..dim {
                let (a, b) = (
                    v[(o * dim + k) * inner + i],
                    v[(o * dim + best) * inner + i],
                );
                let better = if max { a > b } else { a < b };
                if better || (last && a == b) {
                    best = k;
                }
            }
            out.push(best as i64);
        }
    }
    let mut shape = x.shape.clone();
    if keep {
        shape[axis] = 1;
    } else {
        shape.remove(axis);
    }
    Ok(Tensor::i64(shape, out))
}

pub fn topk(cx: &Ctx) -> Result<Vec<Tensor>, Error> {
    cx.node.check_attrs(&["axis", "largest", "sorted"])?;
    cx.count(2, 2)?;
    let x = cx.input(0)?;
    let k = cx.int_list(1)?;
    if k.len() != 1 {
        return Err(cx.err("K must hold one value"));
    }
    let axis = norm_axis(cx.node, cx.node.int("axis", -1)?, x.rank())?;
    let (outer, dim, inner) = split_at(&x.shape, axis);
    let k = usize::try_from(k[0])
        .ok()
        .filter(|&k| k <= dim)
        .ok_or_else(|| cx.err(format!("K = {} outside 0..={dim}", k[0])))?;
    let largest = cx.node.int("largest", 1)? != 0;
    let v = x.data.to_f64();
    let mut vals = Vec::with_capacity(outer * k * inner);
    let mut idxs = vec![0i64; outer * k * inner];
    let mut src = vec![0usize; outer * k * inner];
    for o in 0..outer {
        for i in 0..inner {
            let mut order: Vec<usize> = (0..dim).collect();
            // Ties keep the lower index first, as the spec requires.
            order.sort_by(|&a, &b| {
                let (p, q) = (v[(o * dim + a) * inner + i], v[(o * dim + b) * inner + i]);
                let c = if largest {
                    q.total_cmp(&p)
                } else {
                    p.total_cmp(&q)
                };
                c.then(a.cmp(&b))
            });
            for (r, &j) in order.iter().take(k).enumerate() {
                idxs[(o * k + r) * inner + i] = j as i64;
                src[(o * k + r) * inner + i] = (o * dim + j) * inner + i;
            }
        }
    }
    vals.extend(src.iter().copied());
    let mut shape = x.shape.clone();
    shape[axis] = k;
    Ok(vec![
        Tensor {
            shape: shape.clone(),
            data: x.data.gather(&vals),
        },
        Tensor::i64(shape, idxs),
    ])
}

pub fn cumsum(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&["exclusive", "reverse"])?;
    cx.count(2, 2)?;
    let x = cx.input(0)?;
    let a = cx.input(1)?;
    if a.len() != 1 || !matches!(a.dtype(), DType::I64 | DType::I32) {
        return Err(cx.err("axis must be one int32/int64 value"));
    }
    let axis = norm_axis(cx.node, a.data.to_i64()[0], x.rank())?;
    let exclusive = cx.node.int("exclusive", 0)? != 0;
    let reverse = cx.node.int("reverse", 0)? != 0;
    let (outer, dim, inner) = split_at(&x.shape, axis);
    let v = x.data.to_f64();
    let mut out = vec![0.0; v.len()];
    for o in 0..outer {
        for i in 0..inner {
            let mut acc = 0.0;
            for step in 0..dim {
                let k = if reverse { dim - 1 - step } else { step };
                let at = (o * dim + k) * inner + i;
                if exclusive {
                    out[at] = acc;
                    acc += v[at];
                } else {
                    acc += v[at];
                    out[at] = acc;
                }
            }
        }
    }
    Ok(Tensor {
        shape: x.shape.clone(),
        data: Data::from_f64(x.dtype(), &out),
    })
}

pub fn trilu(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&["upper"])?;
    cx.count(1, 2)?;
    let x = cx.input(0)?;
    if x.rank() < 2 {
        return Err(cx.err("Trilu needs rank ≥ 2"));
    }
    let k = match cx.opt(1) {
        Some(t) if t.len() == 1 => t.data.to_i64()[0],
        Some(_) => return Err(cx.err("k must hold one value")),
        None => 0,
    };
    let upper = cx.node.int("upper", 1)? != 0;
    let (r, c) = (x.shape[x.rank() - 2], x.shape[x.rank() - 1]);
    let index: Vec<Option<usize>> = (0..x.len())
        .map(|f| {
            let (i, j) = (((f / c) % r.max(1)) as i64, (f % c.max(1)) as i64);
            let keep = if upper { j - i >= k } else { j - i <= k };
            keep.then_some(f)
        })
        .collect();
    Ok(Tensor {
        shape: x.shape.clone(),
        data: x.data.gather_or(&index, 0.0),
    })
}

pub fn one_hot(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&["axis"])?;
    cx.count(3, 3)?;
    let ind = cx.input(0)?;
    let depth = cx.input(1)?;
    let values = cx.input(2)?;
    if depth.len() != 1 || values.len() != 2 {
        return Err(cx.err("depth must hold one value and values two"));
    }
    let d = depth.data.to_f64()[0];
    if !(d >= 1.0 && d <= (1u64 << 31) as f64) {
        return Err(cx.err(format!("depth {d} must be ≥ 1")));
    }
    let d = d as usize;
    let r = ind.rank() + 1;
    let axis = norm_axis(cx.node, cx.node.int("axis", -1)?, r)?;
    let mut shape = ind.shape.clone();
    shape.insert(axis, d);
    checked_count(cx, &shape)?;
    let iv = ind.data.to_f64();
    let (outer, inner) = (
        ind.shape[..axis].iter().product::<usize>(),
        ind.shape[axis..].iter().product::<usize>(),
    );
    let mut index = Vec::with_capacity(outer * d * inner);
    for o in 0..outer {
        for k in 0..d {
            for i in 0..inner {
                let mut v = iv[o * inner + i] as i64;
                if v < 0 {
                    v += d as i64;
                }
                index.push(if v == k as i64 { 1 } else { 0 });
            }
        }
    }
    Ok(Tensor {
        shape,
        data: values.data.gather(&index),
    })
}

pub fn eye_like(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&["dtype", "k"])?;
    cx.count(1, 1)?;
    let x = cx.input(0)?;
    if x.rank() != 2 {
        return Err(cx.err("EyeLike needs a 2-D input"));
    }
    let dtype = match cx.node.attr("dtype") {
        None => x.dtype(),
        Some(_) => {
            let code = cx.node.int("dtype", 1)?;
            DType::from_onnx(code as i32)
                .ok_or_else(|| cx.node.unsupported_attr("dtype", format!("{code}")))?
        }
    };
    let k = cx.node.int("k", 0)?;
    let (r, c) = (x.shape[0], x.shape[1]);
    let v: Vec<f64> = (0..r * c)
        .map(|f| ((f % c) as i64 - (f / c) as i64 == k) as u8 as f64)
        .collect();
    Ok(Tensor {
        shape: x.shape.clone(),
        data: Data::from_f64(dtype, &v),
    })
}

pub fn non_zero(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&[])?;
    cx.count(1, 1)?;
    let x = cx.input(0)?;
    let v = x.data.to_f64();
    let mut hits: Vec<Vec<usize>> = Vec::new();
    let mut k = 0;
    for_each_index(&x.shape, |idx| {
        if v[k] != 0.0 {
            hits.push(idx.to_vec());
        }
        k += 1;
    });
    let r = x.rank();
    let mut out = vec![0i64; r * hits.len()];
    for (j, h) in hits.iter().enumerate() {
        for a in 0..r {
            out[a * hits.len() + j] = h[a] as i64;
        }
    }
    Ok(Tensor::i64(vec![r, hits.len()], out))
}

/// Dropout at inference (or with ratio 0): the identity, and an all-true mask if asked for.
/// Training mode with a non-zero ratio is random and refused.
pub fn dropout(cx: &Ctx) -> Result<Vec<Tensor>, Error> {
    cx.node.check_attrs(&["seed"])?;
    cx.count(1, 3)?;
    let x = cx.input(0)?;
    let ratio = match cx.opt(1) {
        Some(t) if t.len() == 1 => t.data.to_f64()[0],
        Some(_) => return Err(cx.err("ratio must hold one value")),
        None => 0.5,
    };
    if let Some(t) = cx.opt(2) {
        if t.data.to_f64().first().copied().unwrap_or(0.0) != 0.0 && ratio != 0.0 {
            return Err(cx.node.unsupported_attr(
                "training_mode",
                "training-mode Dropout is random; export the model in eval mode",
            ));
        }
    }
    Ok(vec![
        x.clone(),
        Tensor {
            shape: x.shape.clone(),
            data: Data::Bool(vec![true; x.len()]),
        },
    ])
}

pub fn depth_space(cx: &Ctx) -> Result<Tensor, Error> {
    let to_space = cx.node.op == "DepthToSpace";
    cx.node.check_attrs(&["blocksize", "mode"])?;
    // DCR (the default) orders the moved blocks depth-column-row, CRD column-row-depth;
    // SpaceToDepth takes `mode` from opset 28.
    let crd = match cx.node.string("mode", "DCR")?.as_str() {
        "DCR" => false,
        "CRD" => true,
        m => return Err(cx.node.invalid_attr("mode", format!("'{m}'"))),
    };
    cx.count(1, 1)?;
    let x = cx.input(0)?;
    if x.rank() != 4 {
        return Err(cx.err("needs NCHW input"));
    }
    let b = cx.node.int("blocksize", 0)?;
    if b < 1 {
        return Err(cx.node.invalid_attr("blocksize", format!("{b}")));
    }
    let b = b as usize;
    let (n, c, h, w) = (x.shape[0], x.shape[1], x.shape[2], x.shape[3]);
    let st = strides(&x.shape);
    let mut index = Vec::with_capacity(x.len());
    let shape;
    if to_space {
        if c % (b * b) != 0 {
            return Err(cx.err(format!("{c} channels are not a multiple of {b}²")));
        }
        let oc = c / (b * b);
        shape = vec![n, oc, h * b, w * b];
        for_each_index(&shape, |o| {
            let (ch, y, xx) = (o[1], o[2], o[3]);
            let (by, bx) = (y % b, xx % b);
            let ic = if crd {
                ch * b * b + by * b + bx
            } else {
                (by * b + bx) * oc + ch
            };
            index.push(o[0] * st[0] + ic * st[1] + (y / b) * st[2] + (xx / b) * st[3]);
        });
    } else {
        if h % b != 0 || w % b != 0 {
            return Err(cx.err(format!("{h}×{w} is not a multiple of {b}")));
        }
        shape = vec![n, c * b * b, h / b, w / b];
        for_each_index(&shape, |o| {
            let (oc, y, xx) = (o[1], o[2], o[3]);
            let (blk, ch) = if crd {
                (oc % (b * b), oc / (b * b))
            } else {
                (oc / c, oc % c)
            };
            let (by, bx) = (blk / b, blk % b);
            index.push(o[0] * st[0] + ch * st[1] + (y * b + by) * st[2] + (xx * b + bx) * st[3]);
        });
    }
    Ok(Tensor {
        shape,
        data: x.data.gather(&index),
    })
}

pub fn gather_elements(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&["axis"])?;
    cx.count(2, 2)?;
    let (x, ind) = (cx.input(0)?, cx.input(1)?);
    if ind.rank() != x.rank() {
        return Err(cx.err("indices must have the rank of the data"));
    }
    let axis = norm_axis(cx.node, cx.node.int("axis", 0)?, x.rank())?;
    let iv = indices_of(cx, 1)?;
    let st = strides(&x.shape);
    let mut index = Vec::with_capacity(ind.len());
    let mut k = 0;
    let mut err = None;
    for_each_index(&ind.shape, |idx| {
        let mut flat = 0;
        for a in 0..idx.len() {
            let p = if a == axis {
                match index_in(cx, iv[k], x.shape[a]) {
                    Ok(p) => p,
                    Err(e) => {
                        err.get_or_insert(e);
                        0
                    }
                }
            } else if idx[a] < x.shape[a] {
                idx[a]
            } else {
                err.get_or_insert(cx.err("indices exceed the data off the gather axis"));
                0
            };
            flat += p * st[a];
        }
        index.push(flat);
        k += 1;
    });
    if let Some(e) = err {
        return Err(e);
    }
    Ok(Tensor {
        shape: ind.shape.clone(),
        data: x.data.gather(&index),
    })
}

/// Flat offsets of GatherND/ScatterND index tuples (batch_dims leading axes shared).
fn nd_offsets(
    cx: &Ctx,
    data: &[usize],
    ind_shape: &[usize],
    iv: &[i64],
    batch_dims: usize,
) -> Result<(Vec<usize>, usize), Error> {
    let q = ind_shape.len();
    let last = *ind_shape
        .last()
        .ok_or_else(|| cx.err("indices need rank ≥ 1"))?;
    if batch_dims >= q
        || batch_dims + last > data.len()
        || data[..batch_dims] != ind_shape[..batch_dims]
    {
        return Err(cx.err(format!(
            "indices {ind_shape:?} do not address data {data:?} with batch_dims {batch_dims}"
        )));
    }
    let st = strides(data);
    let slice: usize = data[batch_dims + last..].iter().product();
    let tuples = iv.len() / last.max(1);
    let per_batch = tuples / ind_shape[..batch_dims].iter().product::<usize>().max(1);
    let mut offs = Vec::with_capacity(tuples);
    for t in 0..tuples {
        let b = t / per_batch.max(1);
        // Row-major batch index → offset of that batch in the data.
        let mut off = 0;
        let mut rem = b;
        for a in (0..batch_dims).rev() {
            off += (rem % data[a]) * st[a];
            rem /= data[a];
        }
        for j in 0..last {
            let a = batch_dims + j;
            off += index_in(cx, iv[t * last + j], data[a])? * st[a];
        }
        offs.push(off);
    }
    Ok((offs, slice))
}

pub fn gather_nd(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&["batch_dims"])?;
    cx.count(2, 2)?;
    let (x, ind) = (cx.input(0)?, cx.input(1)?);
    let bd = cx.node.int("batch_dims", 0)?.max(0) as usize;
    let iv = indices_of(cx, 1)?;
    let (offs, slice) = nd_offsets(cx, &x.shape, &ind.shape, &iv, bd)?;
    let last = ind.shape[ind.rank() - 1];
    let mut shape = ind.shape[..ind.rank() - 1].to_vec();
    shape.extend_from_slice(&x.shape[bd + last..]);
    let mut index = Vec::with_capacity(offs.len() * slice);
    for o in offs {
        index.extend(o..o + slice);
    }
    Ok(Tensor {
        shape,
        data: x.data.gather(&index),
    })
}

fn combine(reduction: &str, old: f64, new: f64) -> f64 {
    match reduction {
        "add" => old + new,
        "mul" => old * new,
        "max" => old.max(new),
        "min" => old.min(new),
        _ => new,
    }
}

fn reduction(cx: &Ctx) -> Result<String, Error> {
    let r = cx.node.string("reduction", "none")?;
    if !["none", "add", "mul", "max", "min"].contains(&r.as_str()) {
        return Err(cx.node.invalid_attr("reduction", format!("'{r}'")));
    }
    Ok(r)
}

pub fn scatter_nd(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&["reduction"])?;
    cx.count(3, 3)?;
    let (x, ind, upd) = (cx.input(0)?, cx.input(1)?, cx.input(2)?);
    let red = reduction(cx)?;
    let iv = indices_of(cx, 1)?;
    let (offs, slice) = nd_offsets(cx, &x.shape, &ind.shape, &iv, 0)?;
    if upd.len() != offs.len() * slice || upd.dtype() != x.dtype() {
        return Err(cx.err(format!("updates {:?} do not fit", upd.shape)));
    }
    let mut out = x.data.to_f64();
    let u = upd.data.to_f64();
    for (t, &o) in offs.iter().enumerate() {
        for s in 0..slice {
            out[o + s] = combine(&red, out[o + s], u[t * slice + s]);
        }
    }
    Ok(Tensor {
        shape: x.shape.clone(),
        data: Data::from_f64(x.dtype(), &out),
    })
}

pub fn scatter_elements(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&["axis", "reduction"])?;
    cx.count(3, 3)?;
    let (x, ind, upd) = (cx.input(0)?, cx.input(1)?, cx.input(2)?);
    if ind.shape != upd.shape || ind.rank() != x.rank() || upd.dtype() != x.dtype() {
        return Err(cx.err("indices and updates must share a shape of the data's rank"));
    }
    let axis = norm_axis(cx.node, cx.node.int("axis", 0)?, x.rank())?;
    let red = reduction(cx)?;
    let iv = indices_of(cx, 1)?;
    let st = strides(&x.shape);
    let mut out = x.data.to_f64();
    let u = upd.data.to_f64();
    let mut k = 0;
    let mut err = None;
    for_each_index(&ind.shape, |idx| {
        let mut flat = 0;
        for a in 0..idx.len() {
            let p = if a == axis {
                index_in(cx, iv[k], x.shape[a]).unwrap_or_else(|e| {
                    err.get_or_insert(e);
                    0
                })
            } else if idx[a] < x.shape[a] {
                idx[a]
            } else {
                err.get_or_insert(cx.err("indices exceed the data off the scatter axis"));
                0
            };
            flat += p * st[a];
        }
        if err.is_none() {
            out[flat] = combine(&red, out[flat], u[k]);
        }
        k += 1;
    });
    if let Some(e) = err {
        return Err(e);
    }
    Ok(Tensor {
        shape: x.shape.clone(),
        data: Data::from_f64(x.dtype(), &out),
    })
}
