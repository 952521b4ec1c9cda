//! Every int8 block builder given every committed export — the right one and the wrong ones —
//! and given no calibration frames: an error or a block, never a panic.

use std::path::Path;
use xalign_cli::int8::attention_fuser::AttentionFuserInt8;
use xalign_cli::int8::sdta::SdtaInt8;
use xalign_cli::int8::sdta_fuser::SdtaFuserInt8;
use xalign_cli::onnx::load;
use xalign_cli::tensor::Tensor;

mod common;
use common::Rng;

#[test]
fn builders_fail_cleanly_on_foreign_graphs() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("golden/onnx/cases");
    let mut built = 0;
    for case in [
        "xalign_pose_dcn_fuser",
        "xalign_attention_fuser",
        "edgenext_sdta_block",
        "xalign_sdta_fuser",
        "bevfusion_segmentation_head",
    ] {
        let graph = load::load_file(&root.join(case).join("model.onnx")).unwrap();
        let mut rng = Rng(1);
        let frame: Vec<(String, Tensor)> = graph
            .inputs
            .iter()
            .map(|v| (v.name.clone(), rng.tensor(&v.static_shape().unwrap())))
            .collect();
        for frames in [vec![], vec![frame]] {
            let r = std::panic::catch_unwind(|| {
                [
                    AttentionFuserInt8::from_onnx(&graph, &frames, 8).is_ok(),
                    SdtaInt8::from_onnx(&graph, &frames, 4).is_ok(),
                    SdtaFuserInt8::from_onnx(&graph, &frames, 4).is_ok(),
                ]
            });
            let oks = r.unwrap_or_else(|_| panic!("a builder panicked on {case}"));
            if frames.is_empty() {
                assert_eq!(
                    oks, [false; 3],
                    "{case}: no calibration frames must be an error"
                );
            }
            built += oks.iter().filter(|&&b| b).count();
        }
    }
    // Each builder accepts its own export (the SDTA block builder also finds the block inside
    // the SDTA fuser).
    assert!(built >= 3, "{built}");
}
