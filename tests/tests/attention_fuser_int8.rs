//! The self-attention X-FF fuser, exported from PyTorch (tests/golden/onnx,
//! `xalign_attention_fuser`: camera ‖ LiDAR → 3×3 stride-2 patch conv → 8-head
//! `nn.MultiheadAttention` → residual → LayerNorm → ConvTranspose), run end to end in int8 from
//! f32 inputs against the f32 reference engine: block SQNR ≥ 33 dB (ONNX Runtime's own QDQ
//! int8 quantization of such a block: 32.9 dB), with a per-stage report. Calibrated on 8
//! generated frames, evaluated on the committed frame and 3 more.

use std::collections::HashMap;
use xalign_cli::int8::{attention_fuser::AttentionFuserInt8, nchw_to_nhwc, sqnr_db};
use xalign_cli::onnx::Graph;
use xalign_cli::reference;
use xalign_cli::tensor::Tensor;

mod common;
use common::Rng;

/// The f32 engine's value of each stage, token-major like the int8 block's.
fn f32_stages(graph: &Graph, inputs: &[(String, Tensor)]) -> HashMap<&'static str, Vec<f32>> {
    let all = reference::run_all(graph, inputs).unwrap();
    let find = |op: &str| graph.nodes.iter().find(|n| n.op == op).unwrap();
    let conv = find("Conv");
    let x = &all[&conv.outputs[0]];
    let e = x.shape[1];
    let add_in = graph
        .nodes
        .iter()
        .find(|n| n.op == "Add" && n.inputs[1] == "attn.in_proj_bias")
        .unwrap();
    let qkv = all[&add_in.outputs[0]].as_f32().unwrap().to_vec();
    let part = |p: usize| -> Vec<f32> {
        qkv.chunks(3 * e)
            .flat_map(|r| r[p * e..(p + 1) * e].to_vec())
            .collect()
    };
    let gemm = find("Gemm");
    let ln = find("LayerNormalization");
    let f = |n: &String| all[n].as_f32().unwrap().to_vec();
    let out = reference::run(graph, inputs).unwrap().remove(0);
    HashMap::from([
        (
            "x",
            nchw_to_nhwc(x.as_f32().unwrap(), e, x.shape[2], x.shape[3]),
        ),
        ("q", part(0)),
        ("k", part(1)),
        ("v", part(2)),
        ("attention", f(&gemm.inputs[0])),
        ("proj", f(&gemm.outputs[0])),
        ("add", f(&ln.inputs[0])),
        ("norm", f(&ln.outputs[0])),
        ("output", out.as_f32().unwrap().to_vec()),
    ])
}

#[test]
fn int8_attention_fuser_reaches_33_db() {
    let (graph, committed) = common::golden("xalign_attention_fuser");
    let mut rng = Rng(3);
    let calibration: Vec<_> = (0..8)
        .map(|_| common::white_frame(&mut rng, &graph))
        .collect();
    let block = AttentionFuserInt8::from_onnx(&graph, &calibration, 8).unwrap();
    let mut frames = vec![committed];
    frames.extend((0..3).map(|_| common::white_frame(&mut rng, &graph)));
    let mut worst = f64::INFINITY;
    for (i, inputs) in frames.iter().enumerate() {
        let want = f32_stages(&graph, inputs);
        let got = block.run_stages(&inputs[0].1, &inputs[1].1).unwrap();
        eprintln!("frame {i}:");
        for (name, v) in &got {
            let db = sqnr_db(&want[name], v);
            eprintln!("  {name:<10} SQNR {db:6.1} dB");
            if *name == "output" {
                worst = worst.min(db);
            }
        }
    }
    eprintln!("int8 self-attention fuser vs f32: worst output SQNR {worst:.1} dB");
    assert!(worst >= 33.0, "worst SQNR {worst:.1} dB");
}
