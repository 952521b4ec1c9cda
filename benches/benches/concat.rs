//! int8 concat along channels at the reference model's BEV decoder shape: 100×100×48 and
//! 100×100×64 into 100×100×112, both inputs requantized (`tables`) or both copied (`copies`,
//! inputs sharing the output's quantization). `reference` is the scalar specification, `simd`
//! the fast path. Throughput: output bytes.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use xalign_core::kernels::concat::{self, Axis, ConcatPlan};
use xalign_core::tensor::QuantParams;
use xalign_core::Shape4;

fn bench_concat(c: &mut Criterion) {
    let mut group = c.benchmark_group("concat");
    let q = |scale: f32, zero_point: i32| QuantParams { scale, zero_point };
    let out_q = q(0.1, -5);
    let (a, b) = (Shape4::new(1, 100, 100, 48), Shape4::new(1, 100, 100, 64));
    let cases = [
        (
            "bev_48_64_to_112_tables",
            [(a, q(0.07, 3)), (b, q(0.13, -20))],
        ),
        ("bev_48_64_to_112_copies", [(a, out_q), (b, out_q)]),
    ];
    for (name, ins) in cases {
        let plan = ConcatPlan::new(Axis::C, &ins, out_q).unwrap();
        let data: Vec<Vec<i8>> = ins
            .iter()
            .map(|(s, _)| {
                (0..s.n * s.h * s.w * s.c)
                    .map(|i| (i * 37 % 251) as i8)
                    .collect()
            })
            .collect();
        let refs: Vec<&[i8]> = data.iter().map(|d| d.as_slice()).collect();
        let mut out = vec![0i8; 100 * 100 * 112];
        group.throughput(Throughput::Bytes(out.len() as u64));
        group.bench_function(BenchmarkId::new(name, "reference"), |bch| {
            bch.iter(|| concat::reference::eval(&plan, &refs, &mut out).unwrap())
        });
        group.bench_function(BenchmarkId::new(name, "simd"), |bch| {
            bch.iter(|| concat::simd::eval(&plan, &refs, &mut out).unwrap())
        });
    }
    group.finish();
}

criterion_group!(benches, bench_concat);
criterion_main!(benches);
