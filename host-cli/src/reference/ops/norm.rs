//! BatchNormalization, LayerNormalization, Softmax and LogSoftmax.

use super::{float_tensor, norm_axis, Ctx};
use crate::onnx::Error;
use crate::tensor::{broadcast_index, broadcast_shapes, Tensor};

pub fn batch_norm(cx: &Ctx) -> Result<Vec<Tensor>, Error> {
    cx.node
        .check_attrs(&["epsilon", "momentum", "training_mode"])?;
    cx.count(5, 5)?;
    let x = cx.input(0)?;
    if x.rank() < 2 {
        return Err(cx.err("X needs a channel axis"));
    }
    let (n, c) = (x.shape[0], x.shape[1]);
    let inner: usize = x.shape[2..].iter().product();
    for i in 1..5 {
        let t = cx.input(i)?;
        if t.shape != [c] {
            return Err(cx.err(format!("input {i} {:?} must be [{c}]", t.shape)));
        }
    }
    let eps = cx.node.float("epsilon", 1e-5)? as f64;
    let momentum = cx.node.float("momentum", 0.9)? as f64;
    let training = cx.node.int("training_mode", 0)? != 0;
    let xv = cx.floats(0)?;
    let (scale, bias, mean_in, var_in) =
        (cx.floats(1)?, cx.floats(2)?, cx.floats(3)?, cx.floats(4)?);
    let (mean, var) = if training {
        // Batch statistics (population variance), as the spec's training mode.
        let cnt = (n * inner) as f64;
        let mut mean = vec![0.0; c];
        let mut var = vec![0.0; c];
        for ch in 0..c {
            let vals = (0..n).flat_map(|b| xv[(b * c + ch) * inner..][..inner].iter());
            mean[ch] = vals.clone().sum::<f64>() / cnt;
            var[ch] = vals.map(|v| (v - mean[ch]).powi(2)).sum::<f64>() / cnt;
        }
        (mean, var)
    } else {
        (mean_in.clone(), var_in.clone())
    };
    let mut out = vec![0.0; xv.len()];
    for b in 0..n {
        for ch in 0..c {
            let k = scale[ch] / (var[ch] + eps).sqrt();
            let base = (b * c + ch) * inner;
            for i in 0..inner {
                out[base + i] = (xv[base + i] - mean[ch]) * k + bias[ch];
            }
        }
    }
    let dt = x.dtype();
    let mut outs = vec![float_tensor(dt, x.shape.clone(), &out)];
    if training {
        let run_mean: Vec<f64> = (0..c)
            .map(|i| mean_in[i] * momentum + mean[i] * (1.0 - momentum))
            .collect();
        let run_var: Vec<f64> = (0..c)
            .map(|i| var_in[i] * momentum + var[i] * (1.0 - momentum))
            .collect();
        outs.push(float_tensor(cx.input(3)?.dtype(), vec![c], &run_mean));
        outs.push(float_tensor(cx.input(4)?.dtype(), vec![c], &run_var));
    } else if cx.node.outputs.len() > 1 {
        return Err(cx.err("running statistics outputs need training_mode=1"));
    }
    Ok(outs)
}

pub fn layer_norm(cx: &Ctx) -> Result<Vec<Tensor>, Error> {
    cx.node.check_attrs(&["axis", "epsilon", "stash_type"])?;
    cx.count(2, 3)?;
    let x = cx.input(0)?;
    let axis = norm_axis(cx.node, cx.node.int("axis", -1)?, x.rank())?;
    let eps = cx.node.float("epsilon", 1e-5)? as f64;
    let outer: usize = x.shape[..axis].iter().product();
    let norm_shape = &x.shape[axis..];
    let inner: usize = norm_shape.iter().product();
    let xv = cx.floats(0)?;
    let param = |i: usize| -> Result<Option<Vec<f64>>, Error> {
        let Some(t) = cx.opt(i) else { return Ok(None) };
        if broadcast_shapes(&t.shape, norm_shape).as_deref() != Some(norm_shape) {
            return Err(cx.err(format!(
                "input {i} {:?} does not broadcast to {norm_shape:?}",
                t.shape
            )));
        }
        let v = cx.floats(i)?;
        Ok(Some(
            broadcast_index(&t.shape, norm_shape)
                .iter()
                .map(|&j| v[j])
                .collect(),
        ))
    };
    let scale = param(1)?.unwrap_or_default();
    let bias = param(2)?;
    let mut out = vec![0.0; xv.len()];
    let mut means = vec![0.0; outer];
    let mut inv_std = vec![0.0; outer];
    for o in 0..outer {
        let row = &xv[o * inner..][..inner];
        let mean = row.iter().sum::<f64>() / inner as f64;
        let var = row.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / inner as f64;
        let inv = 1.0 / (var + eps).sqrt();
        means[o] = mean;
        inv_std[o] = inv;
        for i in 0..inner {
            let mut y = (row[i] - mean) * inv * scale[i];
            if let Some(b) = &bias {
                y += b[i];
            }
            out[o * inner + i] = y;
        }
    }
    let dt = x.dtype();
    let mut stat_shape = x.shape[..axis].to_vec();
    stat_shape.extend(std::iter::repeat_n(1, x.rank() - axis));
    // Mean and InvStdDev are in the stash type (float unless told otherwise).
    let stash = match cx.node.int("stash_type", 1)? {
        1 => crate::tensor::DType::F32,
        code => crate::tensor::DType::from_onnx(code as i32)
            .ok_or_else(|| cx.node.unsupported_attr("stash_type", format!("{code}")))?,
    };
    Ok(vec![
        float_tensor(dt, x.shape.clone(), &out),
        float_tensor(stash, stat_shape.clone(), &means),
        float_tensor(stash, stat_shape, &inv_std),
    ])
}

pub fn softmax(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&["axis"])?;
    cx.count(1, 1)?;
    let x = cx.input(0)?;
    let log = cx.node.op == "LogSoftmax";
    let xv = cx.floats(0)?;
    let r = x.rank();
    // Before opset 13 the input is coerced to 2-D at `axis` (default 1); from 13 the op runs
    // along one axis (default -1).
    let (outer, dim, inner) = if cx.opset < 13 {
        let a = cx.node.int("axis", 1)?;
        let a = if a < 0 { a + r as i64 } else { a };
        if a < 0 || a > r as i64 {
            return Err(cx.node.invalid_attr("axis", format!("{a} for rank {r}")));
        }
        let a = a as usize;
        (
            x.shape[..a].iter().product(),
            x.shape[a..].iter().product(),
            1,
        )
    } else {
        let a = norm_axis(cx.node, cx.node.int("axis", -1)?, r)?;
        (
            x.shape[..a].iter().product::<usize>(),
            x.shape[a],
            x.shape[a + 1..].iter().product::<usize>(),
        )
    };
    // A row along the last axis is contiguous; along another axis its values are `inner` apart
    // and are copied out and back.
    let mut out = vec![0.0; xv.len()];
    let (mut xs, mut es) = match inner {
        1 => (Vec::new(), Vec::new()),
        _ => (vec![0.0; dim], vec![0.0; dim]),
    };
    for o in (0..outer).filter(|_| dim > 0) {
        let (x_o, out_o) = (
            &xv[o * dim * inner..][..dim * inner],
            &mut out[o * dim * inner..][..dim * inner],
        );
        if inner == 1 {
            softmax_row(x_o, out_o, log);
            continue;
        }
        for i in 0..inner {
            for (k, v) in xs.iter_mut().enumerate() {
                *v = x_o[k * inner + i];
            }
            softmax_row(&xs, &mut es, log);
            for (k, &e) in es.iter().enumerate() {
                out_o[k * inner + i] = e;
            }
        }
    }
    Ok(float_tensor(x.dtype(), x.shape.clone(), &out))
}

/// Softmax (or LogSoftmax) of one contiguous row: the max, each `exp(x − max)` once, their sum
/// in row order, then each divided by the sum (LogSoftmax: `x − max − ln sum`).
fn softmax_row(x: &[f64], out: &mut [f64], log: bool) {
    let max = x.iter().fold(f64::NEG_INFINITY, |m, &v| m.max(v));
    let mut sum = 0.0f64;
    for (e, &v) in out.iter_mut().zip(x) {
        *e = (v - max).exp();
        sum += *e;
    }
    if log {
        let ln_sum = sum.ln();
        for (e, &v) in out.iter_mut().zip(x) {
            *e = v - max - ln_sum;
        }
    } else {
        for e in out.iter_mut() {
            *e /= sum;
        }
    }
}

/// Normalizes each of `groups` blocks of `len` contiguous values to zero mean, unit variance
/// (population variance, `eps` inside the root).
fn standardize(v: &mut [f64], len: usize, eps: f64) {
    for block in v.chunks_mut(len.max(1)) {
        let n = block.len() as f64;
        let mean = block.iter().sum::<f64>() / n;
        let var = block.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        let inv = 1.0 / (var + eps).sqrt();
        block.iter_mut().for_each(|x| *x = (*x - mean) * inv);
    }
}

pub fn instance_norm(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&["epsilon"])?;
    cx.count(3, 3)?;
    let x = cx.input(0)?;
    if x.rank() < 2 {
        return Err(cx.err("X needs a channel axis"));
    }
    let (n, c) = (x.shape[0], x.shape[1]);
    let inner: usize = x.shape[2..].iter().product();
    for i in 1..3 {
        if cx.input(i)?.shape != [c] {
            return Err(cx.err(format!("input {i} must be [{c}]")));
        }
    }
    let (scale, bias) = (cx.floats(1)?, cx.floats(2)?);
    let mut v = cx.floats(0)?;
    standardize(&mut v, inner, cx.node.float("epsilon", 1e-5)? as f64);
    for b in 0..n {
        for ch in 0..c {
            for e in &mut v[(b * c + ch) * inner..][..inner] {
                *e = *e * scale[ch] + bias[ch];
            }
        }
    }
    Ok(float_tensor(x.dtype(), x.shape.clone(), &v))
}

/// GroupNormalization: opset 18 takes one scale and bias per group, opset 21 one per channel.
pub fn group_norm(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node
        .check_attrs(&["epsilon", "num_groups", "stash_type"])?;
    cx.count(3, 3)?;
    let x = cx.input(0)?;
    if x.rank() < 2 {
        return Err(cx.err("X needs a channel axis"));
    }
    let (n, c) = (x.shape[0], x.shape[1]);
    let g = cx.node.int("num_groups", 0)?;
    if g < 1 || c % g as usize != 0 {
        return Err(cx
            .node
            .invalid_attr("num_groups", format!("{g} does not divide {c}")));
    }
    let g = g as usize;
    let inner: usize = x.shape[2..].iter().product();
    let per_channel = cx.opset >= 21;
    let want = if per_channel { c } else { g };
    for i in 1..3 {
        if cx.input(i)?.shape != [want] {
            return Err(cx.err(format!("input {i} must be [{want}] at opset {}", cx.opset)));
        }
    }
    let (scale, bias) = (cx.floats(1)?, cx.floats(2)?);
    let mut v = cx.floats(0)?;
    standardize(
        &mut v,
        (c / g) * inner,
        cx.node.float("epsilon", 1e-5)? as f64,
    );
    for b in 0..n {
        for ch in 0..c {
            let p = if per_channel { ch } else { ch / (c / g) };
            for e in &mut v[(b * c + ch) * inner..][..inner] {
                *e = *e * scale[p] + bias[p];
            }
        }
    }
    Ok(float_tensor(x.dtype(), x.shape.clone(), &v))
}

pub fn mean_variance_norm(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&["axes"])?;
    cx.count(1, 1)?;
    let x = cx.input(0)?;
    let r = x.rank();
    let axes: Vec<usize> = cx
        .node
        .ints("axes")?
        .unwrap_or_else(|| vec![0, 2, 3])
        .iter()
        .map(|&a| norm_axis(cx.node, a, r))
        .collect::<Result<_, _>>()?;
    let v = cx.floats(0)?;
    // Group elements by their coordinates off the normalized axes.
    let st = crate::tensor::strides(&x.shape);
    let key_shape: Vec<usize> = (0..r)
        .map(|a| if axes.contains(&a) { 1 } else { x.shape[a] })
        .collect();
    let kst = crate::tensor::strides(&key_shape);
    let groups: usize = key_shape.iter().product();
    let mut sum = vec![0.0; groups];
    let mut sq = vec![0.0; groups];
    let mut cnt = vec![0usize; groups];
    let key = |f: usize| -> usize {
        (0..r)
            .map(|a| {
                if axes.contains(&a) {
                    0
                } else {
                    (f / st[a]) % x.shape[a] * kst[a]
                }
            })
            .sum()
    };
    for (f, &e) in v.iter().enumerate() {
        let k = key(f);
        sum[k] += e;
        sq[k] += e * e;
        cnt[k] += 1;
    }
    let out: Vec<f64> = v
        .iter()
        .enumerate()
        .map(|(f, &e)| {
            let k = key(f);
            let mean = sum[k] / cnt[k] as f64;
            let var = sq[k] / cnt[k] as f64 - mean * mean;
            (e - mean) / (var.max(0.0).sqrt() + 1e-9)
        })
        .collect();
    Ok(float_tensor(x.dtype(), x.shape.clone(), &out))
}

pub fn lp_norm(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&["axis", "p"])?;
    cx.count(1, 1)?;
    let x = cx.input(0)?;
    let axis = norm_axis(cx.node, cx.node.int("axis", -1)?, x.rank())?;
    let p = cx.node.int("p", 2)?;
    if p != 1 && p != 2 {
        return Err(cx.node.invalid_attr("p", format!("{p} (1 or 2)")));
    }
    let (outer, dim, inner) = (
        x.shape[..axis].iter().product::<usize>(),
        x.shape[axis],
        x.shape[axis + 1..].iter().product::<usize>(),
    );
    let v = cx.floats(0)?;
    let mut out = v.clone();
    for o in 0..outer {
        for i in 0..inner {
            let at = |k: usize| (o * dim + k) * inner + i;
            let norm = if p == 1 {
                (0..dim).map(|k| v[at(k)].abs()).sum::<f64>()
            } else {
                (0..dim).map(|k| v[at(k)].powi(2)).sum::<f64>().sqrt()
            };
            for k in 0..dim {
                out[at(k)] = if norm == 0.0 { 0.0 } else { v[at(k)] / norm };
            }
        }
    }
    Ok(float_tensor(x.dtype(), x.shape.clone(), &out))
}

pub fn hardmax(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&["axis"])?;
    cx.count(1, 1)?;
    let x = cx.input(0)?;
    let axis = norm_axis(cx.node, cx.node.int("axis", -1)?, x.rank())?;
    let (outer, dim, inner) = (
        x.shape[..axis].iter().product::<usize>(),
        x.shape[axis],
        x.shape[axis + 1..].iter().product::<usize>(),
    );
    let v = cx.floats(0)?;
    let mut out = vec![0.0; v.len()];
    for o in 0..outer {
        for i in 0..inner {
            let at = |k: usize| (o * dim + k) * inner + i;
            // The first maximum wins.
            if let Some(best) = (0..dim).reduce(|b, k| if v[at(k)] > v[at(b)] { k } else { b }) {
                out[at(best)] = 1.0;
            }
        }
    }
    Ok(float_tensor(x.dtype(), x.shape.clone(), &out))
}
