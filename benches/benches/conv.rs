//! int8 convolution benches on the model's shapes, reference and `wide` paths. Throughput is in
//! multiply-accumulates, so criterion reports MAC/s ("elements/s"). IDs: `conv/<shape>/<path>`.
//! `benches/peers/compare.py` times ONNX Runtime on the same shapes in the same run. The AMX
//! tile is on where the CPU and OS have it, as in the CLI (`XALIGN_NO_AMX=1`: the AVX-512 VNNI
//! tile on the same machine).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use std::time::Duration;
use xalign_bench::{conv_shapes, ConvFixture};
use xalign_core::kernels::conv;

fn bench_conv(c: &mut Criterion) {
    xalign_cli::amx::request();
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
        // With the row windows' and the large packed weights' optional scratch, as the
        // interpreter's shared scratch gives it where it is large enough.
        let mut scratch = vec![0u8; plan.scratch_bytes + plan.window_bytes + plan.packed_bytes];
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

/// The shipped model's X-FF up-projection (node 33): a 4×4 stride-4 transposed conv from the
/// fuser's 25×25×64 to 100×100×48, whose sixteen phases are 1×1 convs (`transpose_conv/simd.rs`).
/// Scratch as the interpreter gives it (its shared scratch, 1 MiB here).
fn bench_transpose_conv(c: &mut Criterion) {
    use xalign_core::kernels::transpose_conv::{self, TransposeConvParams, TransposeConvPlan};
    use xalign_core::tensor::Requant;
    xalign_cli::amx::request();
    use xalign_core::{Padding, Shape4};
    let mut group = c.benchmark_group("transpose_conv");
    group
        .sample_size(20)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3));
    let (cin, cout, k) = (64, 48, 4);
    let params = TransposeConvParams {
        stride_h: k,
        stride_w: k,
        dilation_h: 1,
        dilation_w: 1,
        padding: Padding::default(),
        output_padding_h: 0,
        output_padding_w: 0,
    };
    let is = Shape4::new(1, 25, 25, cin);
    let fs = Shape4::new(cout, k, k, cin);
    let bytes = |n: usize, seed: usize| -> Vec<i8> {
        (0..n).map(|i| ((i * 37 + seed * 11) % 251) as i8).collect()
    };
    let (x, w) = (bytes(25 * 25 * cin, 1), bytes(cout * k * k * cin, 2));
    let bias: Vec<i32> = (0..cout as i32).map(|c| c * 523 - 7_000).collect();
    let mult: Vec<i32> = (0..cout as i32).map(|c| (1 << 30) + c * 4_099).collect();
    let shift: Vec<i32> = vec![-9; cout];
    let rq = Requant {
        multipliers: &mult,
        shifts: &shift,
        output_zero_point: -2,
        act_min: -128,
        act_max: 127,
    };
    let plan = TransposeConvPlan::new(params, is, -3, fs, &w, Some(&bias), rq).unwrap();
    let o = plan.output;
    let mut out = vec![0i8; o.n * o.h * o.w * o.c];
    let mut scratch = vec![0u8; plan.scratch_bytes.max(1 << 20)];
    group.throughput(Throughput::Elements((25 * 25 * k * k * cin * cout) as u64));
    group.bench_function(BenchmarkId::new("4x4s4_64to48_25x25", "simd"), |b| {
        b.iter(|| transpose_conv::simd::eval(&plan, &x, &mut out, &mut scratch).unwrap())
    });
    group.bench_function(BenchmarkId::new("4x4s4_64to48_25x25", "reference"), |b| {
        b.iter(|| transpose_conv::reference::eval(&plan, &x, &mut out).unwrap())
    });
    group.finish();
}

criterion_group!(benches, bench_conv, bench_transpose_conv);
criterion_main!(benches);
