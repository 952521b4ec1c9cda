//! Gemm and MatMul (numpy semantics: 1-D promotion, broadcast batch dims): one f64 GEMM per
//! batch element ([`super::gemm`]), rounded once to the output type.

use super::gemm::{product, Form, RowMajor};
use super::{float_tensor, Ctx};
use crate::onnx::Error;
use crate::tensor::{broadcast_index, broadcast_shapes, Tensor};

pub fn gemm(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node
        .check_attrs(&["alpha", "beta", "transA", "transB"])?;
    cx.count(2, 3)?;
    let (a, b) = (cx.input(0)?, cx.input(1)?);
    if a.rank() != 2 || b.rank() != 2 {
        return Err(cx.err(format!("A {:?} and B {:?} must be 2-D", a.shape, b.shape)));
    }
    let ta = cx.node.int("transA", 0)? != 0;
    let tb = cx.node.int("transB", 0)? != 0;
    let alpha = cx.node.float("alpha", 1.0)? as f64;
    let beta = cx.node.float("beta", 1.0)? as f64;
    let (m, k) = if ta {
        (a.shape[1], a.shape[0])
    } else {
        (a.shape[0], a.shape[1])
    };
    let (kb, n) = if tb {
        (b.shape[1], b.shape[0])
    } else {
        (b.shape[0], b.shape[1])
    };
    if k != kb {
        return Err(cx.err(format!(
            "inner dims differ: A {:?}, B {:?}",
            a.shape, b.shape
        )));
    }
    let forms = |t: bool| if t { Form::Transposed } else { Form::AsIs };
    let (av, bv) = (cx.floats(0)?, cx.floats(1)?);
    let mut out = vec![0.0; m * n];
    product(
        &mut out,
        n,
        RowMajor::dense(&av, a.shape[0], a.shape[1]),
        RowMajor::dense(&bv, b.shape[0], b.shape[1]),
        (forms(ta), forms(tb)),
        false,
    )?;
    out.iter_mut().for_each(|o| *o *= alpha);
    if let Some(c) = cx.opt(2) {
        let shape = broadcast_shapes(&c.shape, &[m, n]);
        if shape.as_deref() != Some(&[m, n][..]) {
            return Err(cx.err(format!("C {:?} does not broadcast to [{m}, {n}]", c.shape)));
        }
        let cv = cx.floats(2)?;
        for (o, i) in out.iter_mut().zip(broadcast_index(&c.shape, &[m, n])) {
            *o += beta * cv[i];
        }
    }
    Ok(float_tensor(a.dtype(), vec![m, n], &out))
}

pub fn matmul(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&[])?;
    cx.count(2, 2)?;
    let (a, b) = (cx.input(0)?, cx.input(1)?);
    if a.rank() == 0 || b.rank() == 0 {
        return Err(cx.err("MatMul of a scalar"));
    }
    if a.dtype() != b.dtype() {
        return Err(cx.err("input types differ"));
    }
    // 1-D operands become a row (A) or a column (B), removed again from the output.
    let a_shape = if a.rank() == 1 {
        vec![1, a.shape[0]]
    } else {
        a.shape.clone()
    };
    let b_shape = if b.rank() == 1 {
        vec![b.shape[0], 1]
    } else {
        b.shape.clone()
    };
    let (m, k) = (a_shape[a_shape.len() - 2], a_shape[a_shape.len() - 1]);
    let (kb, n) = (b_shape[b_shape.len() - 2], b_shape[b_shape.len() - 1]);
    if k != kb {
        return Err(cx.err(format!("inner dims differ: {:?} · {:?}", a.shape, b.shape)));
    }
    let ab = &a_shape[..a_shape.len() - 2];
    let bb = &b_shape[..b_shape.len() - 2];
    let batch = broadcast_shapes(ab, bb)
        .ok_or_else(|| cx.err(format!("batch dims {ab:?} and {bb:?} do not broadcast")))?;
    let mut full = batch.clone();
    full.extend([m, n]);
    super::shape::checked_count(cx, &full)?;
    let ia = broadcast_index(ab, &batch);
    let ib = broadcast_index(bb, &batch);
    let (av, bv) = (cx.floats(0)?, cx.floats(1)?);
    let nb = ia.len();
    let mut out = vec![0.0; nb * m * n];
    for (z, (&i, &j)) in ia.iter().zip(&ib).enumerate() {
        product(
            &mut out[z * m * n..][..m * n],
            n,
            RowMajor::dense(&av[i * m * k..][..m * k], m, k),
            RowMajor::dense(&bv[j * k * n..][..k * n], k, n),
            (Form::AsIs, Form::AsIs),
            false,
        )?;
    }
    let mut shape = batch;
    if a.rank() > 1 {
        shape.push(m);
    }
    if b.rank() > 1 {
        shape.push(n);
    }
    Ok(float_tensor(a.dtype(), shape, &out))
}
