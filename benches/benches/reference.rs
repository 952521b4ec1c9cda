//! The f32 reference engine (`xalign_cli::reference`), the referee of every int8 result and the
//! calibrator of `xalign compile`, on the shipped X-Align_all model:
//!
//! - `reference/camera_segment/f32`, `reference/bev_segment/f32`: the two ONNX segments
//!   (`weights/all/camera.onnx`, `bev.onnx`) on seeded random inputs of their static shapes;
//!   `benches/peers/compare_reference.py` runs ONNX Runtime's f32 on the same files and shapes
//!   in the same command and prints the ratios.
//! - `reference/f32_frame/f32`: one synthesized frame through the whole f32 pipeline (both
//!   segments, BEVFusion's LSS pooling and the PointPillars stage), what `xalign eval` runs per
//!   frame for its f32 column.
//!
//! One thread (the engine's default); `XALIGN_BENCH_THREADS=N` sets its `--threads`.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use std::path::{Path, PathBuf};
use std::time::Duration;
use xalign_cli::onnx::{load, Graph};
use xalign_cli::reference;
use xalign_cli::tensor::Tensor;
use xalign_cli::xam::manifest::{F32Pipeline, Manifest};

fn model_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/all")
}

/// Seeded values in ±1.7 for every graph input (the ORT peer draws the same range).
fn random_inputs(g: &Graph) -> Vec<(String, Tensor)> {
    let mut s = 99u64;
    g.inputs
        .iter()
        .map(|v| {
            let shape = v.static_shape().expect("the segments have static shapes");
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
}

fn bench_reference(c: &mut Criterion) {
    // As the CLI runs the engine: freed blocks stay in the heap (host-cli/src/heap.rs).
    xalign_cli::heap::retain_freed_blocks();
    if let Some(n) = std::env::var("XALIGN_BENCH_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        reference::set_threads(n);
    }
    let mut group = c.benchmark_group("reference");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_millis(200))
        .measurement_time(Duration::from_secs(8));
    for seg in ["camera", "bev"] {
        let g = load::load_file(&model_dir().join(format!("{seg}.onnx"))).expect("segment");
        let ins = random_inputs(&g);
        group.bench_function(BenchmarkId::new(format!("{seg}_segment"), "f32"), |b| {
            b.iter(|| reference::run(&g, &ins).unwrap())
        });
    }

    let manifest = Manifest::load(&model_dir().join("manifest.toml")).expect("manifest");
    let size = manifest.image_size();
    let pipeline = F32Pipeline::new(manifest).expect("pipeline");
    let dir = std::env::temp_dir().join(format!("xalign-bench-frame-{}", std::process::id()));
    let cfg = xalign_cli::synth::SynthConfig {
        frames: 1,
        seed: 31337,
        image_width: size.0,
        image_height: size.1,
        first: 0,
    };
    xalign_cli::synth::generate(&dir, &cfg, &|| {}).expect("synth");
    let frame_dir = xalign_cli::frames::list(std::slice::from_ref(&dir))
        .into_iter()
        .next()
        .expect("one frame");
    let frame = xalign_cli::frames::load(&frame_dir, Some(size)).expect("frame");
    let _ = std::fs::remove_dir_all(&dir);
    group.bench_function(BenchmarkId::new("f32_frame", "f32"), |b| {
        b.iter(|| {
            pipeline
                .run(pipeline.images(&frame, None, &[]), &frame.lidar)
                .unwrap()
        })
    });
    group.finish();
}

criterion_group!(benches, bench_reference);
criterion_main!(benches);
