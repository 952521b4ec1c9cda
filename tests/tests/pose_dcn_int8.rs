//! The pose-driven DCN fuser, exported from PyTorch (tests/golden/onnx, `xalign_pose_dcn_fuser`),
//! compiled by `xalign compile` and run in the core interpreter from f32 inputs — the inputs'
//! quantization, the pose MLP (its FC rows permuted to write the embedding map NHWC), the
//! embedding resize, the concats, the i16 offset conv, the u8 sigmoid mask table and op 19, the
//! DCNv2 — against the f32 reference engine. Calibrated on 8 generated frames drawn like the test
//! frames (not on them).

use xalign_cli::int8::sqnr_db;
use xalign_cli::onnx::{load, Graph};
use xalign_cli::reference;
use xalign_cli::tensor::Tensor;
use xalign_cli::xam::check;
use xalign_cli::xam::compile::{compile, run_f32_layouts, Compiled};
use xalign_core::model::Op;

mod common;
use common::Rng;

type Frame = Vec<(String, Tensor)>;

fn graph() -> Graph {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("golden/onnx/cases/xalign_pose_dcn_fuser");
    load::load_file(&dir.join("model.onnx")).unwrap()
}

/// A frame of camera and LiDAR BEV maps drawn by `map` and a pose.
fn frame(g: &Graph, rng: &mut Rng, map: fn(&mut Rng, &[usize]) -> Tensor) -> Frame {
    let shape = |k: usize| g.inputs[k].static_shape().unwrap();
    vec![
        (g.inputs[0].name.clone(), map(rng, &shape(0))),
        (g.inputs[1].name.clone(), map(rng, &shape(1))),
        (g.inputs[2].name.clone(), rng.pose(&shape(2))),
    ]
}

/// Output SQNR of the compiled model on `inputs`, with the per-layer report printed.
fn sqnr(c: &Compiled, g: &Graph, inputs: &Frame) -> f64 {
    let want = reference::run(g, inputs).unwrap().remove(0);
    let ts: Vec<Tensor> = inputs.iter().map(|(_, t)| t.clone()).collect();
    let (got, _) = run_f32_layouts(&c.bytes, &ts, &c.output_shapes).unwrap();
    assert_eq!(got[0].shape, want.shape);
    let layers = check::check(&c.bytes, g, std::slice::from_ref(inputs)).unwrap();
    eprint!("{}", check::report(&layers, 1));
    sqnr_db(want.as_f32().unwrap(), got[0].as_f32().unwrap())
}

#[test]
fn compiled_pose_dcn_fuser_reaches_30_db_on_smooth_bev_maps() {
    let g = graph();
    let mut rng = Rng(7);
    let calibration: Vec<Frame> = (0..8).map(|_| frame(&g, &mut rng, Rng::smooth)).collect();
    let c = compile(&g, &calibration).unwrap();
    // The whole fuser is one int8 graph: the deformable conv is the core's op 19.
    assert!(c.spec.nodes.iter().any(|n| n.op == Op::DeformConv2d));
    let mut worst = f64::INFINITY;
    for k in 0..4 {
        let db = sqnr(&c, &g, &frame(&g, &mut rng, Rng::smooth));
        eprintln!("smooth BEV frame {k}: int8 pose-DCN fuser vs f32: SQNR {db:.1} dB");
        worst = worst.min(db);
    }
    assert!(worst >= 30.0, "worst SQNR {worst:.1} dB");
}

/// The committed test frame is white noise: every neighbouring BEV cell independent, so the
/// sample moves as much as the signal when an offset is off by a fraction of a pixel. The
/// offsets carry the int8 error of the offset conv's inputs (about 38 dB), and on such a frame
/// the fuser keeps about 23 dB (docs/quantization.md; ONNX Runtime's PTQ, which keeps DeformConv
/// in f32, 22.0 dB): a documented worst case, held here so it cannot silently get worse.
#[test]
fn white_noise_frame_is_the_documented_worst_case() {
    let (g, inputs) = common::golden("xalign_pose_dcn_fuser");
    let mut rng = Rng(11);
    let calibration: Vec<Frame> = (0..8).map(|_| frame(&g, &mut rng, Rng::tensor)).collect();
    let c = compile(&g, &calibration).unwrap();
    let db = sqnr(&c, &g, &inputs);
    eprintln!("white-noise golden frame: int8 pose-DCN fuser vs f32: SQNR {db:.1} dB");
    assert!(db >= 21.0, "SQNR {db:.1} dB");
}
