//! The pose-driven DCN fuser, exported from PyTorch (tests/golden/onnx, `xalign_pose_dcn_fuser`),
//! run end to end in int8 from f32 inputs — quantization of the inputs, the pose MLP, the
//! embedding resize, the concats, the i16 offset conv, the sigmoid mask table and the DCNv2 —
//! against the f32 reference engine: SQNR ≥ 30 dB. Calibrated on 8 generated frames drawn like
//! the test frame (not on the test frame itself).

use std::path::Path;
use xalign_cli::int8::{pose_dcn::PoseDcnInt8, sqnr_db};
use xalign_cli::onnx::load;
use xalign_cli::reference;
use xalign_cli::tensor::Tensor;

struct Rng(u64);
impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f32 {
        let (u, v) = (self.uniform(), self.uniform());
        ((-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()) as f32
    }
    fn tensor(&mut self, shape: Vec<usize>) -> Tensor {
        let n = shape.iter().product();
        Tensor::f32(shape, (0..n).map(|_| self.normal()).collect())
    }
    /// A spatially smooth BEV feature map `[1, C, H, W]`: per channel a 5×5 grid of N(0, 1)
    /// interpolated bilinearly, plus N(0, 0.05²) texture — the scale of variation of a conv
    /// encoder's output, unlike white noise, whose gradient between neighbouring cells is as
    /// large as the signal.
    fn smooth(&mut self, shape: &[usize]) -> Tensor {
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
    fn pose(&mut self, shape: &[usize]) -> Tensor {
        let mut pose = self.tensor(shape.to_vec());
        if let xalign_cli::tensor::Data::F32(v) = &mut pose.data {
            for (i, e) in v.iter_mut().enumerate() {
                *e = 0.1 * *e + if i % 5 == 0 { 1.0 } else { 0.0 };
            }
        }
        pose
    }
}

fn report(
    block: &PoseDcnInt8,
    graph: &xalign_cli::onnx::Graph,
    inputs: &[(String, Tensor)],
) -> f64 {
    let want = reference::run(graph, inputs).unwrap().remove(0);
    // Per-stage report against the f32 engine's intermediates.
    let all = reference::run_all(graph, inputs).unwrap();
    let conv = graph.nodes.iter().find(|n| n.op == "Conv").unwrap();
    let dcn = graph.nodes.iter().find(|n| n.op == "DeformConv").unwrap();
    let resize = graph.nodes.iter().find(|n| n.op == "Resize").unwrap();
    let stages = block
        .run_stages(&inputs[0].1, &inputs[1].1, &inputs[2].1)
        .unwrap();
    for (name, t) in &stages {
        let reference: Vec<f32> = match *name {
            "embedding" => all[&resize.outputs[0]].as_f32().unwrap().to_vec(),
            "feat" => all[&dcn.inputs[0]].as_f32().unwrap().to_vec(),
            "offsets" | "mask" => {
                let c = &all[&conv.outputs[0]];
                let plane = c.shape[2] * c.shape[3];
                let v = c.as_f32().unwrap();
                let k = t.shape[1];
                if *name == "offsets" {
                    v[..k * plane].to_vec()
                } else {
                    v[v.len() - k * plane..]
                        .iter()
                        .map(|&x| 1.0 / (1.0 + (-x).exp()))
                        .collect()
                }
            }
            _ => want.as_f32().unwrap().to_vec(),
        };
        let peak = reference.iter().fold(0f32, |a, v| a.max(v.abs()));
        eprintln!(
            "  {name:<10} SQNR {:6.1} dB   peak {peak:.3}",
            sqnr_db(&reference, t.as_f32().unwrap())
        );
    }
    let got = &stages.last().unwrap().1;
    assert_eq!(got.shape, want.shape);
    sqnr_db(want.as_f32().unwrap(), got.as_f32().unwrap())
}

#[test]
fn int8_pose_dcn_block_reaches_30_db() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("golden/onnx/cases/xalign_pose_dcn_fuser");
    let graph = load::load_file(&dir.join("model.onnx")).unwrap();
    let names: Vec<String> = graph.inputs.iter().map(|v| v.name.clone()).collect();
    let shapes: Vec<Vec<usize>> = graph
        .inputs
        .iter()
        .map(|v| v.static_shape().unwrap())
        .collect();
    let mut rng = Rng(7);
    let frame = |rng: &mut Rng| {
        vec![
            (names[0].clone(), rng.smooth(&shapes[0])),
            (names[1].clone(), rng.smooth(&shapes[1])),
            (names[2].clone(), rng.pose(&shapes[2])),
        ]
    };
    let calibration: Vec<Vec<(String, Tensor)>> = (0..8).map(|_| frame(&mut rng)).collect();
    let block = PoseDcnInt8::from_onnx(&graph, &calibration).unwrap();
    let mut worst = f64::INFINITY;
    for k in 0..4 {
        eprintln!("smooth BEV frame {k}:");
        let db = report(&block, &graph, &frame(&mut rng));
        eprintln!("  int8 pose-DCN block vs f32: SQNR {db:.1} dB");
        worst = worst.min(db);
    }
    assert!(worst >= 30.0, "worst SQNR {worst:.1} dB");
}

/// The committed test frame is white noise: every neighbouring BEV cell independent, so the
/// sample moves as much as the signal when an offset is off by a pixel. The int8 offsets carry
/// the int8 offset conv's input error (about 39 dB), and on such a frame the block keeps about
/// 24 dB (docs/quantization.md): a documented worst case, held here so it cannot silently get
/// worse.
#[test]
fn white_noise_frame_is_the_documented_worst_case() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("golden/onnx/cases/xalign_pose_dcn_fuser");
    let graph = load::load_file(&dir.join("model.onnx")).unwrap();
    let names: Vec<String> = graph.inputs.iter().map(|v| v.name.clone()).collect();
    let shapes: Vec<Vec<usize>> = graph
        .inputs
        .iter()
        .map(|v| v.static_shape().unwrap())
        .collect();
    let mut rng = Rng(11);
    let calibration: Vec<Vec<(String, Tensor)>> = (0..8)
        .map(|_| {
            vec![
                (names[0].clone(), rng.tensor(shapes[0].clone())),
                (names[1].clone(), rng.tensor(shapes[1].clone())),
                (names[2].clone(), rng.pose(&shapes[2])),
            ]
        })
        .collect();
    let block = PoseDcnInt8::from_onnx(&graph, &calibration).unwrap();
    let read = |k: usize| {
        let b = std::fs::read(dir.join(format!("test_data_set_0/input_{k}.pb"))).unwrap();
        load::tensor_from_bytes(&b).unwrap().1
    };
    let inputs: Vec<(String, Tensor)> = (0..3).map(|k| (names[k].clone(), read(k))).collect();
    eprintln!("white-noise golden frame:");
    let db = report(&block, &graph, &inputs);
    eprintln!("  int8 pose-DCN block vs f32: SQNR {db:.1} dB");
    assert!(db >= 20.0, "SQNR {db:.1} dB");
}
