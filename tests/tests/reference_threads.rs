//! The f32 reference engine gives the same bytes on every thread count (`--threads`): faer splits
//! a product by output blocks, never along its depth. Checked on every committed PyTorch export
//! (convs, transposed and deformable convs, matmuls, attention) and on the shipped model's BEV
//! segment, whose products are large enough for faer to split. Its own binary, because the
//! thread count is process-wide.

use std::path::Path;
use xalign_cli::onnx::load;
use xalign_cli::onnx_test;
use xalign_cli::reference;
use xalign_cli::tensor::Tensor;

fn inputs_of(case: &Path, graph: &xalign_cli::onnx::Graph) -> Vec<(String, Tensor)> {
    graph
        .inputs
        .iter()
        .enumerate()
        .map(|(k, v)| {
            let path = case.join(format!("test_data_set_0/input_{k}.pb"));
            let bytes = std::fs::read(path).unwrap();
            (v.name.clone(), load::tensor_from_bytes(&bytes).unwrap().1)
        })
        .collect()
}

/// A case: its name, graph and inputs.
type Run = (String, xalign_cli::onnx::Graph, Vec<(String, Tensor)>);

fn bits(outs: &[Tensor]) -> Vec<Vec<u32>> {
    outs.iter()
        .map(|t| t.as_f32().unwrap().iter().map(|v| v.to_bits()).collect())
        .collect()
}

#[test]
fn every_thread_count_gives_the_same_bytes() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("golden/onnx");
    let cases = onnx_test::collect_cases(&[root.join("cases"), root.join("deform")]).unwrap();
    assert!(cases.len() >= 10);
    let mut runs: Vec<Run> = cases
        .iter()
        .map(|c| {
            let g = load::load_file(&c.join("model.onnx")).unwrap();
            let ins = inputs_of(c, &g);
            (c.display().to_string(), g, ins)
        })
        .collect();
    // The shipped BEV segment on seeded inputs: 100×100 convs with 48–112 channels.
    let bev = Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/all/bev.onnx");
    let g = load::load_file(&bev).unwrap();
    let mut s = 5u64;
    let ins = g
        .inputs
        .iter()
        .map(|v| {
            let shape = v.static_shape().unwrap();
            let n = shape.iter().product();
            let data = (0..n)
                .map(|_| {
                    s = s
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    (s >> 40) as f32 / (1u64 << 24) as f32 * 3.0 - 1.5
                })
                .collect();
            (v.name.clone(), Tensor::f32(shape, data))
        })
        .collect();
    runs.push(("weights/all/bev.onnx".into(), g, ins));
    for (name, g, ins) in &runs {
        reference::set_threads(1);
        let one = bits(&reference::run(g, ins).unwrap());
        for t in [2, 0] {
            reference::set_threads(t);
            let other = bits(&reference::run(g, ins).unwrap());
            assert!(one == other, "{name}: {t} threads differ from 1");
        }
    }
    reference::set_threads(1);
}
