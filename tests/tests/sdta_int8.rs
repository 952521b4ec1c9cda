//! The EdgeNeXt SDTA block, exported from PyTorch (tests/golden/onnx, `edgenext_sdta_block`,
//! timm `SplitTransposeBlock` with layer scale ~1), run end to end in int8 from f32 inputs
//! against the f32 reference engine: output SQNR ≥ 33 dB (ONNX Runtime's own QDQ int8
//! quantization of an SDTA block: 32.7 dB). Calibrated on 8 generated frames, evaluated on the
//! committed frame and 3 more.

use std::path::Path;
use xalign_cli::int8::{sdta::SdtaInt8, sqnr_db};
use xalign_cli::onnx::load;
use xalign_cli::reference;
use xalign_cli::tensor::Tensor;

mod common;
use common::Rng;

#[test]
fn int8_sdta_block_reaches_33_db() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("golden/onnx/cases/edgenext_sdta_block");
    let graph = load::load_file(&dir.join("model.onnx")).unwrap();
    let name = graph.inputs[0].name.clone();
    let shape = graph.inputs[0].static_shape().unwrap();
    let mut rng = Rng(5);
    let calibration: Vec<Vec<(String, Tensor)>> = (0..8)
        .map(|_| vec![(name.clone(), rng.tensor(&shape))])
        .collect();
    let block = SdtaInt8::from_onnx(&graph, &calibration, 4).unwrap();
    let b = std::fs::read(dir.join("test_data_set_0/input_0.pb")).unwrap();
    let mut frames = vec![load::tensor_from_bytes(&b).unwrap().1];
    frames.extend((0..3).map(|_| rng.tensor(&shape)));
    let mut worst = f64::INFINITY;
    // Per-stage report on the first frame against the f32 engine's values, token-major.
    {
        let x = &frames[0];
        let all = reference::run_all(&graph, &[(name.clone(), x.clone())]).unwrap();
        let n = shape[2] * shape[3];
        let c = shape[1];
        let tok = |v: &str| -> Vec<f32> { all[v].as_f32().unwrap().to_vec() };
        let find = |op: &str| {
            graph
                .nodes
                .iter()
                .filter(|nd| nd.op == op)
                .collect::<Vec<_>>()
        };
        let (cat, norms, sm) = (
            find("Concat")[0],
            find("LayerNormalization"),
            find("Softmax")[0],
        );
        let av = graph
            .nodes
            .iter()
            .find(|nd| nd.op == "MatMul" && nd.inputs[0] == sm.outputs[0])
            .unwrap();
        let qkv_add = graph
            .nodes
            .iter()
            .find(|nd| nd.op == "Add" && nd.inputs[1] == "xca.qkv.bias")
            .unwrap();
        let qkv = tok(&qkv_add.outputs[0]);
        let part = |p: usize| -> Vec<f32> {
            qkv.chunks(3 * c)
                .flat_map(|r| r[p * c..(p + 1) * c].to_vec())
                .collect()
        };
        // A·V is [heads, C_h, N]: back to token-major.
        let m = tok(&av.outputs[0]);
        let heads = 4;
        let ch = c / heads;
        let mut av_tok = vec![0f32; n * c];
        for hh in 0..heads {
            for i in 0..ch {
                for t in 0..n {
                    av_tok[t * c + hh * ch + i] = m[(hh * ch + i) * n + t];
                }
            }
        }
        let producer = |v: &str| {
            graph
                .nodes
                .iter()
                .find(|nd| nd.outputs.iter().any(|o| o == v))
                .unwrap()
        };
        let res1 = graph
            .nodes
            .iter()
            .find(|nd| nd.op == "Add" && nd.inputs[0] == norms[0].inputs[0])
            .unwrap();
        let proj = &res1.inputs[1];
        let fc1_add = graph
            .nodes
            .iter()
            .find(|nd| nd.op == "Add" && nd.inputs[1] == "mlp.fc1.bias")
            .unwrap();
        // output = x + Transpose(Mul(γ, fc2)); fc2 = MatMul(gelu, W) + b.
        let last = graph.nodes.last().unwrap();
        let gmul2 = producer(&producer(&last.inputs[1]).inputs[0]);
        let fc2_mm = producer(&producer(&gmul2.inputs[1]).inputs[0]);
        let fc2 = gmul2.outputs[0].clone();
        let want: Vec<(&str, Vec<f32>)> = vec![
            (
                "tokens",
                xalign_cli::int8::nchw_to_nhwc(&tok(&cat.outputs[0]), c, shape[2], shape[3]),
            ),
            ("tokens+pos", tok(&norms[0].inputs[0])),
            ("norm1", tok(&norms[0].outputs[0])),
            ("q", part(0)),
            ("k", part(1)),
            ("v", part(2)),
            ("attention", av_tok),
            ("proj", tok(proj)),
            ("residual1", tok(&res1.outputs[0])),
            ("norm2", tok(&norms[1].outputs[0])),
            ("fc1", tok(&fc1_add.outputs[0])),
            ("gelu", tok(&fc2_mm.inputs[0])),
            ("fc2", tok(&fc2)),
        ];
        let got = block.run_stages(x).unwrap();
        eprintln!("frame 0 per stage:");
        for ((name, w), (gname, g)) in want.iter().zip(&got) {
            assert_eq!(name, gname);
            eprintln!("  {name:<11} SQNR {:6.1} dB", sqnr_db(w, g));
        }
    }
    for (i, x) in frames.iter().enumerate() {
        let want = reference::run(&graph, &[(name.clone(), x.clone())])
            .unwrap()
            .remove(0);
        let got = block.run(x).unwrap();
        assert_eq!(got.shape, want.shape);
        let db = sqnr_db(want.as_f32().unwrap(), got.as_f32().unwrap());
        // The residual carries the input to the output; the branch alone (output − input) is
        // the part the int8 attention and MLP compute.
        let xv = x.as_f32().unwrap();
        let branch = |t: &Tensor| -> Vec<f32> {
            t.as_f32()
                .unwrap()
                .iter()
                .zip(xv)
                .map(|(a, b)| a - b)
                .collect()
        };
        let bdb = sqnr_db(&branch(&want), &branch(&got));
        eprintln!("frame {i}: int8 SDTA block vs f32: SQNR {db:.1} dB (residual branch alone {bdb:.1} dB)");
        worst = worst.min(db);
    }
    assert!(worst >= 33.0, "worst SQNR {worst:.1} dB");
}

/// X-FF variant 2 end to end: camera ‖ LiDAR → patch embedding → SDTA → transposed conv, from
/// its PyTorch export (`xalign_sdta_fuser`), against the f32 engine: ≥ 33 dB.
#[test]
fn int8_sdta_fuser_reaches_33_db() {
    use xalign_cli::int8::sdta_fuser::SdtaFuserInt8;
    let (graph, committed) = common::golden("xalign_sdta_fuser");
    let mut rng = Rng(9);
    let calibration: Vec<_> = (0..8)
        .map(|_| common::white_frame(&mut rng, &graph))
        .collect();
    let fuser = SdtaFuserInt8::from_onnx(&graph, &calibration, 4).unwrap();
    let mut frames = vec![committed];
    frames.extend((0..3).map(|_| common::white_frame(&mut rng, &graph)));
    let mut worst = f64::INFINITY;
    for (i, f) in frames.iter().enumerate() {
        let want = reference::run(&graph, f).unwrap().remove(0);
        let got = fuser.run(&f[0].1, &f[1].1).unwrap();
        assert_eq!(got.shape, want.shape);
        let db = sqnr_db(want.as_f32().unwrap(), got.as_f32().unwrap());
        eprintln!("frame {i}: int8 SDTA fuser vs f32: SQNR {db:.1} dB");
        worst = worst.min(db);
    }
    assert!(worst >= 33.0, "worst SQNR {worst:.1} dB");
}
