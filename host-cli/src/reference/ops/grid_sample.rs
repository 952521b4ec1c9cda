//! GridSample on 4-D inputs (NCHW, grid N×Ho×Wo×2 holding normalized (x, y)): bilinear and
//! nearest, zeros / border / reflection padding, align_corners 0 and 1. Opset 16 names the modes
//! bilinear/bicubic, opset 20 linear/cubic; both are accepted. Cubic and 5-D are unsupported.

use super::{float_tensor, Ctx};
use crate::onnx::Error;

#[derive(Clone, Copy, PartialEq)]
enum Pad {
    Zeros,
    Border,
    Reflection,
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
    if x < lo {
        let d = lo - x;
        let n = (d / range).floor();
        let r = d - n * range;
        if n as i64 % 2 == 0 {
            lo + r
        } else {
            hi - r
        }
    } else if x > hi {
        let d = x - hi;
        let n = (d / range).floor();
        let r = d - n * range;
        if n as i64 % 2 == 0 {
            hi - r
        } else {
            lo + r
        }
    } else {
        x
    }
}

pub fn grid_sample(cx: &Ctx) -> Result<crate::tensor::Tensor, Error> {
    let node = cx.node;
    node.check_attrs(&["align_corners", "mode", "padding_mode"])?;
    cx.count(2, 2)?;
    let (x, grid) = (cx.input(0)?, cx.input(1)?);
    if x.rank() != 4 {
        return Err(node.unsupported_attr(
            "(input rank)",
            format!(
                "GridSample is implemented for 4-D inputs, X is {:?}",
                x.shape
            ),
        ));
    }
    let (n, c, h, w) = (x.shape[0], x.shape[1], x.shape[2], x.shape[3]);
    if grid.rank() != 4 || grid.shape[0] != n || grid.shape[3] != 2 {
        return Err(cx.err(format!("grid {:?} must be [{n}, Ho, Wo, 2]", grid.shape)));
    }
    let (ho, wo) = (grid.shape[1], grid.shape[2]);
    super::shape::checked_count(cx, &[n, c, ho, wo])?;
    let default_mode = if cx.opset >= 20 { "linear" } else { "bilinear" };
    let linear = match node.string("mode", default_mode)?.as_str() {
        "bilinear" | "linear" => true,
        "nearest" => false,
        other => {
            return Err(node.unsupported_attr(
                "mode",
                format!("'{other}' (bilinear and nearest are implemented)"),
            ))
        }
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
    // Reflection bounds: pixel centres with align_corners, pixel edges without.
    let bounds = |size: usize| {
        if align {
            (0.0, size as f64 - 1.0)
        } else {
            (-0.5, size as f64 - 0.5)
        }
    };
    let fetch = |img: &[f64], yi: i64, xi: i64| -> f64 {
        let (mut yy, mut xx) = (yi, xi);
        match pad {
            Pad::Zeros => {
                if yy < 0 || xx < 0 || yy >= h as i64 || xx >= w as i64 {
                    return 0.0;
                }
            }
            Pad::Border => {
                yy = yy.clamp(0, h as i64 - 1);
                xx = xx.clamp(0, w as i64 - 1);
            }
            Pad::Reflection => {
                let (ylo, yhi) = bounds(h);
                let (xlo, xhi) = bounds(w);
                yy = (reflect(yy as f64, ylo, yhi).round() as i64).clamp(0, h as i64 - 1);
                xx = (reflect(xx as f64, xlo, xhi).round() as i64).clamp(0, w as i64 - 1);
            }
        }
        img[yy as usize * w + xx as usize]
    };
    let mut out = vec![0.0; n * c * ho * wo];
    for b in 0..n {
        for p in 0..ho * wo {
            let gx = gv[(b * ho * wo + p) * 2];
            let gy = gv[(b * ho * wo + p) * 2 + 1];
            let mut px = unnormalize(gx, w, align);
            let mut py = unnormalize(gy, h, align);
            match pad {
                Pad::Border => {
                    px = px.clamp(0.0, w as f64 - 1.0);
                    py = py.clamp(0.0, h as f64 - 1.0);
                }
                Pad::Reflection => {
                    let (xlo, xhi) = bounds(w);
                    let (ylo, yhi) = bounds(h);
                    px = reflect(px, xlo, xhi);
                    py = reflect(py, ylo, yhi);
                }
                Pad::Zeros => {}
            }
            for ch in 0..c {
                let img = &xv[(b * c + ch) * h * w..][..h * w];
                let v = if !px.is_finite() || !py.is_finite() {
                    0.0
                } else if linear {
                    let (x0, y0) = (px.floor(), py.floor());
                    let (lx, ly) = (px - x0, py - y0);
                    let (x0, y0) = (x0 as i64, y0 as i64);
                    (1.0 - ly) * (1.0 - lx) * fetch(img, y0, x0)
                        + (1.0 - ly) * lx * fetch(img, y0, x0 + 1)
                        + ly * (1.0 - lx) * fetch(img, y0 + 1, x0)
                        + ly * lx * fetch(img, y0 + 1, x0 + 1)
                } else {
                    // Nearest rounds half to even, as PyTorch's nearbyint.
                    fetch(
                        img,
                        py.round_ties_even() as i64,
                        px.round_ties_even() as i64,
                    )
                };
                out[((b * c + ch) * ho * wo) + p] = v;
            }
        }
    }
    Ok(float_tensor(x.dtype(), vec![n, c, ho, wo], &out))
}
