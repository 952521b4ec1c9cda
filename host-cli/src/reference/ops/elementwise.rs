//! Element-wise ops. Floats compute in f64 and round once to the output type; integers compute in
//! i128 and wrap to the output width (ONNX integer arithmetic is two's-complement modular).
//! Integer division truncates toward zero (C semantics, as ONNX Runtime); division by zero is an
//! error, not a trap.

use super::{float_tensor, Ctx};
use crate::onnx::Error;
use crate::tensor::{broadcast_index, broadcast_shapes, DType, Data, Tensor};

/// The output shape and, per input, the flat source index of every output element.
pub fn broadcast_all(cx: &Ctx, ts: &[&Tensor]) -> Result<(Vec<usize>, Vec<Vec<usize>>), Error> {
    let mut shape: Vec<usize> = vec![];
    for t in ts {
        shape = broadcast_shapes(&shape, &t.shape).ok_or_else(|| {
            cx.err(format!(
                "shapes {:?} do not broadcast",
                ts.iter().map(|t| t.shape.clone()).collect::<Vec<_>>()
            ))
        })?;
    }
    super::shape::checked_count(cx, &shape)?;
    let idx = ts
        .iter()
        .map(|t| broadcast_index(&t.shape, &shape))
        .collect();
    Ok((shape, idx))
}

fn ints_i128(d: &Data) -> Vec<i128> {
    match d {
        Data::U64(v) => v.iter().map(|&x| x as i128).collect(),
        Data::I64(v) => v.iter().map(|&x| x as i128).collect(),
        other => other.to_i64().iter().map(|&x| x as i128).collect(),
    }
}

fn from_i128(dtype: DType, v: &[i128]) -> Data {
    match dtype {
        DType::U64 => Data::U64(v.iter().map(|&x| x as u64).collect()),
        _ => Data::from_i64(dtype, &v.iter().map(|&x| x as i64).collect::<Vec<_>>()),
    }
}

fn erf(x: f64) -> f64 {
    libm::erf(x)
}

pub fn unary(cx: &Ctx) -> Result<Tensor, Error> {
    let op = cx.node.op.as_str();
    match op {
        "Gelu" => cx.node.check_attrs(&["approximate"])?,
        "LeakyRelu" | "Elu" | "Celu" | "ThresholdedRelu" => cx.node.check_attrs(&["alpha"])?,
        "HardSigmoid" => cx.node.check_attrs(&["alpha", "beta"])?,
        "Selu" => cx.node.check_attrs(&["alpha", "gamma"])?,
        "Shrink" => cx.node.check_attrs(&["bias", "lambd"])?,
        "IsInf" => cx
            .node
            .check_attrs(&["detect_negative", "detect_positive"])?,
        _ => cx.node.check_attrs(&[])?,
    }
    cx.count(1, 1)?;
    let x = cx.input(0)?;
    let dtype = x.dtype();
    if !dtype.is_float() {
        // Integer forms of the sign-only ops.
        let v = ints_i128(&x.data);
        let f: fn(i128) -> i128 = match op {
            "Abs" => |a| a.abs(),
            "Neg" => |a| -a,
            "Sign" => |a| a.signum(),
            "Relu" => |a| a.max(0),
            _ => {
                return Err(cx.err(format!("{op} takes a float tensor, got {dtype}")));
            }
        };
        let out: Vec<i128> = v.into_iter().map(f).collect();
        return Ok(Tensor {
            shape: x.shape.clone(),
            data: from_i128(dtype, &out),
        });
    }
    let alpha = |d: f32| cx.node.float("alpha", d).map(f64::from);
    let v = x.data.to_f64();
    if op == "IsNaN" || op == "IsInf" {
        let neg = cx.node.int("detect_negative", 1)? != 0;
        let pos = cx.node.int("detect_positive", 1)? != 0;
        let out = v
            .iter()
            .map(|&a| match op {
                "IsNaN" => a.is_nan(),
                _ => a.is_infinite() && ((a > 0.0 && pos) || (a < 0.0 && neg)),
            })
            .collect();
        return Ok(Tensor {
            shape: x.shape.clone(),
            data: Data::Bool(out),
        });
    }
    let out: Vec<f64> = match op {
        "Abs" => v.iter().map(|a| a.abs()).collect(),
        "Ceil" => v.iter().map(|a| a.ceil()).collect(),
        "Cos" => v.iter().map(|a| a.cos()).collect(),
        "Erf" => v.iter().map(|&a| erf(a)).collect(),
        "Exp" => v.iter().map(|a| a.exp()).collect(),
        "Floor" => v.iter().map(|a| a.floor()).collect(),
        "Log" => v.iter().map(|a| a.ln()).collect(),
        "Neg" => v.iter().map(|a| -a).collect(),
        "Reciprocal" => v.iter().map(|a| 1.0 / a).collect(),
        "Relu" => v.iter().map(|&a| if a < 0.0 { 0.0 } else { a }).collect(),
        "Sigmoid" => v
            .iter()
            .map(|&a| {
                // Split by sign so exp never overflows.
                if a >= 0.0 {
                    1.0 / (1.0 + (-a).exp())
                } else {
                    let e = a.exp();
                    e / (1.0 + e)
                }
            })
            .collect(),
        "Sign" => v
            .iter()
            .map(|&a| {
                if a > 0.0 {
                    1.0
                } else if a < 0.0 {
                    -1.0
                } else {
                    a
                }
            })
            .collect(),
        "Sin" => v.iter().map(|a| a.sin()).collect(),
        "Softplus" => v
            .iter()
            .map(|&a| if a > 30.0 { a } else { a.exp().ln_1p() })
            .collect(),
        "Sqrt" => v.iter().map(|a| a.sqrt()).collect(),
        "Tanh" => v.iter().map(|a| a.tanh()).collect(),
        "Gelu" => match cx.node.string("approximate", "none")?.as_str() {
            "none" => v
                .iter()
                .map(|&a| 0.5 * a * (1.0 + erf(a / std::f64::consts::SQRT_2)))
                .collect(),
            "tanh" => {
                let k = (2.0 / std::f64::consts::PI).sqrt();
                v.iter()
                    .map(|&a| 0.5 * a * (1.0 + (k * (a + 0.044715 * a * a * a)).tanh()))
                    .collect()
            }
            other => {
                return Err(cx
                    .node
                    .invalid_attr("approximate", format!("'{other}' is not none or tanh")))
            }
        },
        "LeakyRelu" => {
            let al = alpha(0.01)?;
            v.iter()
                .map(|&a| if a < 0.0 { al * a } else { a })
                .collect()
        }
        "HardSigmoid" => {
            let al = alpha(0.2)?;
            let be = cx.node.float("beta", 0.5)? as f64;
            v.iter().map(|&a| (al * a + be).clamp(0.0, 1.0)).collect()
        }
        "Sinh" => v.iter().map(|a| a.sinh()).collect(),
        "Cosh" => v.iter().map(|a| a.cosh()).collect(),
        "Tan" => v.iter().map(|a| a.tan()).collect(),
        "Asin" => v.iter().map(|a| a.asin()).collect(),
        "Acos" => v.iter().map(|a| a.acos()).collect(),
        "Atan" => v.iter().map(|a| a.atan()).collect(),
        "Asinh" => v.iter().map(|a| a.asinh()).collect(),
        "Acosh" => v.iter().map(|a| a.acosh()).collect(),
        "Atanh" => v.iter().map(|a| a.atanh()).collect(),
        // Round half to even, as the spec.
        "Round" => v.iter().map(|a| a.round_ties_even()).collect(),
        "Softsign" => v.iter().map(|a| a / (1.0 + a.abs())).collect(),
        "Mish" => v
            .iter()
            .map(|&a| a * (if a > 30.0 { a } else { a.exp().ln_1p() }).tanh())
            .collect(),
        "Elu" => {
            let al = alpha(1.0)?;
            v.iter()
                .map(|&a| if a < 0.0 { al * a.exp_m1() } else { a })
                .collect()
        }
        "Celu" => {
            let al = alpha(1.0)?;
            v.iter()
                .map(|&a| a.max(0.0) + (al * (a / al).exp_m1()).min(0.0))
                .collect()
        }
        "Selu" => {
            let al = alpha(1.673_263_2)?;
            let ga = cx.node.float("gamma", 1.050_701)? as f64;
            v.iter()
                .map(|&a| ga * if a > 0.0 { a } else { al * a.exp_m1() })
                .collect()
        }
        "ThresholdedRelu" => {
            let al = alpha(1.0)?;
            v.iter().map(|&a| if a > al { a } else { 0.0 }).collect()
        }
        "Shrink" => {
            let bias = cx.node.float("bias", 0.0)? as f64;
            let lambd = cx.node.float("lambd", 0.5)? as f64;
            v.iter()
                .map(|&a| {
                    if a < -lambd {
                        a + bias
                    } else if a > lambd {
                        a - bias
                    } else {
                        0.0
                    }
                })
                .collect()
        }
        "HardSwish" => v
            .iter()
            .map(|&a| a * (a / 6.0 + 0.5).clamp(0.0, 1.0))
            .collect(),
        _ => return Err(cx.err("not a unary op")),
    };
    Ok(float_tensor(dtype, x.shape.clone(), &out))
}

pub fn arithmetic(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&[])?;
    cx.count(2, 2)?;
    let (a, b) = (cx.input(0)?, cx.input(1)?);
    let op = cx.node.op.as_str();
    if a.dtype() != b.dtype() && op != "Pow" {
        return Err(cx.err(format!(
            "input types differ: {} and {}",
            a.dtype(),
            b.dtype()
        )));
    }
    let dtype = a.dtype();
    if dtype.is_float() {
        let (x, y) = (a.data.to_f64(), b.data.to_f64());
        let f: fn(f64, f64) -> f64 = match op {
            "Add" => |p, q| p + q,
            "Sub" => |p, q| p - q,
            "Mul" => |p, q| p * q,
            "Div" => |p, q| p / q,
            _ => f64::powf,
        };
        // Equal shapes (a residual add) and a single value on the side of lower or equal rank
        // pair the elements without the general broadcast's per-element index lists; the
        // output then has the other side's shape.
        let (shape, out): (Vec<usize>, Vec<f64>) = if a.shape == b.shape {
            (
                a.shape.clone(),
                x.iter().zip(&y).map(|(&p, &q)| f(p, q)).collect(),
            )
        } else if y.len() == 1 && b.rank() <= a.rank() {
            (a.shape.clone(), x.iter().map(|&p| f(p, y[0])).collect())
        } else if x.len() == 1 && a.rank() <= b.rank() {
            (b.shape.clone(), y.iter().map(|&q| f(x[0], q)).collect())
        } else {
            let (shape, idx) = broadcast_all(cx, &[a, b])?;
            let out = idx[0]
                .iter()
                .zip(&idx[1])
                .map(|(&i, &j)| f(x[i], y[j]))
                .collect();
            (shape, out)
        };
        return Ok(float_tensor(dtype, shape, &out));
    }
    let (shape, idx) = broadcast_all(cx, &[a, b])?;
    if dtype == DType::Bool {
        return Err(cx.err("arithmetic on BOOL"));
    }
    let (x, y) = (ints_i128(&a.data), ints_i128(&b.data));
    let mut out = Vec::with_capacity(idx[0].len());
    for (&i, &j) in idx[0].iter().zip(&idx[1]) {
        let (p, q) = (x[i], y[j]);
        out.push(match op {
            "Add" => p.wrapping_add(q),
            "Sub" => p.wrapping_sub(q),
            "Mul" => p.wrapping_mul(q),
            "Div" => {
                if q == 0 {
                    return Err(cx.err("integer division by zero"));
                }
                p / q
            }
            _ => {
                if q < 0 {
                    return Err(cx.err("integer Pow with a negative exponent"));
                }
                // Square-and-multiply modulo 2^64: the low 64 bits are all any output keeps.
                let (mut base, mut e, mut r) = (p as u64, q as u128, 1u64);
                while e > 0 {
                    if e & 1 == 1 {
                        r = r.wrapping_mul(base);
                    }
                    base = base.wrapping_mul(base);
                    e >>= 1;
                }
                r as i64 as i128
            }
        });
    }
    Ok(Tensor {
        shape,
        data: from_i128(dtype, &out),
    })
}

pub fn variadic(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&[])?;
    if cx.inputs.is_empty() {
        return Err(cx.err("needs at least one input"));
    }
    let ts: Vec<&Tensor> = (0..cx.inputs.len())
        .map(|i| cx.input(i))
        .collect::<Result<_, _>>()?;
    let dtype = ts[0].dtype();
    if ts.iter().any(|t| t.dtype() != dtype) {
        return Err(cx.err("input types differ"));
    }
    let (shape, idx) = broadcast_all(cx, &ts)?;
    let n = idx[0].len();
    let op = cx.node.op.as_str();
    if dtype.is_float() {
        let vals: Vec<Vec<f64>> = ts.iter().map(|t| t.data.to_f64()).collect();
        let out: Vec<f64> = (0..n)
            .map(|k| {
                let mut acc = vals[0][idx[0][k]];
                for (v, ix) in vals.iter().zip(&idx).skip(1) {
                    let x = v[ix[k]];
                    acc = match op {
                        "Max" if acc.is_nan() || x.is_nan() => f64::NAN,
                        "Max" => acc.max(x),
                        "Min" if acc.is_nan() || x.is_nan() => f64::NAN,
                        "Min" => acc.min(x),
                        _ => acc + x,
                    };
                }
                if op == "Mean" {
                    acc / ts.len() as f64
                } else {
                    acc
                }
            })
            .collect();
        return Ok(float_tensor(dtype, shape, &out));
    }
    let vals: Vec<Vec<i128>> = ts.iter().map(|t| ints_i128(&t.data)).collect();
    let out: Vec<i128> = (0..n)
        .map(|k| {
            let mut acc = vals[0][idx[0][k]];
            for (v, ix) in vals.iter().zip(&idx).skip(1) {
                let x = v[ix[k]];
                acc = match op {
                    "Max" => acc.max(x),
                    "Min" => acc.min(x),
                    _ => acc.wrapping_add(x),
                };
            }
            if op == "Mean" {
                acc / ts.len() as i128
            } else {
                acc
            }
        })
        .collect();
    Ok(Tensor {
        shape,
        data: from_i128(dtype, &out),
    })
}

/// PRelu: `x < 0 ? slope·x : x`, the slope broadcast to X.
pub fn prelu(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&[])?;
    cx.count(2, 2)?;
    let (x, slope) = (cx.input(0)?, cx.input(1)?);
    let (shape, idx) = broadcast_all(cx, &[x, slope])?;
    if shape != x.shape {
        return Err(cx.err(format!(
            "slope {:?} does not broadcast to X {:?}",
            slope.shape, x.shape
        )));
    }
    let (xv, sv) = (cx.floats(0)?, cx.floats(1)?);
    let out: Vec<f64> = idx[0]
        .iter()
        .zip(&idx[1])
        .map(|(&i, &j)| if xv[i] < 0.0 { sv[j] * xv[i] } else { xv[i] })
        .collect();
    Ok(float_tensor(x.dtype(), shape, &out))
}

/// Mod: `fmod=0` takes the sign of the divisor (Python `%`, `A − floor(A/B)·B`), `fmod=1` the
/// sign of the dividend (C `fmod`). Float special cases follow the opset-28 text; integer
/// division by zero is an error.
pub fn modulo(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&["fmod"])?;
    cx.count(2, 2)?;
    let (a, b) = (cx.input(0)?, cx.input(1)?);
    if a.dtype() != b.dtype() {
        return Err(cx.err("input types differ"));
    }
    let fmod = cx.node.int("fmod", 0)? != 0;
    let (shape, idx) = broadcast_all(cx, &[a, b])?;
    if a.dtype().is_float() {
        let (x, y) = (a.data.to_f64(), b.data.to_f64());
        let out: Vec<f64> = idx[0]
            .iter()
            .zip(&idx[1])
            .map(|(&i, &j)| {
                if fmod {
                    x[i] % y[j]
                } else {
                    python_mod(x[i], y[j])
                }
            })
            .collect();
        return Ok(float_tensor(a.dtype(), shape, &out));
    }
    let (x, y) = (ints_i128(&a.data), ints_i128(&b.data));
    let mut out = Vec::with_capacity(idx[0].len());
    for (&i, &j) in idx[0].iter().zip(&idx[1]) {
        if y[j] == 0 {
            return Err(cx.err("integer modulo by zero"));
        }
        let r = x[i] % y[j];
        out.push(if !fmod && r != 0 && ((r < 0) != (y[j] < 0)) {
            r + y[j]
        } else {
            r
        });
    }
    Ok(Tensor {
        shape,
        data: from_i128(a.dtype(), &out),
    })
}

fn python_mod(x: f64, y: f64) -> f64 {
    if x.is_nan() || y.is_nan() || y == 0.0 || x.is_infinite() {
        return f64::NAN;
    }
    if y.is_infinite() {
        return if x == 0.0 {
            0.0f64.copysign(y)
        } else if (x > 0.0) == (y > 0.0) {
            x
        } else {
            y
        };
    }
    let r = x % y;
    if r == 0.0 {
        0.0f64.copysign(y)
    } else if (r < 0.0) != (y < 0.0) {
        r + y
    } else {
        r
    }
}

pub fn compare(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&[])?;
    cx.count(2, 2)?;
    let (a, b) = (cx.input(0)?, cx.input(1)?);
    if a.dtype() != b.dtype() {
        return Err(cx.err("input types differ"));
    }
    let (shape, idx) = broadcast_all(cx, &[a, b])?;
    let op = cx.node.op.as_str();
    let out: Vec<bool> = if a.dtype().is_float() {
        let (x, y) = (a.data.to_f64(), b.data.to_f64());
        idx[0]
            .iter()
            .zip(&idx[1])
            .map(|(&i, &j)| cmp(op, x[i].partial_cmp(&y[j])))
            .collect()
    } else {
        let (x, y) = (ints_i128(&a.data), ints_i128(&b.data));
        idx[0]
            .iter()
            .zip(&idx[1])
            .map(|(&i, &j)| cmp(op, Some(x[i].cmp(&y[j]))))
            .collect()
    };
    Ok(Tensor {
        shape,
        data: Data::Bool(out),
    })
}

/// NaN compares false with everything (`None`).
fn cmp(op: &str, o: Option<std::cmp::Ordering>) -> bool {
    use std::cmp::Ordering::*;
    match (op, o) {
        (_, None) => false,
        ("Equal", Some(o)) => o == Equal,
        ("Less", Some(o)) => o == Less,
        ("LessOrEqual", Some(o)) => o != Greater,
        ("Greater", Some(o)) => o == Greater,
        (_, Some(o)) => o != Less,
    }
}

pub fn logical(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&[])?;
    let op = cx.node.op.as_str();
    let as_bool = |t: &Tensor| match &t.data {
        Data::Bool(v) => Ok(v.clone()),
        _ => Err(cx.err(format!("{op} takes BOOL, got {}", t.dtype()))),
    };
    if op == "Not" {
        cx.count(1, 1)?;
        let x = cx.input(0)?;
        let v = as_bool(x)?;
        return Ok(Tensor {
            shape: x.shape.clone(),
            data: Data::Bool(v.iter().map(|b| !b).collect()),
        });
    }
    cx.count(2, 2)?;
    let (a, b) = (cx.input(0)?, cx.input(1)?);
    let (x, y) = (as_bool(a)?, as_bool(b)?);
    let (shape, idx) = broadcast_all(cx, &[a, b])?;
    let out = idx[0]
        .iter()
        .zip(&idx[1])
        .map(|(&i, &j)| match op {
            "And" => x[i] && y[j],
            "Or" => x[i] || y[j],
            _ => x[i] ^ y[j],
        })
        .collect();
    Ok(Tensor {
        shape,
        data: Data::Bool(out),
    })
}

pub fn where_(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&[])?;
    cx.count(3, 3)?;
    let (c, x, y) = (cx.input(0)?, cx.input(1)?, cx.input(2)?);
    let Data::Bool(cond) = &c.data else {
        return Err(cx.err("condition must be BOOL"));
    };
    if x.dtype() != y.dtype() {
        return Err(cx.err("X and Y types differ"));
    }
    let (shape, idx) = broadcast_all(cx, &[c, x, y])?;
    // Concatenate X and Y and pick from the right half for false.
    let both = Data::concat(&[&x.data, &y.data]).ok_or_else(|| cx.err("X and Y types differ"))?;
    let index: Vec<usize> = (0..idx[0].len())
        .map(|k| {
            if cond[idx[0][k]] {
                idx[1][k]
            } else {
                x.len() + idx[2][k]
            }
        })
        .collect();
    Ok(Tensor {
        shape,
        data: both.gather(&index),
    })
}

pub fn clip(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&[])?;
    cx.count(1, 3)?;
    let x = cx.input(0)?;
    let bound = |i: usize| -> Result<Option<&Tensor>, Error> {
        match cx.opt(i) {
            None => Ok(None),
            Some(t) if t.len() == 1 && t.dtype() == x.dtype() => Ok(Some(t)),
            Some(t) => Err(cx.err(format!(
                "bound {i} must be a one-element {} tensor, is {} {:?}",
                x.dtype(),
                t.dtype(),
                t.shape
            ))),
        }
    };
    let (lo, hi) = (bound(1)?, bound(2)?);
    if x.dtype().is_float() {
        let lo = lo.map_or(f64::NEG_INFINITY, |t| t.data.to_f64()[0]);
        let hi = hi.map_or(f64::INFINITY, |t| t.data.to_f64()[0]);
        // max-then-min: with lo > hi every element becomes hi (numpy.clip); NaN stays NaN.
        let out: Vec<f64> = x
            .data
            .to_f64()
            .iter()
            .map(|&v| if v.is_nan() { v } else { v.max(lo).min(hi) })
            .collect();
        return Ok(float_tensor(x.dtype(), x.shape.clone(), &out));
    }
    let lo = lo.map_or(i128::MIN, |t| ints_i128(&t.data)[0]);
    let hi = hi.map_or(i128::MAX, |t| ints_i128(&t.data)[0]);
    let out: Vec<i128> = ints_i128(&x.data)
        .iter()
        .map(|&v| v.max(lo).min(hi))
        .collect();
    Ok(Tensor {
        shape: x.shape.clone(),
        data: from_i128(x.dtype(), &out),
    })
}
