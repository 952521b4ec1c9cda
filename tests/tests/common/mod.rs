//! Shared helpers of the int8 block tests: a seeded generator of white-noise and smooth BEV
//! tensors and near-identity poses. (Each test binary uses a subset.)
#![allow(dead_code)]

use std::path::Path;
use xalign_cli::onnx::{load, Graph};
use xalign_cli::tensor::Tensor;

/// A committed golden export (`tests/golden/onnx/cases/<case>`): its graph and its committed
/// input frame, named as the graph's inputs.
pub fn golden(case: &str) -> (Graph, Vec<(String, Tensor)>) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("golden/onnx/cases")
        .join(case);
    let graph = load::load_file(&dir.join("model.onnx")).unwrap();
    let frame = graph
        .inputs
        .iter()
        .enumerate()
        .map(|(k, v)| {
            let b = std::fs::read(dir.join(format!("test_data_set_0/input_{k}.pb"))).unwrap();
            (v.name.clone(), load::tensor_from_bytes(&b).unwrap().1)
        })
        .collect();
    (graph, frame)
}

/// A white-noise frame for every input of `graph`, in input order.
pub fn white_frame(rng: &mut Rng, graph: &Graph) -> Vec<(String, Tensor)> {
    graph
        .inputs
        .iter()
        .map(|v| (v.name.clone(), rng.tensor(&v.static_shape().unwrap())))
        .collect()
}

/// A linear congruential generator with Box–Muller normals: deterministic across platforms.
pub struct Rng(pub u64);
impl Rng {
    pub fn uniform(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    pub fn normal(&mut self) -> f32 {
        let (u, v) = (self.uniform(), self.uniform());
        ((-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()) as f32
    }
    /// A white-noise tensor: every element N(0, 1), independent.
    pub fn tensor(&mut self, shape: &[usize]) -> Tensor {
        let n = shape.iter().product();
        Tensor::f32(shape.to_vec(), (0..n).map(|_| self.normal()).collect())
    }
    /// A spatially smooth BEV feature map `[1, C, H, W]`: per channel a 5×5 grid of N(0, 1)
    /// interpolated bilinearly, plus N(0, 0.05²) texture — the scale of variation of a conv
    /// encoder's output, unlike white noise, whose gradient between neighbouring cells is as
    /// large as the signal.
    pub fn smooth(&mut self, shape: &[usize]) -> Tensor {
        let (c, h, w) = (shape[1], shape[2], shape[3]);
        let g = 5;
        let mut v = Vec::with_capacity(c * h * w);
        for _ in 0..c {
            let grid: Vec<f32> = (0..g * g).map(|_| self.normal()).collect();
            for y in 0..h {
                for x in 0..w {
                    let fy = y as f32 * (g - 1) as f32 / (h - 1) as f32;
                    let fx = x as f32 * (g - 1) as f32 / (w - 1) as f32;
                    let (y0, x0) = ((fy as usize).min(g - 2), (fx as usize).min(g - 2));
                    let (ly, lx) = (fy - y0 as f32, fx - x0 as f32);
                    let at = |yy: usize, xx: usize| grid[yy * g + xx];
                    let s = (1.0 - ly) * ((1.0 - lx) * at(y0, x0) + lx * at(y0, x0 + 1))
                        + ly * ((1.0 - lx) * at(y0 + 1, x0) + lx * at(y0 + 1, x0 + 1));
                    v.push(s + 0.05 * self.normal());
                }
            }
        }
        Tensor::f32(shape.to_vec(), v)
    }
    /// A pose matrix near the identity (4×4 flattened): I + N(0, 0.1²).
    pub fn pose(&mut self, shape: &[usize]) -> Tensor {
        let mut pose = self.tensor(shape);
        if let xalign_cli::tensor::Data::F32(v) = &mut pose.data {
            for (i, e) in v.iter_mut().enumerate() {
                *e = 0.1 * *e + if i % 5 == 0 { 1.0 } else { 0.0 };
            }
        }
        pose
    }
}
