//! Resize: nearest, (multi)linear and cubic, with every coordinate transformation mode of opset
//! 11–19, `keep_aspect_ratio_policy`, `exclude_outside` and antialiasing. Separable: each axis
//! contributes (index, weight) taps and an output element sums over their product.
//!
//! Cubic is Keys' kernel with `cubic_coeff_a` (default −0.75) over the taps floor−1 … floor+2,
//! indices clamped to the edge; `exclude_outside` zeroes taps outside the input and renormalizes.
//! Antialiasing (linear and cubic, when downsampling) stretches the kernel by 1/scale and
//! normalizes its weights, as the ONNX reference does.

use super::{float_tensor, norm_axis, Ctx};
use crate::onnx::Error;
use crate::tensor::strides;

/// One input tap of one output coordinate along one axis.
type Taps = Vec<(usize, f64)>;

pub fn resize(cx: &Ctx) -> Result<crate::tensor::Tensor, Error> {
    let node = cx.node;
    node.check_attrs(&[
        "antialias",
        "axes",
        "coordinate_transformation_mode",
        "cubic_coeff_a",
        "exclude_outside",
        "extrapolation_value",
        "keep_aspect_ratio_policy",
        "mode",
        "nearest_mode",
    ])?;
    cx.count(1, 4)?;
    let x = cx.input(0)?;
    let r = x.rank();
    let mode = node.string("mode", "nearest")?;
    if !["nearest", "linear", "cubic"].contains(&mode.as_str()) {
        return Err(node.invalid_attr("mode", format!("'{mode}'")));
    }
    let antialias = node.int("antialias", 0)? != 0;
    let exclude_outside = node.int("exclude_outside", 0)? != 0;
    let cubic_a = node.float("cubic_coeff_a", -0.75)? as f64;
    let ctm = node.string("coordinate_transformation_mode", "half_pixel")?;
    let nearest_mode = node.string("nearest_mode", "round_prefer_floor")?;
    let extrapolation = node.float("extrapolation_value", 0.0)? as f64;
    let policy = node.string("keep_aspect_ratio_policy", "stretch")?;
    let axes: Vec<usize> = match node.ints("axes")? {
        None => (0..r).collect(),
        Some(a) => a
            .iter()
            .map(|&v| norm_axis(node, v, r))
            .collect::<Result<_, _>>()?,
    };
    let nonempty = |i: usize| cx.opt(i).filter(|t| !t.is_empty());
    let roi: Option<Vec<f64>> = match nonempty(1) {
        Some(_) if ctm == "tf_crop_and_resize" => Some(cx.input(1)?.data.to_f64()),
        _ => None,
    };
    let mut scale = vec![1.0f64; r];
    let mut out_shape = x.shape.clone();
    match (nonempty(2), nonempty(3)) {
        (Some(s), None) => {
            let s = s.data.to_f64();
            if s.len() != axes.len() {
                return Err(cx.err(format!("{} scales for {} axes", s.len(), axes.len())));
            }
            for (k, &a) in axes.iter().enumerate() {
                if s[k].is_nan() || s[k] <= 0.0 || !s[k].is_finite() {
                    return Err(cx.err(format!("scale {} must be finite and > 0", s[k])));
                }
                scale[a] = s[k];
                let o = (x.shape[a] as f64 * s[k]).floor();
                if o > (1u64 << 31) as f64 {
                    return Err(cx.err("output too large"));
                }
                out_shape[a] = o as usize;
            }
        }
        (None, Some(_)) => {
            let sz = cx.int_list(3)?;
            if sz.len() != axes.len() || sz.iter().any(|&v| !(0..=1 << 31).contains(&v)) {
                return Err(cx.err(format!("sizes {sz:?} for {} axes", axes.len())));
            }
            let ratio = |k: usize, a: usize| sz[k] as f64 / x.shape[a] as f64;
            match policy.as_str() {
                "stretch" => {
                    for (k, &a) in axes.iter().enumerate() {
                        out_shape[a] = sz[k] as usize;
                        scale[a] = ratio(k, a);
                    }
                }
                "not_larger" | "not_smaller" => {
                    let rs = axes.iter().enumerate().map(|(k, &a)| ratio(k, a));
                    let s = if policy == "not_larger" {
                        rs.fold(f64::INFINITY, f64::min)
                    } else {
                        rs.fold(0.0, f64::max)
                    };
                    for &a in &axes {
                        scale[a] = s;
                        // round half up, as the spec writes it
                        out_shape[a] = (s * x.shape[a] as f64 + 0.5).floor() as usize;
                    }
                }
                other => {
                    return Err(node.invalid_attr("keep_aspect_ratio_policy", format!("'{other}'")))
                }
            }
        }
        _ => return Err(cx.err("exactly one of scales and sizes must be given")),
    }
    let mut taps: Vec<Vec<Option<Taps>>> = Vec::with_capacity(r);
    super::shape::checked_count(cx, &out_shape)?;
    if antialias && axes.iter().any(|&a| scale[a] < 1.0 / 65536.0) {
        // The stretched kernel would span more than 2^17 taps per output.
        return Err(cx.err("antialiased downscale below 1/65536"));
    }
    for a in 0..r {
        let (i_n, o_n) = (x.shape[a], out_shape[a]);
        let mut axis_taps = Vec::with_capacity(o_n);
        let roi_k = axes.iter().position(|&b| b == a);
        for o in 0..o_n {
            if !axes.contains(&a) || (scale[a] == 1.0 && i_n == o_n && ctm != "tf_crop_and_resize")
            {
                axis_taps.push(Some(vec![(o, 1.0)]));
                continue;
            }
            let (s, of, inf) = (scale[a], o as f64, i_n as f64);
            let xo = match ctm.as_str() {
                "half_pixel" => (of + 0.5) / s - 0.5,
                "half_pixel_symmetric" => {
                    let adj = o_n as f64 / (s * inf);
                    let center = inf / 2.0;
                    center * (1.0 - adj) + (of + 0.5) / s - 0.5
                }
                "pytorch_half_pixel" => {
                    if o_n > 1 {
                        (of + 0.5) / s - 0.5
                    } else {
                        0.0
                    }
                }
                "align_corners" => {
                    // The resized length is in·scale, unrounded, as the ONNX reference has it
                    // (with sizes given that is the size itself).
                    let len = s * inf;
                    if o_n == 1 || len <= 1.0 {
                        0.0
                    } else {
                        of * (inf - 1.0) / (len - 1.0)
                    }
                }
                "asymmetric" => of / s,
                "tf_crop_and_resize" => {
                    let roi = roi
                        .as_ref()
                        .ok_or_else(|| cx.err("tf_crop_and_resize needs roi"))?;
                    let k = roi_k.unwrap_or(a);
                    let na = roi.len() / 2;
                    let (start, end) = (roi[k], roi[k + na]);
                    if o_n > 1 {
                        start * (inf - 1.0) + of * (end - start) * (inf - 1.0) / (o_n as f64 - 1.0)
                    } else {
                        0.5 * (start + end) * (inf - 1.0)
                    }
                }
                other => {
                    return Err(
                        node.invalid_attr("coordinate_transformation_mode", format!("'{other}'"))
                    )
                }
            };
            if ctm == "tf_crop_and_resize" && (xo < 0.0 || xo > inf - 1.0) {
                axis_taps.push(None);
                continue;
            }
            axis_taps.push(Some(if mode == "nearest" {
                let f = xo.floor();
                let frac = xo - f;
                let idx = match nearest_mode.as_str() {
                    "round_prefer_floor" => {
                        if frac <= 0.5 {
                            f
                        } else {
                            f + 1.0
                        }
                    }
                    "round_prefer_ceil" => {
                        if frac < 0.5 {
                            f
                        } else {
                            f + 1.0
                        }
                    }
                    "floor" => f,
                    "ceil" => xo.ceil(),
                    other => return Err(node.invalid_attr("nearest_mode", format!("'{other}'"))),
                };
                vec![(idx.clamp(0.0, inf - 1.0) as usize, 1.0)]
            } else if mode == "linear" && !antialias {
                let xc = xo.clamp(0.0, inf - 1.0);
                let i0 = xc.floor();
                let w = xc - i0;
                let i0 = i0 as usize;
                let i1 = (i0 + 1).min(i_n - 1);
                vec![(i0, 1.0 - w), (i1, w)]
            } else {
                kernel_taps(
                    xo,
                    i_n,
                    &mode,
                    if antialias { s.min(1.0) } else { 1.0 },
                    antialias,
                    exclude_outside,
                    cubic_a,
                )
            }));
        }
        // A tap of weight zero adds nothing: every product it is part of is zero, and the sum
        // below skips zero products. Dropping it here leaves the same terms in the same order
        // (same bits) and halves the combinations per axis of a linear resize at scale 1.
        for t in axis_taps.iter_mut().flatten() {
            t.retain(|&(_, w)| w != 0.0);
        }
        taps.push(axis_taps);
    }
    let xv = cx.floats(0)?;
    let in_st = strides(&x.shape);
    // One walk over the output in row-major order, with one reused list of per-axis taps (no
    // allocation per element).
    let n_out: usize = out_shape.iter().product();
    let mut out = Vec::with_capacity(n_out);
    if let ([a0, a1, a2, a3], &[s0, s1, s2, s3]) = (&taps[..], &in_st[..]) {
        // Four axes (NCHW) as nested loops over the output in row-major order, each axis's taps
        // looked up once per coordinate: the same combinations in the same order (the last axis
        // fastest) and the same products `w3·w2·w1·w0` evaluated left to right, so the same
        // bits as the loop below. Where N and C have one tap of weight exactly 1 (a spatial
        // resize), the two factors of 1 are exact and are not multiplied.
        for t0 in a0 {
            for t1 in a1 {
                let (Some(t0), Some(t1)) = (t0, t1) else {
                    out.extend(std::iter::repeat_n(extrapolation, a2.len() * a3.len()));
                    continue;
                };
                let unit = match (&t0[..], &t1[..]) {
                    (&[(i0, w0)], &[(i1, w1)]) if w0 == 1.0 && w1 == 1.0 => Some(i0 * s0 + i1 * s1),
                    _ => None,
                };
                for t2 in a2 {
                    for t3 in a3 {
                        let (Some(t2), Some(t3)) = (t2, t3) else {
                            out.push(extrapolation);
                            continue;
                        };
                        let mut acc = 0.0;
                        if let Some(base) = unit {
                            for &(i2, w2) in t2 {
                                let row = base + i2 * s2;
                                for &(i3, w3) in t3 {
                                    let w = w3 * w2;
                                    if w != 0.0 {
                                        acc += w * xv[row + i3 * s3];
                                    }
                                }
                            }
                        } else {
                            for &(i0, w0) in t0 {
                                for &(i1, w1) in t1 {
                                    for &(i2, w2) in t2 {
                                        let row = i0 * s0 + i1 * s1 + i2 * s2;
                                        for &(i3, w3) in t3 {
                                            let w = w3 * w2 * w1 * w0;
                                            if w != 0.0 {
                                                acc += w * xv[row + i3 * s3];
                                            }
                                        }
                                    }
                                }
                            }
                        }
                        out.push(acc);
                    }
                }
            }
        }
        return Ok(float_tensor(x.dtype(), out_shape, &out));
    }
    let mut idx = vec![0usize; r];
    let mut per_axis: Vec<&Taps> = Vec::with_capacity(r);
    for _ in 0..n_out {
        per_axis.clear();
        per_axis.extend((0..r).map_while(|a| taps[a][idx[a]].as_ref()));
        if per_axis.len() < r {
            out.push(extrapolation);
        } else {
            // Sum over the product of every axis's taps.
            let mut acc = 0.0;
            let combos: usize = per_axis.iter().map(|t| t.len()).product();
            for mut c in 0..combos {
                let (mut flat, mut w) = (0usize, 1.0f64);
                for a in (0..r).rev() {
                    let t = per_axis[a];
                    let (i, wt) = t[c % t.len()];
                    c /= t.len();
                    flat += i * in_st[a];
                    w *= wt;
                }
                if w != 0.0 {
                    acc += w * xv[flat];
                }
            }
            out.push(acc);
        }
        for a in (0..r).rev() {
            idx[a] += 1;
            if idx[a] < out_shape[a] {
                break;
            }
            idx[a] = 0;
        }
    }
    Ok(float_tensor(x.dtype(), out_shape, &out))
}

/// Taps of a linear or cubic kernel around `x` (unclamped) on an axis of `n` inputs. `scale` < 1
/// stretches the kernel (antialiasing); weights are normalized when the kernel is stretched or
/// taps are excluded.
fn kernel_taps(
    x: f64,
    n: usize,
    mode: &str,
    scale: f64,
    normalize: bool,
    exclude_outside: bool,
    a: f64,
) -> Taps {
    let f = x.floor();
    let t = x - f;
    let keys = |d: f64| {
        let d = d.abs();
        if d <= 1.0 {
            ((a + 2.0) * d - (a + 3.0)) * d * d + 1.0
        } else if d < 2.0 {
            ((a * d - 5.0 * a) * d + 8.0 * a) * d - 4.0 * a
        } else {
            0.0
        }
    };
    let reach = if mode == "cubic" { 2.0 } else { 1.0 };
    let start = (-reach / scale).floor() as i64 + 1;
    let end = 2 - start;
    let mut taps: Vec<(i64, f64)> = (start..end)
        .map(|i| {
            let d = (i as f64 - t) * scale;
            let w = if mode == "cubic" {
                keys(d)
            } else {
                (1.0 - d.abs()).clamp(0.0, 1.0)
            };
            (f as i64 + i, w)
        })
        .collect();
    let mut renorm = normalize;
    if exclude_outside {
        for (i, w) in &mut taps {
            if *i < 0 || *i >= n as i64 {
                *w = 0.0;
            }
        }
        renorm = true;
    }
    if renorm {
        let sum: f64 = taps.iter().map(|(_, w)| w).sum();
        if sum != 0.0 {
            taps.iter_mut().for_each(|(_, w)| *w /= sum);
        }
    }
    taps.into_iter()
        .map(|(i, w)| (i.clamp(0, n as i64 - 1) as usize, w))
        .collect()
}
