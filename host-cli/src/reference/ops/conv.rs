//! Conv, ConvTranspose (any number of spatial axes) and DeformConv (2-D), NCHW as ONNX defines
//! them: the input gathered into columns (im2col, or sampled columns for DeformConv) in bounded
//! tiles, then one f64 GEMM per image and group ([`super::gemm`]), rounded once to the output.

use super::gemm::{product, Form, RowMajor};
use super::{float_tensor, Ctx};
use crate::onnx::Error;
use crate::reference::ops::shape::for_each_index;
use crate::tensor::{strides, Tensor};

/// The most f64 values one tile of gathered columns holds (4 MiB): the tile shrinks to fit, down
/// to one output position, so a conv's scratch is bounded whatever its size.
const IM2COL_VALUES: usize = 1 << 19;

/// Spatial geometry of a convolution-like op after resolving `auto_pad`.
#[derive(Debug)]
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
    let osz: usize = g.out.iter().product();
    let rank = g.out.len();
    let mut maps = Vec::new();
    for_each_index(&g.kernel, |k| {
        // Per axis, the input offset each output coordinate reads for this tap (None: padding).
        let axes: Vec<Vec<Option<usize>>> = (0..rank)
            .map(|a| {
                (0..g.out[a])
                    .map(|o| {
                        let p = (o * g.strides[a] + k[a] * g.dilations[a]) as i64
                            - g.pad_begin[a] as i64;
                        (p >= 0 && p < in_spatial[a] as i64).then(|| p as usize * in_st[a])
                    })
                    .collect()
            })
            .collect();
        let mut map = Vec::with_capacity(osz);
        let mut o = vec![0usize; rank];
        for _ in 0..osz {
            let mut flat = Some(0usize);
            for (a, &oa) in o.iter().enumerate() {
                flat = flat.zip(axes[a][oa]).map(|(f, p)| f + p);
            }
            map.push(flat);
            for a in (0..rank).rev() {
                o[a] += 1;
                if o[a] < g.out[a] {
                    break;
                }
                o[a] = 0;
            }
        }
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
    // The tap tables of convs of rank 3 and up hold one 16-byte `Option<usize>` per tap and
    // output position: a quarter of the element bound keeps them within the same bytes as the
    // largest f32 output. Every rank keeps the bound on taps × positions, the gather's work.
    let tap_table = [
        g.kernel.iter().product::<usize>(),
        g.out.iter().product(),
        4,
    ];
    super::shape::checked_count(cx, &tap_table)?;
    let xv = cx.floats(0)?;
    let wv = cx.floats(1)?;
    let (isz, osz) = (
        in_sp.iter().product::<usize>(),
        g.out.iter().product::<usize>(),
    );
    let taps = g.kernel.iter().product::<usize>();
    let gather = Gather::new(&g, in_sp);
    let (cg, mg) = (c / groups, m / groups);
    // Per image and group: out[mg × osz] = W[mg × cg·taps] · cols[cg·taps × osz] + bias, the
    // columns gathered (im2col) a bounded tile of output positions at a time. A 1×1 kernel with
    // stride 1 and no padding reads the input itself as the columns.
    let depth = cg * taps;
    let direct = gather.is_identity(osz, isz);
    let tile = (IM2COL_VALUES / depth.max(1)).clamp(1, osz.max(1));
    let mut cols = if direct {
        Vec::new()
    } else {
        vec![0.0f64; depth * tile]
    };
    let mut out = vec![0.0f64; n * m * osz];
    for b in 0..n {
        for grp in 0..groups {
            let w_g = RowMajor::dense(&wv[grp * mg * depth..][..mg * depth], mg, depth);
            let x_g = &xv[(b * c + grp * cg) * isz..][..cg * isz];
            let out_g = &mut out[(b * m + grp * mg) * osz..][..mg * osz];
            for (row, &bv) in out_g.chunks_mut(osz.max(1)).zip(&bias[grp * mg..]) {
                row.fill(bv);
            }
            if direct {
                let x = RowMajor::dense(x_g, cg, isz);
                product(out_g, osz, w_g, x, (Form::AsIs, Form::AsIs), true)?;
                continue;
            }
            for p0 in (0..osz).step_by(tile) {
                let len = tile.min(osz - p0);
                for ic in 0..cg {
                    let src = &x_g[ic * isz..][..isz];
                    for t in 0..taps {
                        let row = &mut cols[(ic * taps + t) * len..][..len];
                        gather.tap(t, src, p0, row);
                    }
                }
                let x = RowMajor::dense(&cols[..depth * len], depth, len);
                product(
                    &mut out_g[p0..],
                    osz,
                    w_g,
                    x,
                    (Form::AsIs, Form::AsIs),
                    true,
                )?;
            }
        }
    }
    let mut shape = vec![n, m];
    shape.extend_from_slice(&g.out);
    Ok(float_tensor(x.dtype(), shape, &out))
}

/// One kernel tap's reads along one spatial axis: the output coordinates `lo..hi` read input
/// `o · stride + offset`; those outside fall in the padding and read zero.
#[derive(Clone, Copy, Debug, PartialEq)]
struct AxisTap {
    lo: usize,
    hi: usize,
    stride: usize,
    offset: isize,
}

impl AxisTap {
    fn new(out: usize, input: usize, stride: usize, k: usize, dilation: usize, pad: usize) -> Self {
        let offset = (k * dilation) as isize - pad as isize;
        let reads = |o: usize| {
            let p = (o * stride) as isize + offset;
            p >= 0 && p < input as isize
        };
        // The coordinates read grow with `o`, so the ones inside the input are one run.
        let lo = (0..out).find(|&o| reads(o)).unwrap_or(out);
        let hi = (lo..out).find(|&o| !reads(o)).unwrap_or(out);
        AxisTap {
            lo,
            hi,
            stride,
            offset,
        }
    }

    /// The input coordinate output `o` reads (only for `lo ≤ o < hi`).
    fn at(&self, o: usize) -> usize {
        ((o * self.stride) as isize + self.offset) as usize
    }
}

/// The im2col gather of one conv: which input value each (tap, output position) reads.
///
/// One- and two-dimensional convs (every conv of the models here) keep one [`AxisTap`] per
/// axis and tap and copy whole runs of an input row; other ranks keep the flat index of every
/// (tap, position) pair ([`tap_maps`]). Both read the same values, so the columns, and the
/// products over them, are the same bits.
enum Gather {
    Plane {
        rows: Vec<AxisTap>,
        cols: Vec<AxisTap>,
        in_w: usize,
        out_w: usize,
    },
    Maps(Vec<Vec<Option<usize>>>),
}

impl Gather {
    fn new(g: &Geometry, in_sp: &[usize]) -> Self {
        let axis = |a: usize| -> Vec<AxisTap> {
            (0..g.kernel[a])
                .map(|k| {
                    AxisTap::new(
                        g.out[a],
                        in_sp[a],
                        g.strides[a],
                        k,
                        g.dilations[a],
                        g.pad_begin[a],
                    )
                })
                .collect()
        };
        match in_sp.len() {
            1 => Gather::Plane {
                rows: vec![AxisTap::new(1, 1, 1, 0, 1, 0)],
                cols: axis(0),
                in_w: in_sp[0],
                out_w: g.out[0],
            },
            2 => Gather::Plane {
                rows: axis(0),
                cols: axis(1),
                in_w: in_sp[1],
                out_w: g.out[1],
            },
            _ => Gather::Maps(tap_maps(g, in_sp)),
        }
    }

    /// Whether output position `p` reads input `p` through the one tap: the input itself is
    /// then the columns.
    fn is_identity(&self, osz: usize, isz: usize) -> bool {
        if osz != isz {
            return false;
        }
        match self {
            Gather::Plane { rows, cols, .. } => {
                let identity = |t: &[AxisTap], n: usize| {
                    t.len() == 1 && t[0].lo == 0 && t[0].hi == n && (0..n).all(|o| t[0].at(o) == o)
                };
                let out_h = osz / self.out_w().max(1);
                identity(rows, out_h) && identity(cols, self.out_w())
            }
            Gather::Maps(maps) => {
                maps.len() == 1 && maps[0].iter().enumerate().all(|(i, p)| *p == Some(i))
            }
        }
    }

    fn out_w(&self) -> usize {
        match self {
            Gather::Plane { out_w, .. } => *out_w,
            Gather::Maps(_) => 1,
        }
    }

    /// Writes into `dst` the values tap `t` reads from one channel `src` for the output
    /// positions `p0..p0 + dst.len()` (zero in the padding).
    fn tap(&self, t: usize, src: &[f64], p0: usize, dst: &mut [f64]) {
        match self {
            Gather::Maps(maps) => {
                for (d, p) in dst.iter_mut().zip(&maps[t][p0..]) {
                    *d = p.map_or(0.0, |q| src[q]);
                }
            }
            Gather::Plane {
                rows,
                cols,
                in_w,
                out_w,
            } => {
                let (ty, tx) = (rows[t / cols.len()], cols[t % cols.len()]);
                let mut p = p0;
                let mut rest = dst;
                while !rest.is_empty() {
                    let (oy, ox0) = (p / out_w, p % out_w);
                    let n = (out_w - ox0).min(rest.len());
                    let (seg, tail) = rest.split_at_mut(n);
                    if oy < ty.lo || oy >= ty.hi {
                        seg.fill(0.0);
                    } else {
                        let row = &src[ty.at(oy) * in_w..][..*in_w];
                        // Output columns ox0..ox0+n: padding, the run inside the row, padding.
                        let lo = tx.lo.clamp(ox0, ox0 + n);
                        let hi = tx.hi.clamp(lo, ox0 + n);
                        seg[..lo - ox0].fill(0.0);
                        let run = &mut seg[lo - ox0..hi - ox0];
                        if tx.stride == 1 && !run.is_empty() {
                            run.copy_from_slice(&row[tx.at(lo)..][..run.len()]);
                        } else {
                            for (j, d) in run.iter_mut().enumerate() {
                                *d = row[tx.at(lo + j)];
                            }
                        }
                        seg[hi - ox0..].fill(0.0);
                    }
                    rest = tail;
                    p += n;
                }
            }
        }
    }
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
    // Per image and group: cols[mg·taps × isz] = Wᵀ[mg·taps × cg] · X[cg × isz] (a bounded
    // tile of input positions at a time), then each column scatter-adds into the output
    // positions its taps reach (col2im).
    let (cg, taps) = (c / groups, maps.len());
    let rows = mg * taps;
    let tile = (IM2COL_VALUES / rows.max(1)).clamp(1, isz.max(1));
    let mut cols = vec![0.0f64; rows * tile];
    let mut out = vec![0.0f64; n * m * osz];
    for b in 0..n {
        for grp in 0..groups {
            let w_g = RowMajor::dense(&wv[grp * cg * rows..][..cg * rows], cg, rows);
            let x_g = &xv[(b * c + grp * cg) * isz..][..cg * isz];
            let out_g = &mut out[(b * m + grp * mg) * osz..][..mg * osz];
            for (row, &bv) in out_g.chunks_mut(osz.max(1)).zip(&bias[grp * mg..]) {
                row.fill(bv);
            }
            for p0 in (0..isz).step_by(tile) {
                let len = tile.min(isz - p0);
                let x = RowMajor {
                    data: &x_g[p0..],
                    rows: cg,
                    cols: len,
                    stride: isz,
                };
                let cols = &mut cols[..rows * len];
                product(cols, len, w_g, x, (Form::Transposed, Form::AsIs), false)?;
                for ocl in 0..mg {
                    let dst = &mut out_g[ocl * osz..][..osz];
                    for (t, map) in maps.iter().enumerate() {
                        let col = &cols[(ocl * taps + t) * len..][..len];
                        for (v, p) in col.iter().zip(&map[p0..p0 + len]) {
                            if let Some(p) = p {
                                dst[*p] += v;
                            }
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
    // Sampled columns of a tile of output positions: cols[(ic·taps + t)·len + p − p0]; then per
    // group out[mg × len] = W[mg × cg·taps] · cols[cg·taps rows of the group × len].
    let depth = cg * taps;
    let tile = (IM2COL_VALUES / (c * taps).max(1)).clamp(1, osz.max(1));
    let mut cols = vec![0.0f64; c * taps * tile];
    let mut out = vec![0.0f64; n * m * osz];
    for b in 0..n {
        for (row, &bv) in out[b * m * osz..][..m * osz]
            .chunks_mut(osz.max(1))
            .zip(&bias)
        {
            row.fill(bv);
        }
        for p0 in (0..osz).step_by(tile) {
            let len = tile.min(osz - p0);
            for ic in 0..c {
                let ogi = ic / cpo;
                let img = &xv[(b * c + ic) * h * wd..][..h * wd];
                for i in 0..kh {
                    for j in 0..kw {
                        let t = i * kw + j;
                        let oy_ch = (b * og * taps * 2 + (ogi * taps + t) * 2) * osz;
                        let row = &mut cols[(ic * taps + t) * len..][..len];
                        for (p, dst) in (p0..p0 + len).zip(row.iter_mut()) {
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
                            *dst = v;
                        }
                    }
                }
            }
            for grp in 0..groups {
                let w_g = RowMajor::dense(&wv[grp * mg * depth..][..mg * depth], mg, depth);
                let x = RowMajor::dense(&cols[grp * depth * len..][..depth * len], depth, len);
                let dst = &mut out[(b * m + grp * mg) * osz + p0..];
                product(dst, osz, w_g, x, (Form::AsIs, Form::AsIs), true)?;
            }
        }
    }
    Ok(float_tensor(x.dtype(), vec![n, m, oh, ow], &out))
}

#[cfg(test)]
mod tests {
    //! The GEMM forms against the definitions (direct sums over every tap, in f64), on shapes
    //! large enough that the gathered columns take several tiles, with groups, strides,
    //! dilations and asymmetric padding.
    use super::*;
    use crate::onnx::{Attr, Node};

    fn node(op: &str, attrs: Vec<(&str, Attr)>) -> Node {
        Node {
            name: "n".into(),
            op: op.into(),
            domain: String::new(),
            inputs: vec![],
            outputs: vec!["y".into()],
            attrs: attrs.into_iter().map(|(k, v)| (k.to_string(), v)).collect(),
        }
    }

    fn values(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            })
            .collect()
    }

    fn run(op: &str, attrs: Vec<(&str, Attr)>, ins: &[&Tensor]) -> Tensor {
        let n = node(op, attrs);
        let inputs: Vec<Option<&Tensor>> = ins.iter().map(|t| Some(*t)).collect();
        let cx = Ctx {
            node: &n,
            opset: 19,
            inputs: &inputs,
        };
        match op {
            "Conv" => conv(&cx),
            "ConvTranspose" => conv_transpose(&cx),
            _ => deform_conv(&cx),
        }
        .unwrap()
    }

    /// Largest |got − want| over the largest |want|.
    fn error_to_peak(got: &Tensor, want: &[f64]) -> f64 {
        let g = got.as_f32().unwrap();
        assert_eq!(g.len(), want.len());
        let peak = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let err = g
            .iter()
            .zip(want)
            .fold(0.0f64, |m, (a, b)| m.max((*a as f64 - b).abs()));
        err / peak
    }

    /// 2-D conv by its definition: `y[b, m, oy, ox] = bias[m] + Σ x[b, c, iy, ix] · w[m, c, ky, kx]`.
    #[allow(clippy::too_many_arguments)]
    fn conv2d_definition(
        x: &[f32],
        xs: [usize; 4],
        w: &[f32],
        ws: [usize; 4],
        bias: &[f32],
        groups: usize,
        stride: [usize; 2],
        dil: [usize; 2],
        pads: [usize; 4],
    ) -> (Vec<usize>, Vec<f64>) {
        let [n, c, h, wd] = xs;
        let [m, cg, kh, kw] = ws;
        let oh = (h + pads[0] + pads[2] - dil[0] * (kh - 1) - 1) / stride[0] + 1;
        let ow = (wd + pads[1] + pads[3] - dil[1] * (kw - 1) - 1) / stride[1] + 1;
        let mg = m / groups;
        let mut out = vec![0.0f64; n * m * oh * ow];
        for b in 0..n {
            for oc in 0..m {
                let g = oc / mg;
                for oy in 0..oh {
                    for ox in 0..ow {
                        let mut acc = bias[oc] as f64;
                        for icl in 0..cg {
                            let ic = g * cg + icl;
                            for ky in 0..kh {
                                for kx in 0..kw {
                                    let iy = (oy * stride[0] + ky * dil[0]) as i64 - pads[0] as i64;
                                    let ix = (ox * stride[1] + kx * dil[1]) as i64 - pads[1] as i64;
                                    if iy < 0 || ix < 0 || iy >= h as i64 || ix >= wd as i64 {
                                        continue;
                                    }
                                    let xv = x[((b * c + ic) * h + iy as usize) * wd + ix as usize];
                                    let wv = w[((oc * cg + icl) * kh + ky) * kw + kx];
                                    acc += xv as f64 * wv as f64;
                                }
                            }
                        }
                        out[((b * m + oc) * oh + oy) * ow + ox] = acc;
                    }
                }
            }
        }
        (vec![n, m, oh, ow], out)
    }

    #[test]
    fn conv_over_several_tiles_with_groups_strides_dilations_and_padding() {
        // 64 channels per group × 9 taps × 30·34 outputs: 0.59 M column values, two tiles.
        let (xs, ws) = ([2, 128, 32, 68], [24, 64, 3, 3]);
        let x = Tensor::f32(xs.to_vec(), values(xs.iter().product(), 1));
        let w = Tensor::f32(ws.to_vec(), values(ws.iter().product(), 2));
        let b = Tensor::f32(vec![24], values(24, 3));
        let (stride, dil, pads) = ([1, 2], [2, 1], [1, 0, 2, 1]);
        let attrs = vec![
            ("group", Attr::Int(2)),
            ("strides", Attr::Ints(vec![1, 2])),
            ("dilations", Attr::Ints(vec![2, 1])),
            ("pads", Attr::Ints(pads.iter().map(|&p| p as i64).collect())),
        ];
        let got = run("Conv", attrs, &[&x, &w, &b]);
        let xv = x.as_f32().unwrap();
        let (shape, want) = conv2d_definition(
            xv,
            xs,
            w.as_f32().unwrap(),
            ws,
            b.as_f32().unwrap(),
            2,
            stride,
            dil,
            pads,
        );
        assert!(
            shape[2] * shape[3] * 64 * 9 > IM2COL_VALUES,
            "several tiles"
        );
        assert_eq!(got.shape, shape);
        assert!(error_to_peak(&got, &want) < 1e-6);
    }

    /// The row-run gather of 1-D and 2-D convs reads, for every tap and output position, the
    /// value the per-position maps read (zero in the padding), on geometries with strides,
    /// dilations, asymmetric and oversized padding, kernels wider than the input, tiles that
    /// start mid-row and single-column outputs; and it finds the identity exactly where the maps do.
    #[test]
    fn plane_gather_reads_what_the_maps_read() {
        let mut checked = 0;
        for (h, w) in [(1, 1), (1, 7), (5, 1), (6, 9), (7, 4)] {
            for (kh, kw) in [(1, 1), (1, 3), (3, 3), (2, 5), (4, 2)] {
                for (sy, sx) in [(1, 1), (2, 1), (1, 3), (3, 2)] {
                    for (dy, dx) in [(1, 1), (2, 1), (1, 2)] {
                        for pads in [[0, 0, 0, 0], [1, 0, 2, 1], [3, 4, 0, 5]] {
                            let in_sp = [h, w];
                            let span = |k: usize, d: usize| d * (k - 1) + 1;
                            let (th, tw) = (h + pads[0] + pads[2], w + pads[1] + pads[3]);
                            if th < span(kh, dy) || tw < span(kw, dx) {
                                continue;
                            }
                            let g = Geometry {
                                kernel: vec![kh, kw],
                                strides: vec![sy, sx],
                                dilations: vec![dy, dx],
                                pad_begin: vec![pads[0], pads[1]],
                                pad_end: vec![pads[2], pads[3]],
                                out: vec![
                                    (th - span(kh, dy)) / sy + 1,
                                    (tw - span(kw, dx)) / sx + 1,
                                ],
                            };
                            let src: Vec<f64> = (0..h * w).map(|i| i as f64 + 1.0).collect();
                            let maps = tap_maps(&g, &in_sp);
                            let plane = Gather::new(&g, &in_sp);
                            assert!(matches!(plane, Gather::Plane { .. }));
                            let osz = g.out[0] * g.out[1];
                            for (t, map) in maps.iter().enumerate() {
                                let want: Vec<f64> =
                                    map.iter().map(|p| p.map_or(0.0, |q| src[q])).collect();
                                // Whole, and in tiles of 3 starting mid-row.
                                let mut got = vec![f64::NAN; osz];
                                plane.tap(t, &src, 0, &mut got);
                                assert_eq!(got, want, "{g:?} tap {t}");
                                for p0 in (0..osz).step_by(3) {
                                    let len = 3.min(osz - p0);
                                    let mut part = vec![f64::NAN; len];
                                    plane.tap(t, &src, p0, &mut part);
                                    assert_eq!(part, want[p0..p0 + len], "{g:?} tap {t} at {p0}");
                                }
                            }
                            let isz = h * w;
                            assert_eq!(
                                plane.is_identity(osz, isz),
                                Gather::Maps(maps).is_identity(osz, isz),
                                "{g:?}"
                            );
                            checked += 1;
                        }
                    }
                }
            }
        }
        assert!(checked > 500, "{checked} geometries");
    }

    #[test]
    fn conv1d_gathers_as_a_plane_of_one_row() {
        let g = Geometry {
            kernel: vec![3],
            strides: vec![2],
            dilations: vec![2],
            pad_begin: vec![3],
            pad_end: vec![1],
            out: vec![4],
        };
        let src: Vec<f64> = (0..9).map(|i| i as f64 + 1.0).collect();
        let maps = tap_maps(&g, &[9]);
        let plane = Gather::new(&g, &[9]);
        for (t, map) in maps.iter().enumerate() {
            let want: Vec<f64> = map.iter().map(|p| p.map_or(0.0, |q| src[q])).collect();
            let mut got = vec![f64::NAN; 4];
            plane.tap(t, &src, 0, &mut got);
            assert_eq!(got, want, "tap {t}");
        }
    }

    #[test]
    fn pointwise_convs_direct_and_strided() {
        let (xs, ws) = ([1, 7, 9, 11], [5, 7, 1, 1]);
        let x = Tensor::f32(xs.to_vec(), values(63 * 11, 4));
        let w = Tensor::f32(ws.to_vec(), values(35, 5));
        let b = Tensor::f32(vec![5], values(5, 6));
        for (stride, pads) in [
            ([1, 1], [0, 0, 0, 0]),
            ([2, 3], [0, 0, 0, 0]),
            ([1, 1], [1, 0, 0, 2]),
        ] {
            let attrs = vec![
                (
                    "strides",
                    Attr::Ints(stride.iter().map(|&s| s as i64).collect()),
                ),
                ("pads", Attr::Ints(pads.iter().map(|&p| p as i64).collect())),
            ];
            let got = run("Conv", attrs, &[&x, &w, &b]);
            let (shape, want) = conv2d_definition(
                x.as_f32().unwrap(),
                xs,
                w.as_f32().unwrap(),
                ws,
                b.as_f32().unwrap(),
                1,
                stride,
                [1, 1],
                pads,
            );
            assert_eq!(got.shape, shape, "{stride:?} {pads:?}");
            assert!(error_to_peak(&got, &want) < 1e-6, "{stride:?} {pads:?}");
        }
    }

    #[test]
    fn conv_transpose_over_several_tiles_with_groups_and_output_padding() {
        // 32 outputs per group × 9 taps × 40·48 inputs: 0.55 M column values, two tiles.
        let (n, c, h, wd, mg, groups) = (1, 12, 40, 48, 32, 2);
        let (s, pads, op) = ([2, 2], [1, 0, 0, 1], [1, 0]);
        let x = Tensor::f32(vec![n, c, h, wd], values(n * c * h * wd, 7));
        let w = Tensor::f32(vec![c, mg, 3, 3], values(c * mg * 9, 8));
        let b = Tensor::f32(vec![mg * groups], values(mg * groups, 9));
        let attrs = vec![
            ("group", Attr::Int(groups as i64)),
            ("strides", Attr::Ints(vec![2, 2])),
            ("pads", Attr::Ints(pads.iter().map(|&p| p as i64).collect())),
            ("output_padding", Attr::Ints(vec![1, 0])),
        ];
        let got = run("ConvTranspose", attrs, &[&x, &w, &b]);
        assert!(mg * 9 * h * wd > IM2COL_VALUES, "several tiles");
        // The definition: every input pixel scatters its weighted kernel into the output.
        let m = mg * groups;
        let oh = s[0] * (h - 1) + op[0] + 3 - pads[0] - pads[2];
        let ow = s[1] * (wd - 1) + op[1] + 3 - pads[1] - pads[3];
        let (xv, wv, bv) = (
            x.as_f32().unwrap(),
            w.as_f32().unwrap(),
            b.as_f32().unwrap(),
        );
        let mut want = vec![0.0f64; m * oh * ow];
        for oc in 0..m {
            want[oc * oh * ow..][..oh * ow].fill(bv[oc] as f64);
        }
        let cg = c / groups;
        for ic in 0..c {
            let g = ic / cg;
            for ocl in 0..mg {
                let oc = g * mg + ocl;
                for iy in 0..h {
                    for ix in 0..wd {
                        for ky in 0..3 {
                            for kx in 0..3 {
                                let oy = (iy * s[0] + ky) as i64 - pads[0] as i64;
                                let ox = (ix * s[1] + kx) as i64 - pads[1] as i64;
                                if oy < 0 || ox < 0 || oy >= oh as i64 || ox >= ow as i64 {
                                    continue;
                                }
                                want[(oc * oh + oy as usize) * ow + ox as usize] +=
                                    xv[(ic * h + iy) * wd + ix] as f64
                                        * wv[((ic * mg + ocl) * 3 + ky) * 3 + kx] as f64;
                            }
                        }
                    }
                }
            }
        }
        assert_eq!(got.shape, vec![n, m, oh, ow]);
        assert!(error_to_peak(&got, &want) < 1e-6);
    }

    #[test]
    fn deform_conv_over_several_tiles_with_groups_and_offset_groups() {
        // 64 channels × 9 taps × 32·32 outputs: 0.59 M sampled values, two tiles.
        let (c, h, wd, m, groups, og) = (64, 32, 32, 8, 2, 2);
        let x = Tensor::f32(vec![1, c, h, wd], values(c * h * wd, 10));
        let w = Tensor::f32(vec![m, c / groups, 3, 3], values(m * c / groups * 9, 11));
        let b = Tensor::f32(vec![m], values(m, 12));
        let osz = h * wd;
        let off: Vec<f32> = values(og * 18 * osz, 13).iter().map(|v| v * 3.0).collect();
        let off = Tensor::f32(vec![1, og * 18, h, wd], off);
        let mask: Vec<f32> = values(og * 9 * osz, 14)
            .iter()
            .map(|v| 0.5 + 0.5 * v)
            .collect();
        let mask = Tensor::f32(vec![1, og * 9, h, wd], mask);
        let attrs = vec![
            ("group", Attr::Int(groups as i64)),
            ("offset_group", Attr::Int(og as i64)),
            ("pads", Attr::Ints(vec![1, 1, 1, 1])),
        ];
        let got = run("DeformConv", attrs, &[&x, &w, &off, &b, &mask]);
        assert!(c * 9 * osz > IM2COL_VALUES, "several tiles");
        let xv: Vec<f64> = x.as_f32().unwrap().iter().map(|&v| v as f64).collect();
        let (wv, bv) = (w.as_f32().unwrap(), b.as_f32().unwrap());
        let (ov, mv) = (off.as_f32().unwrap(), mask.as_f32().unwrap());
        let (cg, mg, cpo) = (c / groups, m / groups, c / og);
        let mut want = vec![0.0f64; m * osz];
        for oc in 0..m {
            let g = oc / mg;
            for p in 0..osz {
                let (py, px) = (p / wd, p % wd);
                let mut acc = bv[oc] as f64;
                for icl in 0..cg {
                    let ic = g * cg + icl;
                    let o = ic / cpo;
                    for t in 0..9 {
                        let dy = ov[(o * 18 + 2 * t) * osz + p] as f64;
                        let dx = ov[(o * 18 + 2 * t + 1) * osz + p] as f64;
                        let y = (py + t / 3) as f64 - 1.0 + dy;
                        let xx = (px + t % 3) as f64 - 1.0 + dx;
                        let v = bilinear_zero(&xv[ic * osz..][..osz], h, wd, y, xx)
                            * mv[(o * 9 + t) * osz + p] as f64;
                        acc += v * wv[(oc * cg + icl) * 9 + t] as f64;
                    }
                }
                want[oc * osz + p] = acc;
            }
        }
        assert_eq!(got.shape, vec![1, m, h, wd]);
        assert!(error_to_peak(&got, &want) < 1e-6);
    }
}
