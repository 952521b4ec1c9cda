//! Whole X-Align blocks in int8 (host compositions of core kernels, `xalign_cli::int8`) on their
//! committed PyTorch exports' shapes: the self-attention fuser (camera 32 + LiDAR 32 at 16×16 →
//! 64 tokens × 32, 8 heads) and the SDTA block (32 channels at 16×16). The time includes the
//! input quantization and the host-side buffers of the composition. IDs: `blocks/<case>/int8`;
//! `benches/peers/compare_f32.py --bench blocks --peer ort_blocks.py` runs ONNX Runtime on the
//! same `model.onnx` files in the same run.
//!
//! Paper size: when `target/paper-models/` holds the exports of
//! `python3 tests/golden/onnx/generate.py --paper target/paper-models` (the fuser on camera 80 +
//! LiDAR 256 at 128×128 → 4096 tokens × 256, 8 heads; SDTA on 256 channels at 64×64), they are
//! benched too, on seeded random inputs (calibrating them on the f64 reference engine takes
//! about half a minute).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use std::path::Path;
use std::time::Duration;
use xalign_cli::int8::{attention_fuser::AttentionFuserInt8, sdta::SdtaInt8};
use xalign_cli::onnx::load;
use xalign_cli::tensor::Tensor;

fn inputs(case: &str) -> (xalign_cli::onnx::Graph, Vec<(String, Tensor)>) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/golden/onnx/cases")
        .join(case);
    let graph = load::load_file(&dir.join("model.onnx")).expect("golden model");
    let ins = graph
        .inputs
        .iter()
        .enumerate()
        .map(|(k, v)| {
            let b = std::fs::read(dir.join(format!("test_data_set_0/input_{k}.pb"))).unwrap();
            (v.name.clone(), load::tensor_from_bytes(&b).unwrap().1)
        })
        .collect();
    (graph, ins)
}

fn bench_blocks(c: &mut Criterion) {
    let mut group = c.benchmark_group("blocks");
    group
        .sample_size(20)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3));
    // Calibrated on the frame itself: speed does not depend on the ranges.
    let (g, ins) = inputs("xalign_attention_fuser");
    let attn = AttentionFuserInt8::from_onnx(&g, std::slice::from_ref(&ins), 8).unwrap();
    group.bench_function(BenchmarkId::new("xalign_attention_fuser", "int8"), |b| {
        b.iter(|| attn.run_stages(&ins[0].1, &ins[1].1).unwrap())
    });
    let (g, ins) = inputs("edgenext_sdta_block");
    let sdta = SdtaInt8::from_onnx(&g, std::slice::from_ref(&ins), 4).unwrap();
    group.bench_function(BenchmarkId::new("edgenext_sdta_block", "int8"), |b| {
        b.iter(|| sdta.run(&ins[0].1).unwrap())
    });
    group.finish();

    let paper = Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/paper-models");
    let attn_p = paper.join("xalign_attention_fuser_paper.onnx");
    let sdta_p = paper.join("edgenext_sdta_block_paper.onnx");
    if !attn_p.is_file() || !sdta_p.is_file() {
        eprintln!("paper-size blocks skipped: run `python3 tests/golden/onnx/generate.py --paper target/paper-models`");
        return;
    }
    let mut group = c.benchmark_group("blocks");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_millis(100))
        .measurement_time(Duration::from_secs(10));
    let random = |g: &xalign_cli::onnx::Graph| -> Vec<(String, Tensor)> {
        let mut s = 99u64;
        g.inputs
            .iter()
            .map(|v| {
                let shape = v.static_shape().unwrap();
                let n: usize = shape.iter().product();
                let data = (0..n)
                    .map(|_| {
                        s = s
                            .wrapping_mul(6364136223846793005)
                            .wrapping_add(1442695040888963407);
                        ((s >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 3.4
                    })
                    .collect();
                (v.name.clone(), Tensor::f32(shape, data))
            })
            .collect()
    };
    let g = load::load_file(&attn_p).unwrap();
    let ins = random(&g);
    let attn = AttentionFuserInt8::from_onnx(&g, std::slice::from_ref(&ins), 8).unwrap();
    group.bench_function(
        BenchmarkId::new("xalign_attention_fuser_paper", "int8"),
        |b| b.iter(|| attn.run_stages(&ins[0].1, &ins[1].1).unwrap()),
    );
    let g = load::load_file(&sdta_p).unwrap();
    let ins = random(&g);
    let sdta = SdtaInt8::from_onnx(&g, std::slice::from_ref(&ins), 4).unwrap();
    group.bench_function(BenchmarkId::new("edgenext_sdta_block_paper", "int8"), |b| {
        b.iter(|| sdta.run(&ins[0].1).unwrap())
    });
    group.finish();
}

criterion_group!(benches, bench_blocks);
criterion_main!(benches);
