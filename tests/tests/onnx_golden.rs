//! The committed PyTorch exports of X-Align blocks (tests/golden/onnx/generate.py, dynamo
//! exporter, opset 19) run on the f32 reference engine: each must pass the ONNX runner's
//! tolerances and stay within 1e-5 of the largest expected magnitude; and the graph passes
//! (constant folding, BN folding, shape inference) must not change a single answer.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use xalign_cli::onnx::{load, passes};
use xalign_cli::onnx_test::{self, Status};
use xalign_cli::reference;
use xalign_cli::tensor::Tensor;

fn cases() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("golden/onnx/cases");
    let cases = onnx_test::collect_cases(&[root]).expect("golden ONNX cases");
    assert!(cases.len() >= 4, "expected the 4 X-Align block exports");
    cases
}

fn inputs_of(case: &Path, graph: &xalign_cli::onnx::Graph) -> Vec<(String, Tensor)> {
    let set = case.join("test_data_set_0");
    graph
        .inputs
        .iter()
        .enumerate()
        .map(|(k, v)| {
            let bytes = std::fs::read(set.join(format!("input_{k}.pb"))).unwrap();
            (v.name.clone(), load::tensor_from_bytes(&bytes).unwrap().1)
        })
        .collect()
}

#[test]
fn pytorch_exports_match_within_1e_5_of_peak() {
    for case in cases() {
        let r = onnx_test::run_case(&case, None);
        assert_eq!(r.status, Status::Pass, "{r}");
        assert_eq!(r.data_sets, 1, "{r}");
        assert!(r.max_rel_to_peak <= 1e-5, "{r}");
    }
}

#[test]
fn deform_conv_matches_torchvision_on_every_configuration() {
    // tests/golden/onnx/deform: fractional and far offsets, offset groups 1/2, groups 1/2,
    // stride 2, dilation 2, with and without mask, non-square inputs and kernel.
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("golden/onnx/deform");
    let cases = onnx_test::collect_cases(&[root]).unwrap();
    assert!(cases.len() >= 9);
    for case in cases {
        let r = onnx_test::run_case(&case, None);
        assert_eq!(r.status, Status::Pass, "{r}");
        assert!(r.max_rel_to_peak <= 1e-5, "{r}");
    }
}

#[test]
fn passes_preserve_every_output() {
    let mut shape_ops_folded = 0;
    for case in cases() {
        let graph = load::load_file(&case.join("model.onnx")).unwrap();
        let inputs = inputs_of(&case, &graph);
        let before = reference::run(&graph, &inputs).unwrap();
        // Free dimensions (the dynamic-batch export) are fixed by the inputs at hand.
        let fixed: HashMap<String, Vec<usize>> = inputs
            .iter()
            .map(|(n, t)| (n.clone(), t.shape.clone()))
            .collect();

        let shapes = passes::infer_shapes(&graph, &fixed).unwrap();
        for (o, t) in graph.outputs.iter().zip(&before) {
            assert_eq!(
                shapes[&o.name].shape,
                t.shape,
                "{}: {}",
                case.display(),
                o.name
            );
            assert_eq!(shapes[&o.name].dtype, t.dtype());
        }

        shape_ops_folded += graph.nodes.iter().filter(|n| n.op == "Shape").count();
        let mut folded = graph.clone();
        passes::fold_constants(&mut folded, &fixed).unwrap();
        passes::fold_batch_norm(&mut folded);
        assert!(folded.nodes.len() <= graph.nodes.len());
        // The shape arithmetic is gone once every dimension is known.
        for n in &folded.nodes {
            assert!(
                !matches!(n.op.as_str(), "Shape" | "Size" | "ConstantOfShape"),
                "{}: {} left after folding",
                case.display(),
                n.name
            );
        }
        let after = reference::run(&folded, &inputs).unwrap();
        for (a, b) in after.iter().zip(&before) {
            let e = onnx_test::compare(a, b).unwrap();
            assert!(e.max_rel_to_peak <= 1e-6, "{}: {e:?}", case.display());
        }
    }
    assert!(shape_ops_folded > 0, "no case exercised Shape folding");
}
