//! int8 add and mul at the reference model's largest shape (the BEV decoder's skip add,
//! 100×100×48, both inputs full), and with one side broadcast along the pixels (a per-channel
//! 1×1×1×48 tensor). `reference` is the scalar specification, `simd` the fast path.
//! Throughput: output values.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use xalign_core::kernels::elementwise::{self, AddParams, BinaryOp, BinaryPlan, MulParams};
use xalign_core::Shape4;

fn bench_elementwise(c: &mut Criterion) {
    let mut group = c.benchmark_group("elementwise");
    let add = AddParams::from_scales(0.05, 3, 0.08, -7, 0.1, -2).unwrap();
    let mul = MulParams::from_scales(0.05, 3, 0.08, -7, 0.2, -2).unwrap();
    let full = Shape4::new(1, 100, 100, 48);
    let cases = [
        ("add_100x100x48", BinaryOp::Add(add), full),
        (
            "add_100x100x48_channel_broadcast",
            BinaryOp::Add(add),
            Shape4::new(1, 1, 1, 48),
        ),
        ("mul_100x100x48", BinaryOp::Mul(mul), full),
    ];
    for (name, op, b_shape) in cases {
        let plan = BinaryPlan::new(op, full, b_shape, -128, 127).unwrap();
        let n = 100 * 100 * 48;
        let a: Vec<i8> = (0..n).map(|i| (i * 37 % 251) as i8).collect();
        let b: Vec<i8> = (0..b_shape.n * b_shape.h * b_shape.w * b_shape.c)
            .map(|i| (i * 91 % 241) as i8)
            .collect();
        let mut out = vec![0i8; n];
        group.throughput(Throughput::Elements(n as u64));
        group.bench_function(BenchmarkId::new(name, "reference"), |bch| {
            bch.iter(|| elementwise::reference::eval(&plan, &a, &b, &mut out).unwrap())
        });
        group.bench_function(BenchmarkId::new(name, "simd"), |bch| {
            bch.iter(|| elementwise::simd::eval(&plan, &a, &b, &mut out).unwrap())
        });
    }
    group.finish();
}

criterion_group!(benches, bench_elementwise);
criterion_main!(benches);
