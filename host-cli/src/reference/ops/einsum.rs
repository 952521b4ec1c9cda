//! Einsum: explicit (`->`) and implicit output, repeated labels (diagonals), `...` with numpy
//! broadcasting. A two-operand contraction (every summed label in both operands) is gathered
//! into batched matrices and run as f64 GEMMs; anything else is one loop over every label's
//! range, the definition itself, in f64.

use super::gemm::{product, Form, RowMajor};
use super::shape::checked_count;
use super::{float_tensor, Ctx};
use crate::onnx::Error;
use crate::tensor::strides;

/// Labels of the ellipsis dimensions live in a private-use range so they never meet a letter.
const ELLIPSIS_BASE: u32 = 0xE000;

fn parse_term(cx: &Ctx, term: &str) -> Result<(Vec<char>, bool), Error> {
    let mut labels = Vec::new();
    let mut ellipsis = false;
    let mut rest = term;
    while !rest.is_empty() {
        if let Some(r) = rest.strip_prefix("...") {
            if ellipsis {
                return Err(cx.node.invalid_attr("equation", "two ellipses in one term"));
            }
            ellipsis = true;
            labels.push('.');
            rest = r;
            continue;
        }
        let c = rest.chars().next().unwrap_or(' ');
        if !c.is_ascii_alphabetic() {
            return Err(cx
                .node
                .invalid_attr("equation", format!("unexpected '{c}'")));
        }
        labels.push(c);
        rest = &rest[c.len_utf8()..];
    }
    Ok((labels, ellipsis))
}

/// Replaces the `.` marker by `k` ellipsis labels aligned to the right of `max` of them.
fn expand(labels: &[char], k: usize, max: usize) -> Vec<char> {
    let mut out = Vec::new();
    for &l in labels {
        if l == '.' {
            for i in max - k..max {
                out.push(char::from_u32(ELLIPSIS_BASE + i as u32).unwrap_or('?'));
            }
        } else {
            out.push(l);
        }
    }
    out
}

pub fn einsum(cx: &Ctx) -> Result<crate::tensor::Tensor, Error> {
    cx.node.check_attrs(&["equation"])?;
    let eq: String = cx
        .node
        .string("equation", "")?
        .chars()
        .filter(|c| !c.is_whitespace())
        .collect();
    let (lhs, rhs) = match eq.split_once("->") {
        Some((l, r)) => (l.to_string(), Some(r.to_string())),
        None => (eq.clone(), None),
    };
    let terms: Vec<&str> = lhs.split(',').collect();
    if terms.len() != cx.inputs.len() {
        return Err(cx.node.invalid_attr(
            "equation",
            format!("{} terms for {} inputs", terms.len(), cx.inputs.len()),
        ));
    }
    let ts = (0..terms.len())
        .map(|i| cx.input(i))
        .collect::<Result<Vec<_>, _>>()?;
    let dtype = ts[0].dtype();
    let mut parsed = Vec::new();
    let mut max_ell = 0;
    for (t, term) in ts.iter().zip(&terms) {
        let (labels, ell) = parse_term(cx, term)?;
        let letters = labels.iter().filter(|&&c| c != '.').count();
        let k = if ell {
            t.rank().checked_sub(letters)
        } else {
            (t.rank() == letters).then_some(0)
        }
        .ok_or_else(|| cx.err(format!("term '{term}' does not fit rank {}", t.rank())))?;
        max_ell = max_ell.max(k);
        parsed.push((labels, k));
    }
    let inputs: Vec<Vec<char>> = parsed.iter().map(|(l, k)| expand(l, *k, max_ell)).collect();
    // Size of every label (ellipsis dims broadcast; letters must agree).
    let mut size: Vec<(char, usize)> = Vec::new();
    for (labels, t) in inputs.iter().zip(&ts) {
        for (&l, &d) in labels.iter().zip(&t.shape) {
            match size.iter_mut().find(|(c, _)| *c == l) {
                None => size.push((l, d)),
                Some((_, s)) if *s == d => {}
                Some((c, s)) if (*c as u32) >= ELLIPSIS_BASE && (*s == 1 || d == 1) => {
                    *s = (*s).max(d)
                }
                Some((c, s)) => {
                    return Err(cx.err(format!("label '{c}' has sizes {s} and {d}")));
                }
            }
        }
    }
    let output: Vec<char> = match &rhs {
        Some(r) => {
            let (labels, ell) = parse_term(cx, r)?;
            let out = expand(&labels, if ell { max_ell } else { 0 }, max_ell);
            for l in &out {
                if !size.iter().any(|(c, _)| c == l) {
                    return Err(cx.node.invalid_attr(
                        "equation",
                        format!("output label '{l}' is not an input label"),
                    ));
                }
            }
            out
        }
        None => {
            let mut out: Vec<char> = (0..max_ell)
                .map(|i| char::from_u32(ELLIPSIS_BASE + i as u32).unwrap_or('?'))
                .collect();
            let mut once: Vec<char> = size
                .iter()
                .map(|(c, _)| *c)
                .filter(|c| (*c as u32) < ELLIPSIS_BASE)
                .filter(|c| inputs.iter().flatten().filter(|x| *x == c).count() == 1)
                .collect();
            once.sort();
            out.extend(once);
            out
        }
    };
    let mut all = output.clone();
    for (c, _) in &size {
        if !all.contains(c) {
            all.push(*c);
        }
    }
    let dims: Vec<usize> = all
        .iter()
        .map(|l| size.iter().find(|(c, _)| c == l).map_or(1, |(_, s)| *s))
        .collect();
    checked_count(cx, &dims)?;
    let out_shape: Vec<usize> = dims[..output.len()].to_vec();
    let out_n: usize = out_shape.iter().product();
    // For each input, the stride of each label position in `all` (0 where broadcast).
    let vals: Vec<Vec<f64>> = ts.iter().map(|t| t.data.to_f64()).collect();
    let steps: Vec<Vec<usize>> = inputs
        .iter()
        .zip(&ts)
        .map(|(labels, t)| {
            let st = strides(&t.shape);
            all.iter()
                .zip(&dims)
                .map(|(l, &d)| {
                    labels
                        .iter()
                        .enumerate()
                        .filter(|(_, x)| *x == l)
                        .map(|(i, _)| if t.shape[i] == 1 && d != 1 { 0 } else { st[i] })
                        .sum()
                })
                .collect()
        })
        .collect();
    if let Some(out) = contraction(&all, &dims, output.len(), &inputs, &vals, &steps)? {
        return Ok(float_tensor(dtype, out_shape, &out));
    }
    let mut out = vec![0.0; out_n];
    let total: usize = dims.iter().product();
    let mut idx = vec![0usize; dims.len()];
    let sum_n = total / out_n.max(1);
    for o in out.iter_mut().take(out_n) {
        for _ in 0..sum_n {
            let mut prod = 1.0;
            for (v, st) in vals.iter().zip(&steps) {
                let flat: usize = idx.iter().zip(st).map(|(i, s)| i * s).sum();
                prod *= v[flat];
            }
            *o += prod;
            for a in (0..dims.len()).rev() {
                idx[a] += 1;
                if idx[a] < dims[a] {
                    break;
                }
                idx[a] = 0;
            }
        }
    }
    if out_n == 0 {
        out.clear();
    }
    Ok(float_tensor(dtype, out_shape, &out))
}

/// Every flat offset of the multi-index over the labels at `positions` (row-major in that
/// order), with `step[pos]` per label.
fn offsets(positions: &[usize], dims: &[usize], step: &[usize]) -> Vec<usize> {
    let mut offs = vec![0usize];
    for &pos in positions {
        offs = offs
            .iter()
            .flat_map(|&o| (0..dims[pos]).map(move |i| o + i * step[pos]))
            .collect();
    }
    offs
}

/// `A · B` as batched GEMMs when the equation is a two-operand contraction: each label is a
/// batch label (output, both operands), a row label (output, A only), a column label (output, B
/// only) or a summed label (both operands, not the output). `None` for any other equation (a
/// label summed inside one operand, more or fewer operands), which the definition loop runs.
/// Broadcast and repeated labels need nothing special: `steps` already maps them (stride 0,
/// summed strides).
fn contraction(
    all: &[char],
    dims: &[usize],
    n_out: usize,
    inputs: &[Vec<char>],
    vals: &[Vec<f64>],
    steps: &[Vec<usize>],
) -> Result<Option<Vec<f64>>, Error> {
    let [la, lb] = inputs else {
        return Ok(None);
    };
    let (mut batch, mut rows, mut cols, mut sum) = (vec![], vec![], vec![], vec![]);
    for (pos, l) in all.iter().enumerate() {
        match (pos < n_out, la.contains(l), lb.contains(l)) {
            (true, true, true) => batch.push(pos),
            (true, true, false) => rows.push(pos),
            (true, false, true) => cols.push(pos),
            (false, true, true) => sum.push(pos),
            _ => return Ok(None),
        }
    }
    let out_st = strides(&dims[..n_out]);
    let mut out_step = vec![0usize; dims.len()];
    out_step[..n_out].copy_from_slice(&out_st);
    let (sa, sb) = (&steps[0], &steps[1]);
    let (ba, bb, bo) = (
        offsets(&batch, dims, sa),
        offsets(&batch, dims, sb),
        offsets(&batch, dims, &out_step),
    );
    let (ra, ro) = (offsets(&rows, dims, sa), offsets(&rows, dims, &out_step));
    let (cb, co) = (offsets(&cols, dims, sb), offsets(&cols, dims, &out_step));
    let (ka, kb) = (offsets(&sum, dims, sa), offsets(&sum, dims, sb));
    let (m, n, k) = (ra.len(), cb.len(), ka.len());
    let out_n: usize = dims[..n_out].iter().product();
    let mut out = vec![0.0; out_n];
    let mut a = vec![0.0; m * k];
    let mut b = vec![0.0; k * n];
    let mut c = vec![0.0; m * n];
    for z in 0..ba.len() {
        for (i, &r) in ra.iter().enumerate() {
            for (p, &q) in ka.iter().enumerate() {
                a[i * k + p] = vals[0][ba[z] + r + q];
            }
        }
        for (p, &q) in kb.iter().enumerate() {
            for (j, &cc) in cb.iter().enumerate() {
                b[p * n + j] = vals[1][bb[z] + q + cc];
            }
        }
        product(
            &mut c,
            n,
            RowMajor::dense(&a, m, k),
            RowMajor::dense(&b, k, n),
            (Form::AsIs, Form::AsIs),
            false,
        )?;
        for (i, &r) in ro.iter().enumerate() {
            for (j, &cc) in co.iter().enumerate() {
                out[bo[z] + r + cc] = c[i * n + j];
            }
        }
    }
    Ok(Some(out))
}
