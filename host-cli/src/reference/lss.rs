//! The f32 reference of LSS voxel pooling (BEVFusion's `get_geometry` + `bev_pool`), written from
//! the BEVFusion formulas without the core's code: every frustum point computed on its own in
//! f64 (Gauss–Jordan inverses, no interval table), summed straight into the BEV in f64 and
//! rounded once to f32. Shares only the parameter types with the core.

use xalign_core::kernels::voxel_pool::geometry::{Axis, Binning, Camera, FrustumParams};

/// Why the reference refused a calibration.
#[derive(Debug, Clone, PartialEq)]
pub enum LssError {
    /// A grid axis or the depth bins are invalid.
    Grid(&'static str),
    /// Camera `camera`'s matrix `matrix` is singular or not finite.
    Calibration {
        /// Camera index.
        camera: usize,
        /// Matrix name.
        matrix: &'static str,
    },
    /// A tensor has the wrong length.
    Length {
        /// Which tensor.
        what: &'static str,
        /// Elements required.
        expected: usize,
        /// Elements given.
        actual: usize,
    },
}

impl std::fmt::Display for LssError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LssError::Grid(axis) => write!(f, "invalid {axis} bounds"),
            LssError::Calibration { camera, matrix } => {
                write!(f, "camera {camera}: {matrix} is singular or not finite")
            }
            LssError::Length {
                what,
                expected,
                actual,
            } => write!(f, "{what} holds {actual} values, expected {expected}"),
        }
    }
}

impl std::error::Error for LssError {}

type M3 = [[f64; 3]; 3];

/// Gauss–Jordan inverse with partial pivoting; `None` if a pivot is ≤ 1e-12 of the largest entry.
fn invert(m: &M3) -> Option<M3> {
    let scale = m.iter().flatten().fold(0.0f64, |a, &x| a.max(x.abs()));
    if !m.iter().flatten().all(|x| x.is_finite()) || scale == 0.0 {
        return None;
    }
    let mut a = [[0.0; 6]; 3];
    for i in 0..3 {
        a[i][..3].copy_from_slice(&m[i]);
        a[i][3 + i] = 1.0;
    }
    for col in 0..3 {
        let pivot = (col..3).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() <= 1e-12 * scale {
            return None;
        }
        a.swap(col, pivot);
        let p = a[col][col];
        for v in a[col].iter_mut() {
            *v /= p;
        }
        for r in 0..3 {
            if r != col {
                let f = a[r][col];
                let pivot_row = a[col];
                for (v, pv) in a[r].iter_mut().zip(pivot_row) {
                    *v -= f * pv;
                }
            }
        }
    }
    let mut out = [[0.0; 3]; 3];
    for i in 0..3 {
        out[i].copy_from_slice(&a[i][3..]);
    }
    Some(out)
}

fn apply(m: &M3, v: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|i| (0..3).map(|k| m[i][k] * v[k]).sum())
}

fn axis_cells(a: &Axis, name: &'static str) -> Result<usize, LssError> {
    let n = (a.max - a.min) / a.step;
    if !(a.step > 0.0 && n.is_finite() && n >= 1.0) {
        return Err(LssError::Grid(name));
    }
    Ok(n.trunc() as usize)
}

/// `[nx, ny, nz]` and `D` of a setup.
pub fn sizes(p: &FrustumParams) -> Result<([usize; 3], usize), LssError> {
    let g = &p.grid;
    let dims = [
        axis_cells(&g.x, "x")?,
        axis_cells(&g.y, "y")?,
        axis_cells(&g.z, "z")?,
    ];
    let d = ((p.depth.stop - p.depth.start) / p.depth.step).ceil();
    if !(p.depth.step > 0.0 && d.is_finite() && d >= 1.0) {
        return Err(LssError::Grid("depth"));
    }
    Ok((dims, d as usize))
}

/// LiDAR-frame position of every frustum point, in frustum order (camera, row, column, depth).
pub fn frustum_points(p: &FrustumParams, cameras: &[Camera]) -> Result<Vec<[f64; 3]>, LssError> {
    let (_, d_bins) = sizes(p)?;
    let mut out = Vec::with_capacity(cameras.len() * p.feature_h * p.feature_w * d_bins);
    let lin = |size: usize, n: usize, i: usize| {
        if n == 1 {
            0.0
        } else {
            (size - 1) as f64 * i as f64 / (n - 1) as f64
        }
    };
    for (camera, cam) in cameras.iter().enumerate() {
        let bad = |matrix| LssError::Calibration { camera, matrix };
        let post_inv = invert(&cam.post_rotation).ok_or(bad("post_rots"))?;
        let k_inv = invert(&cam.intrinsics).ok_or(bad("intrinsics"))?;
        let r = &cam.camera_to_lidar_rotation;
        let t = cam.camera_to_lidar_translation;
        let pt = cam.post_translation;
        if !r
            .iter()
            .flatten()
            .chain(&t)
            .chain(&pt)
            .all(|v| v.is_finite())
        {
            return Err(bad("camera2lidar or post_trans"));
        }
        for h in 0..p.feature_h {
            for w in 0..p.feature_w {
                for d in 0..d_bins {
                    let f = [
                        lin(p.image_w, p.feature_w, w),
                        lin(p.image_h, p.feature_h, h),
                        p.depth.start + d as f64 * p.depth.step,
                    ];
                    let q = apply(&post_inv, [f[0] - pt[0], f[1] - pt[1], f[2] - pt[2]]);
                    let cam_pt = apply(&k_inv, [q[0] * q[2], q[1] * q[2], q[2]]);
                    let l = apply(r, cam_pt);
                    out.push([l[0] + t[0], l[1] + t[1], l[2] + t[2]]);
                }
            }
        }
    }
    Ok(out)
}

/// BEV cell `(ix, iy, iz)` of a LiDAR-frame point, or `None` outside the grid.
pub fn cell(p: &FrustumParams, point: [f64; 3]) -> Option<[usize; 3]> {
    let (dims, _) = sizes(p).ok()?;
    let axes = [&p.grid.x, &p.grid.y, &p.grid.z];
    let mut idx = [0usize; 3];
    for k in 0..3 {
        let a = axes[k];
        let bx = a.min + a.step / 2.0;
        let t = (point[k] - (bx - a.step / 2.0)) / a.step;
        let i = match p.binning {
            Binning::Floor => t.floor(),
            Binning::TruncateTowardZero => t.trunc(),
        };
        if !(i >= 0.0 && i < dims[k] as f64) {
            return None;
        }
        idx[k] = i as usize;
    }
    Some(idx)
}

/// BEV pooling in f64, rounded once: `depth [cameras, fH, fW, D]`, `context [cameras, fH, fW, C]`
/// → `[nx, ny, nz·C]` with channel `iz·C + c`.
pub fn bev_pool(
    p: &FrustumParams,
    cameras: &[Camera],
    depth: &[f32],
    context: &[f32],
    channels: usize,
) -> Result<Vec<f32>, LssError> {
    let ([nx, ny, nz], d_bins) = sizes(p)?;
    let pixels = cameras.len() * p.feature_h * p.feature_w;
    let check = |what, expected: usize, actual: usize| {
        if expected == actual {
            Ok(())
        } else {
            Err(LssError::Length {
                what,
                expected,
                actual,
            })
        }
    };
    check("depth", pixels * d_bins, depth.len())?;
    check("context", pixels * channels, context.len())?;
    let points = frustum_points(p, cameras)?;
    let mut bev = vec![0.0f64; nx * ny * nz * channels];
    for (i, &pt) in points.iter().enumerate() {
        let Some([ix, iy, iz]) = cell(p, pt) else {
            continue;
        };
        let pixel = i / d_bins;
        let prob = depth[i] as f64;
        let base = ((ix * ny + iy) * nz + iz) * channels;
        for c in 0..channels {
            bev[base + c] += prob * context[pixel * channels + c] as f64;
        }
    }
    Ok(bev.into_iter().map(|v| v as f32).collect())
}
