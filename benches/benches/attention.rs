//! int8 multi-head attention benches (the fast path at its scratch: AMX where the CPU and OS have
//! it, else the blocked path), and, on the small
//! shape, the reference. Throughput in the two matmuls' MACs (2·heads·N²·dh). IDs:
//! `attention/<shape>/<path>` (`simd`: the table filled in the scratch on every call;
//! `kept_table`: a table kept across calls, `attention::eval_with_table`);
//! `benches/peers/compare_f32.py --bench attention --peer
//! ort_attention.py` times ONNX Runtime's f32 attention in the same run.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use std::time::Duration;
use xalign_bench::{attention_data, attention_shapes};
use xalign_core::kernels::attention::{self, pv_multiplier, AttentionPlan};
use xalign_core::kernels::softmax;
use xalign_core::tensor::{QuantParams, Requant};

fn bench_attention(c: &mut Criterion) {
    // The AMX path where the CPU and OS have it, as in the CLI (`XALIGN_NO_AMX=1`: off).
    xalign_cli::amx::request();
    let mut group = c.benchmark_group("attention");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3));
    for shape in attention_shapes() {
        let [q, k, v] = attention_data(&shape);
        let qp = QuantParams::new(0.05, 3).unwrap();
        let pv = pv_multiplier(0.05, 0.05).unwrap();
        let (m, s) = ([pv.multiplier], [pv.shift]);
        let rq = Requant {
            multipliers: &m,
            shifts: &s,
            output_zero_point: 3,
            act_min: -128,
            act_max: 127,
        };
        let beta = 1.0 / (shape.head_dim as f32).sqrt();
        let plan = AttentionPlan::new(
            shape.tokens,
            shape.heads,
            shape.head_dim,
            qp,
            qp,
            qp,
            beta,
            rq,
        )
        .unwrap();
        let macs = 2 * shape.heads * shape.tokens * shape.tokens * shape.head_dim;
        group.throughput(Throughput::Elements(macs as u64));
        let mut out = vec![0i8; plan.len()];
        // The fast paths' scratch (the blocked path's, or the AMX path's where it is larger).
        let mut scratch = vec![0u8; plan.scratch_bytes.max(plan.amx_bytes)];
        group.bench_function(BenchmarkId::new(shape.id, "simd"), |b| {
            b.iter(|| attention::simd::eval(&plan, &q, &k, &v, &mut out, &mut scratch).unwrap())
        });
        // With the exponential table kept across calls, as the interpreter keeps one per
        // attention node where the arena has the room (the warm-up fills it).
        let mut entries = vec![0i32; plan.softmax.exp_table_len()];
        let mut table = softmax::simd::ExpTable::new(&plan.softmax, &mut entries).unwrap();
        group.bench_function(BenchmarkId::new(shape.id, "kept_table"), |b| {
            b.iter(|| {
                attention::eval_with_table(&plan, &q, &k, &v, &mut out, &mut scratch, &mut table)
                    .unwrap()
            })
        });
        if shape.with_reference {
            group.bench_function(BenchmarkId::new(shape.id, "reference"), |b| {
                b.iter(|| {
                    attention::reference::eval(&plan, &q, &k, &v, &mut out, &mut scratch).unwrap()
                })
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench_attention);
criterion_main!(benches);
