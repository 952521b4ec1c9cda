//! The f32 reference of the LiDAR pillar stage (PointPillars decoration and point-feature net,
//! mmdet3d's capacity rules), written without the core's code: points decoded with
//! `f32::from_le_bytes`, pillars in a hash map, features and the net in f64, the canvas rounded
//! once to f32. Shares only the parameter types with the core.

use std::collections::HashMap;
use xalign_core::kernels::pillars::{PaddedPoints, PillarParams, PillarStats, POINT_BYTES};

/// The point-feature net in f32: `y = max over points ReLU(W·f + b)`, BN already folded.
#[derive(Debug, Clone)]
pub struct PillarNetF32 {
    /// Output channels.
    pub channels: usize,
    /// `[C, 9]` row-major, in decoration order (x, y, z, intensity, x−x̄, y−ȳ, z−z̄, x−x_c, y−y_c).
    pub weights: Vec<f32>,
    /// `[C]`.
    pub bias: Vec<f32>,
}

impl PillarNetF32 {
    /// Folds an eval-mode BatchNorm1d into a bias-free Linear (mmdet3d's `PFNLayer`):
    /// `W[c, :] = linear[c, :]·γ[c]/√(var[c] + ε)`, `b[c] = β[c] − mean[c]·γ[c]/√(var[c] + ε)`,
    /// in f64. `linear` is `[C, 9]` row-major.
    pub fn from_linear_bn(
        linear: &[f64],
        gamma: &[f64],
        beta: &[f64],
        mean: &[f64],
        var: &[f64],
        eps: f64,
    ) -> PillarNetF32 {
        let channels = gamma.len();
        let k: Vec<f64> = (0..channels)
            .map(|c| gamma[c] / (var[c] + eps).sqrt())
            .collect();
        PillarNetF32 {
            channels,
            weights: linear
                .iter()
                .enumerate()
                .map(|(i, &w)| (w * k[i / 9]) as f32)
                .collect(),
            bias: (0..channels)
                .map(|c| (beta[c] - mean[c] * k[c]) as f32)
                .collect(),
        }
    }
}

/// One pillar: its `(ix, iy)` and its kept points `(x, y, z, intensity)` in file order.
pub type Pillar = ((usize, usize), Vec<[f32; 4]>);

/// The pillars of one sweep, in opening order, and the stats.
pub struct Pillars {
    /// Pillars in the order they were opened.
    pub pillars: Vec<Pillar>,
    /// What was dropped.
    pub stats: PillarStats,
}

fn cells(min: f32, max: f32, step: f32) -> usize {
    (((max - min) / step) as f64).round() as usize
}

/// Assigns points to pillars with mmdet3d's rules (file order, first come first served).
pub fn assign(p: &PillarParams, sweep: &[u8]) -> Pillars {
    let nx = cells(p.x.min, p.x.max, p.x.step);
    let ny = cells(p.y.min, p.y.max, p.y.step);
    let mut stats = PillarStats {
        points: sweep.len() / POINT_BYTES,
        trailing_bytes: sweep.len() % POINT_BYTES,
        ..Default::default()
    };
    let mut index: HashMap<(usize, usize), usize> = HashMap::new();
    let mut pillars: Vec<Pillar> = Vec::new();
    for rec in sweep.chunks_exact(POINT_BYTES) {
        let v: Vec<f32> = rec
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
            .collect();
        if v[..4].iter().any(|x| !x.is_finite()) {
            stats.non_finite += 1;
            continue;
        }
        let ix = ((v[0] - p.x.min) / p.x.step).floor();
        let iy = ((v[1] - p.y.min) / p.y.step).floor();
        let inside = ix >= 0.0
            && (ix as usize) < nx
            && iy >= 0.0
            && (iy as usize) < ny
            && v[2] >= p.z_min
            && v[2] < p.z_max;
        if !inside {
            stats.out_of_range += 1;
            continue;
        }
        let key = (ix as usize, iy as usize);
        let slot = match index.get(&key) {
            Some(&s) => s,
            None if pillars.len() == p.max_pillars => {
                stats.pillar_overflow += 1;
                continue;
            }
            None => {
                index.insert(key, pillars.len());
                pillars.push((key, Vec::new()));
                pillars.len() - 1
            }
        };
        if pillars[slot].1.len() == p.max_points {
            stats.point_overflow += 1;
            continue;
        }
        pillars[slot].1.push([v[0], v[1], v[2], v[3]]);
        stats.kept += 1;
    }
    stats.pillars = pillars.len();
    Pillars { pillars, stats }
}

/// The nine decorated features of each point of one pillar, in f64.
pub fn decorate(p: &PillarParams, cell: (usize, usize), points: &[[f32; 4]]) -> Vec<[f64; 9]> {
    let n = points.len() as f64;
    let mean: [f64; 3] =
        std::array::from_fn(|k| points.iter().map(|q| q[k] as f64).sum::<f64>() / n);
    let cx = cell.0 as f64 * p.x.step as f64 + p.x.step as f64 / 2.0 + p.x.min as f64;
    let cy = cell.1 as f64 * p.y.step as f64 + p.y.step as f64 / 2.0 + p.y.min as f64;
    points
        .iter()
        .map(|q| {
            let [x, y, z, i] = q.map(|v| v as f64);
            [
                x,
                y,
                z,
                i,
                x - mean[0],
                y - mean[1],
                z - mean[2],
                x - cx,
                y - cy,
            ]
        })
        .collect()
}

/// The canvas `[nx, ny, C]` (rows x, columns y; empty cells 0) and the stats.
pub fn pillars_f32(p: &PillarParams, net: &PillarNetF32, sweep: &[u8]) -> (Vec<f32>, PillarStats) {
    let nx = cells(p.x.min, p.x.max, p.x.step);
    let ny = cells(p.y.min, p.y.max, p.y.step);
    let c = net.channels;
    let assigned = assign(p, sweep);
    let mut canvas = vec![0.0f32; nx * ny * c];
    let unit = |f: &[f64; 9], k: usize| -> f64 {
        let s: f64 = (0..9).map(|j| net.weights[k * 9 + j] as f64 * f[j]).sum();
        (s + net.bias[k] as f64).max(0.0)
    };
    for (cell, points) in &assigned.pillars {
        let mut feats = decorate(p, *cell, points);
        if p.padding == PaddedPoints::ZeroFeatures && points.len() < p.max_points {
            feats.push([0.0; 9]);
        }
        let base = (cell.0 * ny + cell.1) * c;
        for k in 0..c {
            let m = feats.iter().map(|f| unit(f, k)).fold(f64::MIN, f64::max);
            canvas[base + k] = m as f32;
        }
    }
    (canvas, assigned.stats)
}
