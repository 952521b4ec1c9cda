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

mod common;
use common::Rng;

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
    let (graph, inputs) = common::golden("xalign_pose_dcn_fuser");
    let shapes: Vec<Vec<usize>> = graph
        .inputs
        .iter()
        .map(|v| v.static_shape().unwrap())
        .collect();
    let names: Vec<String> = graph.inputs.iter().map(|v| v.name.clone()).collect();
    let mut rng = Rng(11);
    let calibration: Vec<Vec<(String, Tensor)>> = (0..8)
        .map(|_| {
            vec![
                (names[0].clone(), rng.tensor(&shapes[0])),
                (names[1].clone(), rng.tensor(&shapes[1])),
                (names[2].clone(), rng.pose(&shapes[2])),
            ]
        })
        .collect();
    let block = PoseDcnInt8::from_onnx(&graph, &calibration).unwrap();
    eprintln!("white-noise golden frame:");
    let db = report(&block, &graph, &inputs);
    eprintln!("  int8 pose-DCN block vs f32: SQNR {db:.1} dB");
    assert!(db >= 20.0, "SQNR {db:.1} dB");
}
