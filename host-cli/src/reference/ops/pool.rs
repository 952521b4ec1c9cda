//! MaxPool (with the optional Indices output), AveragePool and the global pools, any number of
//! spatial axes.

use super::conv::forward_geometry;
use super::{float_tensor, Ctx};
use crate::onnx::Error;
use crate::reference::ops::shape::for_each_index;
use crate::tensor::{strides, Data, Tensor};

pub fn pool(cx: &Ctx) -> Result<Vec<Tensor>, Error> {
    let max = cx.node.op == "MaxPool";
    if max {
        cx.node.check_attrs(&[
            "auto_pad",
            "ceil_mode",
            "dilations",
            "kernel_shape",
            "pads",
            "storage_order",
            "strides",
        ])?;
    } else {
        cx.node.check_attrs(&[
            "auto_pad",
            "ceil_mode",
            "count_include_pad",
            "dilations",
            "kernel_shape",
            "pads",
            "strides",
        ])?;
    }
    cx.count(1, 1)?;
    let x = cx.input(0)?;
    if x.rank() < 3 {
        return Err(cx.err(format!("X {:?} needs N, C and spatial axes", x.shape)));
    }
    let kernel: Vec<usize> = cx
        .node
        .ints("kernel_shape")?
        .ok_or_else(|| cx.node.invalid_attr("kernel_shape", "required"))?
        .iter()
        .map(|&k| {
            usize::try_from(k)
                .ok()
                .filter(|&k| k > 0)
                .ok_or_else(|| cx.node.invalid_attr("kernel_shape", format!("{k}")))
        })
        .collect::<Result<_, _>>()?;
    let ceil = cx.node.int("ceil_mode", 0)? != 0;
    let in_sp = &x.shape[2..];
    let g = forward_geometry(cx, in_sp, kernel, ceil)?;
    let include_pad = cx.node.int("count_include_pad", 0)? != 0;
    let storage_order = cx.node.int("storage_order", 0)?;
    let mut out_shape = vec![x.shape[0], x.shape[1]];
    out_shape.extend_from_slice(&g.out);
    super::shape::checked_count(cx, &out_shape)?;
    let (n, c) = (x.shape[0], x.shape[1]);
    let ns = in_sp.len();
    let isz: usize = in_sp.iter().product();
    let osz: usize = g.out.iter().product();
    let xv = x.data.to_f64();
    let in_st = strides(in_sp);
    // Column-major strides for storage_order = 1 indices.
    let mut col_st = vec![1usize; ns];
    for a in 1..ns {
        col_st[a] = col_st[a - 1] * in_sp[a - 1];
    }
    let mut out = vec![0.0; n * c * osz];
    let mut indices = vec![0i64; n * c * osz];
    let mut o = 0usize;
    for plane in 0..n * c {
        let src = &xv[plane * isz..][..isz];
        for_each_index(&g.out, |op| {
            let mut best = f64::NEG_INFINITY;
            let mut best_i = 0i64;
            let mut sum = 0.0;
            let mut cnt = 0usize;
            for_each_index(&g.kernel, |k| {
                let mut flat = 0usize;
                let mut flat_col = 0usize;
                let mut inside = true;
                let mut in_padded = true;
                for a in 0..ns {
                    let p = (op[a] * g.strides[a] + k[a] * g.dilations[a]) as i64
                        - g.pad_begin[a] as i64;
                    if p < 0 || p >= in_sp[a] as i64 {
                        inside = false;
                        if p < -(g.pad_begin[a] as i64) || p >= (in_sp[a] + g.pad_end[a]) as i64 {
                            in_padded = false;
                        }
                    } else {
                        flat += p as usize * in_st[a];
                        flat_col += p as usize * col_st[a];
                    }
                }
                if inside {
                    let v = src[flat];
                    if v > best || (v.is_nan() && !best.is_nan()) {
                        best = v;
                        best_i = if storage_order == 1 { flat_col } else { flat } as i64;
                    }
                    sum += v;
                    cnt += 1;
                } else if include_pad && in_padded {
                    cnt += 1;
                }
            });
            out[o] = if max {
                best
            } else if cnt == 0 {
                f64::NAN
            } else {
                sum / cnt as f64
            };
            indices[o] = (plane * isz) as i64 + best_i;
            o += 1;
        });
    }
    let mut shape = vec![n, c];
    shape.extend_from_slice(&g.out);
    let mut outs = vec![Tensor {
        shape: shape.clone(),
        data: Data::from_f64(x.dtype(), &out),
    }];
    if max && cx.node.outputs.len() > 1 {
        outs.push(Tensor {
            shape,
            data: Data::I64(indices),
        });
    }
    Ok(outs)
}

pub fn global_pool(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&[])?;
    cx.count(1, 1)?;
    let x = cx.input(0)?;
    if x.rank() < 2 {
        return Err(cx.err("X needs N and C axes"));
    }
    let max = cx.node.op == "GlobalMaxPool";
    let planes = x.shape[0] * x.shape[1];
    let inner: usize = x.shape[2..].iter().product();
    let v = cx.floats(0)?;
    let out: Vec<f64> = (0..planes)
        .map(|p| {
            let s = &v[p * inner..][..inner];
            if max {
                s.iter().copied().fold(f64::NEG_INFINITY, f64::max)
            } else {
                s.iter().sum::<f64>() / inner as f64
            }
        })
        .collect();
    let mut shape = x.shape.clone();
    shape[2..].iter_mut().for_each(|d| *d = 1);
    Ok(float_tensor(x.dtype(), shape, &out))
}
