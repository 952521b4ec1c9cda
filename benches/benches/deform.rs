//! int8 modulated deformable convolution benches, `wide` path (and the reference on the small
//! shape). Throughput in multiply-accumulates of the weighted sum (MAC/s). IDs:
//! `deform/<shape>/<path>`. The AMX tile is on where the CPU and OS have it.
//! `benches/peers/compare_f32.py --bench deform --peer ort_deform.py` times ONNX Runtime's f32
//! DeformConv on the same shapes in the same run.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use std::time::Duration;
use xalign_bench::{deform_shapes, DeformFixture};
use xalign_core::kernels::deform;

fn bench_deform(c: &mut Criterion) {
    // The AMX tile where the CPU and OS have it, as in the CLI (`XALIGN_NO_AMX=1`: off).
    xalign_cli::amx::request();
    let mut group = c.benchmark_group("deform");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3));
    for shape in deform_shapes() {
        let fx = DeformFixture::new(&shape);
        let plan = fx.plan();
        group.throughput(Throughput::Elements(plan.macs()));
        let mut out = vec![0i8; fx.output_len()];
        // With the AMX tile's optional scratch, as the interpreter's shared scratch gives it
        // where it is large enough.
        let mut scratch = vec![0u8; plan.scratch_bytes + plan.amx_bytes];
        group.bench_function(BenchmarkId::new(shape.id, "simd"), |b| {
            b.iter(|| {
                deform::simd::eval(
                    &plan,
                    &fx.input,
                    &fx.offsets,
                    Some(&fx.mask),
                    &mut out,
                    &mut scratch,
                )
                .unwrap()
            })
        });
        if shape.with_reference {
            group.bench_function(BenchmarkId::new(shape.id, "reference"), |b| {
                b.iter(|| {
                    deform::reference::eval(&plan, &fx.input, &fx.offsets, Some(&fx.mask), &mut out)
                        .unwrap()
                })
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench_deform);
criterion_main!(benches);
