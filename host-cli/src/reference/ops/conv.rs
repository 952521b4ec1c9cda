//! Conv, ConvTranspose (any number of spatial axes) and DeformConv (2-D), NCHW as ONNX defines
//! them, accumulating in f64.

use super::{float_tensor, Ctx};
use crate::onnx::Error;
use crate::reference::ops::shape::for_each_index;
use crate::tensor::{element_count, strides, Tensor};

/// Spatial geometry of a convolution-like op after resolving `auto_pad`.
pub struct Geometry {
    pub kernel: Vec<usize>,
    pub strides: Vec<usize>,
    pub dilations: Vec<usize>,
    pub pad_begin: Vec<usize>,
    pub pad_end: Vec<usize>,
    pub out: Vec<usize>,
}

fn positive(cx: &Ctx, name: &str, v: Option<Vec<i64>>, n: usize) -> Result<Vec<usize>, Error> {
    match v {
        None => Ok(vec![1; n]),
        Some(v) if v.len() == n && v.iter().all(|&x| x >= 1) => {
            Ok(v.iter().map(|&x| x as usize).collect())
        }
        Some(v) => Err(cx
            .node
            .invalid_attr(name, format!("{v:?} must be {n} values ≥ 1"))),
    }
}

/// Resolves kernel, strides, dilations and padding of a forward (Conv, pool, DeformConv) op.
/// `ceil` selects the pooling `ceil_mode` output size.
pub fn forward_geometry(
    cx: &Ctx,
    in_spatial: &[usize],
    kernel: Vec<usize>,
    ceil: bool,
) -> Result<Geometry, Error> {
    let n = in_spatial.len();
    let node = cx.node;
    if kernel.len() != n {
        return Err(node.invalid_attr("kernel_shape", format!("{kernel:?} for {n} spatial axes")));
    }
    let strides = positive(cx, "strides", node.ints("strides")?, n)?;
    let dilations = positive(cx, "dilations", node.ints("dilations")?, n)?;
    let auto_pad = node.string("auto_pad", "NOTSET")?;
    let mut pad_begin = vec![0usize; n];
    let mut pad_end = vec![0usize; n];
    let mut out = vec![0usize; n];
    let pads = node.ints("pads")?;
    for a in 0..n {
        let span = dilations[a] * (kernel[a].max(1) - 1) + 1;
        let i = in_spatial[a];
        match auto_pad.as_str() {
            "NOTSET" => {
                let (pb, pe) = match &pads {
                    None => (0, 0),
                    Some(p) if p.len() == 2 * n && p.iter().all(|&x| x >= 0) => {
                        (p[a] as usize, p[a + n] as usize)
                    }
                    Some(p) => return Err(node.invalid_attr("pads", format!("{p:?} for {n} axes"))),
                };
                let total = i + pb + pe;
                if total < span {
                    return Err(cx.err(format!(
                        "axis {a}: padded input {total} is smaller than the kernel span {span}"
                    )));
                }
                let num = total - span;
                out[a] = if ceil {
                    let o = num.div_ceil(strides[a]) + 1;
                    // The last window must start inside the input or left padding.
                    if (o - 1) * strides[a] >= i + pb {
                        o - 1
                    } else {
                        o
                    }
                } else {
                    num / strides[a] + 1
                };
                pad_begin[a] = pb;
                pad_end[a] = pe;
            }
            "VALID" => {
                if i < span {
                    return Err(cx.err(format!(
                        "axis {a}: input {i} smaller than kernel span {span}"
                    )));
                }
                out[a] = (i - span) / strides[a] + 1;
            }
            "SAME_UPPER" | "SAME_LOWER" => {
                let o = i.div_ceil(strides[a]);
                let total = ((o.max(1) - 1) * strides[a] + span).saturating_sub(i);
                out[a] = o;
                pad_begin[a] = if auto_pad == "SAME_UPPER" {
                    total / 2
                } else {
                    total - total / 2
                };
                pad_end[a] = total - pad_begin[a];
            }
            other => {
                return Err(node.invalid_attr("auto_pad", format!("'{other}'")));
            }
        }
    }
    Ok(Geometry {
        kernel,
        strides,
        dilations,
        pad_begin,
        pad_end,
        out,
    })
}

/// For each kernel tap, the flat input spatial index read by each output position (`None` in
/// the padding).
pub fn tap_maps(g: &Geometry, in_spatial: &[usize]) -> Vec<Vec<Option<usize>>> {
    let in_st = strides(in_spatial);
    let mut maps = Vec::new();
    for_each_index(&g.kernel, |k| {
        let mut map = Vec::with_capacity(element_count(&g.out).unwrap_or(0));
        for_each_index(&g.out, |o| {
            let mut flat = 0usize;
            for a in 0..o.len() {
                let p =
                    (o[a] * g.strides[a] + k[a] * g.dilations[a]) as i64 - g.pad_begin[a] as i64;
                if p < 0 || p >= in_spatial[a] as i64 {
                    map.push(None);
                    return;
                }
                flat += p as usize * in_st[a];
            }
            map.push(Some(flat));
        });
        maps.push(map);
    });
    maps
}

fn kernel_from(cx: &Ctx, w: &Tensor, n: usize) -> Result<Vec<usize>, Error> {
    let from_w = w.shape[2..].to_vec();
    match cx.node.ints("kernel_shape")? {
        None => Ok(from_w),
        Some(k) if k.iter().map(|&x| x as usize).eq(from_w.iter().copied()) && k.len() == n => {
            Ok(from_w)
        }
        Some(k) => Err(cx.node.invalid_attr(
            "kernel_shape",
            format!("{k:?} differs from the weight's {from_w:?}"),
        )),
    }
}

fn group_of(cx: &Ctx, c: usize, m: usize) -> Result<usize, Error> {
    let g = cx.node.int("group", 1)?;
    if g < 1 || !c.is_multiple_of(g as usize) || !m.is_multiple_of(g as usize) {
        return Err(cx.node.invalid_attr(
            "group",
            format!("{g} does not divide {c} input and {m} output channels"),
        ));
    }
    Ok(g as usize)
}

pub fn conv(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&[
        "auto_pad",
        "dilations",
        "group",
        "kernel_shape",
        "pads",
        "strides",
    ])?;
    cx.count(2, 3)?;
    let (x, w) = (cx.input(0)?, cx.input(1)?);
    if x.rank() < 3 || w.rank() != x.rank() {
        return Err(cx.err(format!("X {:?} and W {:?} ranks", x.shape, w.shape)));
    }
    let (n, c) = (x.shape[0], x.shape[1]);
    let m = w.shape[0];
    let groups = group_of(cx, c, m)?;
    if w.shape[1] * groups != c {
        return Err(cx.err(format!(
            "W {:?} expects {} input channels per group, X has {c} in {groups} groups",
            w.shape, w.shape[1]
        )));
    }
    let in_sp = &x.shape[2..];
    let g = forward_geometry(cx, in_sp, kernel_from(cx, w, in_sp.len())?, false)?;
    let bias = bias_of(cx, 2, m)?;
    // Outputs and tap tables are bounded before anything is allocated (hostile attributes).
    let mut out_shape = vec![n, m];
    out_shape.extend_from_slice(&g.out);
    super::shape::checked_count(cx, &out_shape)?;
    // The tap tables hold one 16-byte `Option<usize>` per tap and output position: a quarter of
    // the element bound keeps them within the same bytes as the largest f32 output.
    let taps = [
        g.kernel.iter().product::<usize>(),
        g.out.iter().product(),
        4,
    ];
    super::shape::checked_count(cx, &taps)?;
    let xv = cx.floats(0)?;
    let wv = cx.floats(1)?;
    let maps = tap_maps(&g, in_sp);
    let (isz, osz) = (
        in_sp.iter().product::<usize>(),
        g.out.iter().product::<usize>(),
    );
    let (cg, mg, taps) = (c / groups, m / groups, maps.len());
    let mut out = vec![0.0f64; n * m * osz];
    for b in 0..n {
        for oc in 0..m {
            let grp = oc / mg;
            let dst = &mut out[(b * m + oc) * osz..][..osz];
            dst.fill(bias[oc]);
            for ic in 0..cg {
                let src = &xv[(b * c + grp * cg + ic) * isz..][..isz];
                for (t, map) in maps.iter().enumerate() {
                    let wt = wv[(oc * cg + ic) * taps + t];
                    if wt == 0.0 {
                        continue;
                    }
                    for (d, p) in dst.iter_mut().zip(map) {
                        if let Some(p) = p {
                            *d += wt * src[*p];
                        }
                    }
                }
            }
        }
    }
    let mut shape = vec![n, m];
    shape.extend_from_slice(&g.out);
    Ok(float_tensor(x.dtype(), shape, &out))
}

fn bias_of(cx: &Ctx, i: usize, m: usize) -> Result<Vec<f64>, Error> {
    match cx.opt(i) {
        None => Ok(vec![0.0; m]),
        Some(b) if b.shape == [m] => cx.floats(i),
        Some(b) => Err(cx.err(format!("bias {:?} must be [{m}]", b.shape))),
    }
}

pub fn conv_transpose(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&[
        "auto_pad",
        "dilations",
        "group",
        "kernel_shape",
        "output_padding",
        "output_shape",
        "pads",
        "strides",
    ])?;
    cx.count(2, 3)?;
    let (x, w) = (cx.input(0)?, cx.input(1)?);
    if x.rank() < 3 || w.rank() != x.rank() {
        return Err(cx.err(format!("X {:?} and W {:?} ranks", x.shape, w.shape)));
    }
    let node = cx.node;
    let (n, c) = (x.shape[0], x.shape[1]);
    if w.shape[0] != c {
        return Err(cx.err(format!(
            "W {:?} must have {c} input channels first",
            w.shape
        )));
    }
    let groups = node.int("group", 1)?;
    if groups < 1 || c % groups as usize != 0 {
        return Err(node.invalid_attr("group", format!("{groups} does not divide {c}")));
    }
    let groups = groups as usize;
    let mg = w.shape[1];
    let m = mg * groups;
    let in_sp = x.shape[2..].to_vec();
    let ns = in_sp.len();
    let kernel = kernel_from(cx, w, ns)?;
    let strides_v = positive(cx, "strides", node.ints("strides")?, ns)?;
    let dil = positive(cx, "dilations", node.ints("dilations")?, ns)?;
    let out_pad: Vec<usize> = match node.ints("output_padding")? {
        None => vec![0; ns],
        Some(p) if p.len() == ns && p.iter().all(|&v| v >= 0) => {
            p.iter().map(|&v| v as usize).collect()
        }
        Some(p) => return Err(node.invalid_attr("output_padding", format!("{p:?}"))),
    };
    let auto_pad = node.string("auto_pad", "NOTSET")?;
    let output_shape = node.ints("output_shape")?;
    let mut pad_begin = vec![0i64; ns];
    let mut out_sp = vec![0usize; ns];
    for a in 0..ns {
        let full =
            (strides_v[a] * (in_sp[a].max(1) - 1) + out_pad[a] + (kernel[a] - 1) * dil[a] + 1)
                as i64;
        let target = match (&output_shape, auto_pad.as_str()) {
            (Some(os), _) => {
                let os = if os.len() == ns {
                    os[a]
                } else if os.len() == ns + 2 {
                    os[a + 2]
                } else {
                    return Err(node.invalid_attr("output_shape", format!("{os:?}")));
                };
                Some(os)
            }
            (None, "SAME_UPPER" | "SAME_LOWER") => Some((in_sp[a] * strides_v[a]) as i64),
            (None, "NOTSET" | "VALID") => None,
            (None, other) => return Err(node.invalid_attr("auto_pad", format!("'{other}'"))),
        };
        match target {
            Some(t) => {
                // A negative total pads the output end (Python floor division, as the
                // ONNX reference).
                let total = full - t;
                if t < 0 {
                    return Err(node.invalid_attr("output_shape", format!("{t} for axis {a}")));
                }
                pad_begin[a] = if auto_pad == "SAME_UPPER" {
                    total.div_euclid(2)
                } else {
                    total - total.div_euclid(2)
                };
                out_sp[a] = t as usize;
            }
            None => {
                let (pb, pe) = match (auto_pad.as_str(), node.ints("pads")?) {
                    ("VALID", _) | (_, None) => (0, 0),
                    (_, Some(p)) if p.len() == 2 * ns && p.iter().all(|&v| v >= 0) => {
                        (p[a], p[a + ns])
                    }
                    (_, Some(p)) => return Err(node.invalid_attr("pads", format!("{p:?}"))),
                };
                let o = full - pb - pe;
                if o < 0 {
                    return Err(cx.err(format!("axis {a}: negative output size")));
                }
                pad_begin[a] = pb;
                out_sp[a] = o as usize;
            }
        }
    }
    let bias = bias_of(cx, 2, m)?;
    // Outputs and tap tables are bounded before anything is allocated (hostile attributes).
    let mut out_shape = vec![n, m];
    out_shape.extend_from_slice(&out_sp);
    super::shape::checked_count(cx, &out_shape)?;
    super::shape::checked_count(cx, &[kernel.iter().product(), in_sp.iter().product()])?;
    let xv = cx.floats(0)?;
    let wv = cx.floats(1)?;
    let (isz, osz) = (
        in_sp.iter().product::<usize>(),
        out_sp.iter().product::<usize>(),
    );
    let out_st = strides(&out_sp);
    // For each tap, the output spatial index each input position writes (scatter form).
    let mut maps: Vec<Vec<Option<usize>>> = Vec::new();
    for_each_index(&kernel, |k| {
        let mut map = Vec::with_capacity(isz);
        for_each_index(&in_sp, |i| {
            let mut flat = 0usize;
            for a in 0..ns {
                let p = (i[a] * strides_v[a] + k[a] * dil[a]) as i64 - pad_begin[a];
                if p < 0 || p >= out_sp[a] as i64 {
                    map.push(None);
                    return;
                }
                flat += p as usize * out_st[a];
            }
            map.push(Some(flat));
        });
        maps.push(map);
    });
    let (cg, taps) = (c / groups, maps.len());
    let mut out = vec![0.0f64; n * m * osz];
    for b in 0..n {
        for oc in 0..m {
            let grp = oc / mg;
            let dst = &mut out[(b * m + oc) * osz..][..osz];
            dst.fill(bias[oc]);
            for ic in 0..cg {
                let cin = grp * cg + ic;
                let src = &xv[(b * c + cin) * isz..][..isz];
                for (t, map) in maps.iter().enumerate() {
                    let wt = wv[(cin * mg + (oc - grp * mg)) * taps + t];
                    for (s, p) in src.iter().zip(map) {
                        if let Some(p) = p {
                            dst[*p] += wt * s;
                        }
                    }
                }
            }
        }
    }
    let mut shape = vec![n, m];
    shape.extend_from_slice(&out_sp);
    Ok(float_tensor(x.dtype(), shape, &out))
}

/// torchvision's bilinear sample with zero padding per corner: zero when the point is at or
/// beyond one pixel outside the image.
pub fn bilinear_zero(img: &[f64], h: usize, w: usize, y: f64, x: f64) -> f64 {
    if !(y > -1.0 && y < h as f64 && x > -1.0 && x < w as f64) {
        return 0.0;
    }
    let (y0, x0) = (y.floor(), x.floor());
    let (ly, lx) = (y - y0, x - x0);
    let (y0, x0) = (y0 as i64, x0 as i64);
    let at = |yy: i64, xx: i64| {
        if yy >= 0 && xx >= 0 && (yy as usize) < h && (xx as usize) < w {
            img[yy as usize * w + xx as usize]
        } else {
            0.0
        }
    };
    (1.0 - ly) * (1.0 - lx) * at(y0, x0)
        + (1.0 - ly) * lx * at(y0, x0 + 1)
        + ly * (1.0 - lx) * at(y0 + 1, x0)
        + ly * lx * at(y0 + 1, x0 + 1)
}

pub fn deform_conv(cx: &Ctx) -> Result<Tensor, Error> {
    cx.node.check_attrs(&[
        "dilations",
        "group",
        "kernel_shape",
        "offset_group",
        "pads",
        "strides",
    ])?;
    cx.count(3, 5)?;
    let (x, w, off) = (cx.input(0)?, cx.input(1)?, cx.input(2)?);
    if x.rank() != 4 || w.rank() != 4 {
        return Err(cx.err("DeformConv is implemented for 2-D images (NCHW) only"));
    }
    let (n, c, h, wd) = (x.shape[0], x.shape[1], x.shape[2], x.shape[3]);
    let m = w.shape[0];
    let groups = group_of(cx, c, m)?;
    if w.shape[1] * groups != c {
        return Err(cx.err(format!(
            "W {:?} for {c} channels in {groups} groups",
            w.shape
        )));
    }
    let og = cx.node.int("offset_group", 1)?;
    if og < 1 || c % og as usize != 0 {
        return Err(cx
            .node
            .invalid_attr("offset_group", format!("{og} does not divide {c}")));
    }
    let og = og as usize;
    let g = forward_geometry(cx, &[h, wd], kernel_from(cx, w, 2)?, false)?;
    let (kh, kw) = (g.kernel[0], g.kernel[1]);
    let (oh, ow) = (g.out[0], g.out[1]);
    let taps = kh * kw;
    if off.shape != [n, og * taps * 2, oh, ow] {
        return Err(cx.err(format!(
            "offset {:?} must be [{n}, {}, {oh}, {ow}]",
            off.shape,
            og * taps * 2
        )));
    }
    let bias = bias_of(cx, 3, m)?;
    super::shape::checked_count(cx, &[n, m.max(c * taps), oh, ow])?;
    let mask = match cx.opt(4) {
        None => None,
        Some(mk) if mk.shape == [n, og * taps, oh, ow] => Some(cx.floats(4)?),
        Some(mk) => {
            return Err(cx.err(format!(
                "mask {:?} must be [{n}, {}, {oh}, {ow}]",
                mk.shape,
                og * taps
            )))
        }
    };
    let xv = cx.floats(0)?;
    let wv = cx.floats(1)?;
    let ov = cx.floats(2)?;
    let osz = oh * ow;
    let (cg, mg, cpo) = (c / groups, m / groups, c / og);
    // Sampled columns: cols[(ic * taps + t) * osz + p] for one batch image.
    let mut cols = vec![0.0f64; c * taps * osz];
    let mut out = vec![0.0f64; n * m * osz];
    for b in 0..n {
        for ic in 0..c {
            let ogi = ic / cpo;
            let img = &xv[(b * c + ic) * h * wd..][..h * wd];
            for i in 0..kh {
                for j in 0..kw {
                    let t = i * kw + j;
                    let oy_ch = (b * og * taps * 2 + (ogi * taps + t) * 2) * osz;
                    for p in 0..osz {
                        let (py, px) = (p / ow, p % ow);
                        let dy = ov[oy_ch + p];
                        let dx = ov[oy_ch + osz + p];
                        let y = (py * g.strides[0] + i * g.dilations[0]) as f64
                            - g.pad_begin[0] as f64
                            + dy;
                        let xx = (px * g.strides[1] + j * g.dilations[1]) as f64
                            - g.pad_begin[1] as f64
                            + dx;
                        let mut v = bilinear_zero(img, h, wd, y, xx);
                        if let Some(mk) = &mask {
                            v *= mk[(b * og * taps + ogi * taps + t) * osz + p];
                        }
                        cols[(ic * taps + t) * osz + p] = v;
                    }
                }
            }
        }
        for oc in 0..m {
            let grp = oc / mg;
            let dst = &mut out[(b * m + oc) * osz..][..osz];
            dst.fill(bias[oc]);
            for icl in 0..cg {
                let ic = grp * cg + icl;
                for t in 0..taps {
                    let wt = wv[(oc * cg + icl) * taps + t];
                    let col = &cols[(ic * taps + t) * osz..][..osz];
                    for (d, v) in dst.iter_mut().zip(col) {
                        *d += wt * v;
                    }
                }
            }
        }
    }
    Ok(float_tensor(x.dtype(), vec![n, m, oh, ow], &out))
}
