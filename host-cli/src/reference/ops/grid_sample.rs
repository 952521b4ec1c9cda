//! GridSample over 2-D (NCHW, grid N×Ho×Wo×2) and 3-D (NCDHW, grid N×Do×Ho×Wo×3) inputs:
//! nearest, (bi/tri)linear and bicubic, zeros / border / reflection padding, align_corners 0/1.
//! Opset 16 names the modes bilinear/bicubic, opset 20 linear/cubic; both are accepted.
//!
//! Semantics follow the ONNX reference: the grid's last axis holds (x, y[, z]); coordinates are
//! unnormalized, nearest rounds half to even, and a coordinate outside the border range
//! ([-0.5, d-0.5], or [0, d-1] with align_corners) is clamped (border) or reflected
//! (reflection) before interpolation; each interpolation tap then reads zero (zeros), the clamped
//! index (border) or the reflected index (reflection). Cubic uses Keys' kernel with a = -0.75.
//! A non-finite grid coordinate samples zero.

use super::{float_tensor, Ctx};
use crate::onnx::Error;
use crate::tensor::strides;

#[derive(Clone, Copy, PartialEq)]
enum Pad {
    Zeros,
    Border,
    Reflection,
}

#[derive(Clone, Copy, PartialEq)]
enum Mode {
    Nearest,
    Linear,
    Cubic,
}

/// Normalized [-1, 1] → pixel coordinate.
fn unnormalize(g: f64, size: usize, align: bool) -> f64 {
    if align {
        (g + 1.0) / 2.0 * (size as f64 - 1.0)
    } else {
        ((g + 1.0) * size as f64 - 1.0) / 2.0
    }
}

/// Reflects `x` into `[lo, hi]` (any number of bounces).
fn reflect(x: f64, lo: f64, hi: f64) -> f64 {
    let range = hi - lo;
    if range <= 0.0 {
        return lo;
    }
    let bounce = |d: f64| {
        let n = (d / range).floor();
        (n, d - n * range)
    };
    if x < lo {
        let (n, r) = bounce(lo - x);
        if n as i64 % 2 == 0 {
            lo + r
        } else {
            hi - r
        }
    } else if x > hi {
        let (n, r) = bounce(x - hi);
        if n as i64 % 2 == 0 {
            hi - r
        } else {
            lo + r
        }
    } else {
        x
    }
}

/// Keys' cubic convolution weights of the taps at floor−1 … floor+2, `t` the fraction.
pub fn cubic_weights(t: f64, a: f64) -> [f64; 4] {
    let near = |x: f64| ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0;
    let far = |x: f64| ((a * x - 5.0 * a) * x + 8.0 * a) * x - 4.0 * a;
    [far(t + 1.0), near(t), near(1.0 - t), far(2.0 - t)]
}

pub fn grid_sample(cx: &Ctx) -> Result<crate::tensor::Tensor, Error> {
    let node = cx.node;
    node.check_attrs(&["align_corners", "mode", "padding_mode"])?;
    cx.count(2, 2)?;
    let (x, grid) = (cx.input(0)?, cx.input(1)?);
    let k = x.rank().saturating_sub(2);
    if !(k == 2 || k == 3) {
        return Err(node.unsupported_attr(
            "(input rank)",
            format!(
                "GridSample is implemented for 4-D and 5-D inputs, X is {:?}",
                x.shape
            ),
        ));
    }
    let (n, c) = (x.shape[0], x.shape[1]);
    let dims = &x.shape[2..];
    if grid.rank() != k + 2 || grid.shape[0] != n || grid.shape[k + 1] != k {
        return Err(cx.err(format!(
            "grid {:?} must be [{n}, {}{k}]",
            grid.shape,
            "…, ".repeat(k)
        )));
    }
    let out_sp = grid.shape[1..=k].to_vec();
    let mut out_shape = vec![n, c];
    out_shape.extend_from_slice(&out_sp);
    super::shape::checked_count(cx, &out_shape)?;
    let default_mode = if cx.opset >= 20 { "linear" } else { "bilinear" };
    let mode = match node.string("mode", default_mode)?.as_str() {
        "bilinear" | "linear" => Mode::Linear,
        "nearest" => Mode::Nearest,
        "bicubic" | "cubic" if k == 2 => Mode::Cubic,
        "bicubic" | "cubic" => {
            return Err(
                node.unsupported_attr("mode", "cubic on 5-D inputs (the spec has it 2-D only)")
            )
        }
        other => return Err(node.invalid_attr("mode", format!("'{other}'"))),
    };
    let pad = match node.string("padding_mode", "zeros")?.as_str() {
        "zeros" => Pad::Zeros,
        "border" => Pad::Border,
        "reflection" => Pad::Reflection,
        other => return Err(node.invalid_attr("padding_mode", format!("'{other}'"))),
    };
    let align = node.int("align_corners", 0)? != 0;
    let xv = cx.floats(0)?;
    let gv = cx.floats(1)?;
    let bounds = |d: usize| {
        if align {
            (0.0, d as f64 - 1.0)
        } else {
            (-0.5, d as f64 - 0.5)
        }
    };
    // The index a tap reads along one axis, or None for a zero.
    let resolve = |i: i64, a: usize| -> Option<usize> {
        let d = dims[a] as i64;
        match pad {
            Pad::Zeros => (0..d).contains(&i).then_some(i as usize),
            Pad::Border => Some(i.clamp(0, d - 1) as usize),
            Pad::Reflection => {
                let (lo, hi) = bounds(dims[a]);
                Some((reflect(i as f64, lo, hi) as i64).clamp(0, d - 1) as usize)
            }
        }
    };
    let in_st = strides(dims);
    let plane: usize = dims.iter().product();
    let npts: usize = out_sp.iter().product();
    let mut out = vec![0.0; n * c * npts];
    for b in 0..n {
        for p in 0..npts {
            let g = &gv[(b * npts + p) * k..][..k];
            // Grid (x, y[, z]) → coordinates in dims order (…, y, x).
            let mut coord: Vec<f64> = (0..k)
                .map(|a| unnormalize(g[k - 1 - a], dims[a], align))
                .collect();
            if coord.iter().any(|v| !v.is_finite()) {
                continue; // samples zero
            }
            if mode == Mode::Nearest {
                coord.iter_mut().for_each(|v| *v = v.round_ties_even());
            }
            for (a, v) in coord.iter_mut().enumerate() {
                let (lo, hi) = bounds(dims[a]);
                if *v < lo || *v > hi {
                    match pad {
                        Pad::Border => *v = v.clamp(0.0, dims[a] as f64 - 1.0),
                        Pad::Reflection => *v = reflect(*v, lo, hi),
                        Pad::Zeros => {}
                    }
                }
            }
            // Per axis: (index or zero, weight) taps.
            let taps: Vec<Vec<(Option<usize>, f64)>> = coord
                .iter()
                .enumerate()
                .map(|(a, &v)| match mode {
                    Mode::Nearest => vec![(resolve(v as i64, a), 1.0)],
                    Mode::Linear => {
                        let f = v.floor();
                        let t = v - f;
                        vec![
                            (resolve(f as i64, a), 1.0 - t),
                            (resolve(f as i64 + 1, a), t),
                        ]
                    }
                    Mode::Cubic => {
                        let f = v.floor();
                        let w = cubic_weights(v - f, -0.75);
                        (0..4)
                            .map(|j| (resolve(f as i64 - 1 + j as i64, a), w[j as usize]))
                            .collect()
                    }
                })
                .collect();
            let combos: usize = taps.iter().map(|t| t.len()).product();
            for ch in 0..c {
                let img = &xv[(b * c + ch) * plane..][..plane];
                let mut acc = 0.0;
                'combo: for mut m in 0..combos {
                    let (mut flat, mut w) = (0usize, 1.0f64);
                    for a in (0..k).rev() {
                        let t = &taps[a];
                        let (i, wt) = t[m % t.len()];
                        m /= t.len();
                        match i {
                            Some(i) => flat += i * in_st[a],
                            None => continue 'combo,
                        }
                        w *= wt;
                    }
                    acc += w * img[flat];
                }
                out[(b * c + ch) * npts + p] = acc;
            }
        }
    }
    Ok(float_tensor(x.dtype(), out_shape, &out))
}
