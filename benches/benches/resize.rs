//! Bilinear resize at the reference model's shapes (PyTorch `upsample_bilinear2d`,
//! `align_corners=False` → half-pixel centres): the camera FPN's 6×6×11×96 → 12×22, the BEV
//! decoder's 50×50×64 → 100×100 and the 6-class head's 100×100×6 → 200×200. `reference` is
//! the scalar specification, `simd` the separable fast path. Throughput: output values.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use xalign_core::kernels::resize::{self, ResizeMethod, ResizePlan};
use xalign_core::Shape4;

fn bench_resize(c: &mut Criterion) {
    let mut group = c.benchmark_group("resize");
    let shapes = [
        (
            "bilinear_6x6x11x96_to_12x22",
            Shape4::new(6, 6, 11, 96),
            12,
            22,
        ),
        (
            "bilinear_50x50x64_to_100x100",
            Shape4::new(1, 50, 50, 64),
            100,
            100,
        ),
        (
            "bilinear_100x100x6_to_200x200",
            Shape4::new(1, 100, 100, 6),
            200,
            200,
        ),
    ];
    for (name, is, oh, ow) in shapes {
        let plan = ResizePlan::new(is, oh, ow, ResizeMethod::Bilinear, false, true).unwrap();
        let n_in = is.n * is.h * is.w * is.c;
        let x: Vec<i8> = (0..n_in).map(|i| (i * 37 % 251) as i8).collect();
        let mut out = vec![0i8; is.n * oh * ow * is.c];
        group.throughput(Throughput::Elements(out.len() as u64));
        group.bench_function(BenchmarkId::new(name, "reference"), |b| {
            b.iter(|| resize::reference::eval(&plan, &x, &mut out).unwrap())
        });
        group.bench_function(BenchmarkId::new(name, "simd"), |b| {
            b.iter(|| resize::simd::eval(&plan, &x, &mut out).unwrap())
        });
    }
    group.finish();
}

criterion_group!(benches, bench_resize);
criterion_main!(benches);
