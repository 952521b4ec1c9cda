//! int8 convolution benches on the model's shapes, reference and `wide` paths. Throughput is in
//! multiply-accumulates, so criterion reports MAC/s ("elements/s"). IDs: `conv/<shape>/<path>`.
//! `benches/peers/compare.py` times ONNX Runtime on the same shapes in the same run.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use std::time::Duration;
use xalign_bench::{conv_shapes, ConvFixture};
use xalign_core::kernels::conv;

fn bench_conv(c: &mut Criterion) {
    let mut group = c.benchmark_group("conv");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3));
    let paths: Vec<String> = std::env::var("XALIGN_BENCH_PATHS")
        .map(|s| s.split(',').map(str::to_owned).collect())
        .unwrap_or_else(|_| vec!["simd".into(), "reference".into()]);
    for shape in conv_shapes() {
        let fx = ConvFixture::new(&shape);
        let plan = fx.plan();
        group.throughput(Throughput::Elements(plan.macs()));
        let mut out = vec![0i8; fx.output_len()];
        // With the row windows' optional scratch, as the interpreter's shared scratch gives it.
        let mut scratch = vec![0u8; plan.scratch_bytes + plan.window_bytes];
        if paths.iter().any(|p| p == "simd") {
            group.bench_function(BenchmarkId::new(shape.id, "simd"), |b| {
                b.iter(|| conv::simd::eval(&plan, &fx.input, &mut out, &mut scratch).unwrap())
            });
        }
        if paths.iter().any(|p| p == "reference") {
            group.bench_function(BenchmarkId::new(shape.id, "reference"), |b| {
                b.iter(|| conv::reference::eval(&plan, &fx.input, &mut out).unwrap())
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench_conv);
criterion_main!(benches);
