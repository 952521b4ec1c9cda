//! The sensor front ends at nuScenes size.
//!
//! `voxel_pool/nuscenes/*`: BEVFusion's nuScenes camera setup (6 cameras, 118 depth bins, 32×88
//! features, 80 context channels, 256×256 BEV at 0.4 m), int8. `interval` is the core's kernel
//! over the precomputed interval table; `naive_scatter` is the per-point scatter the interval
//! table replaces — every frustum point in frustum order, its cell looked up in a precomputed
//! per-point array, its product added into an i32 accumulator for the whole BEV, then one
//! requantization pass. Both skip zero depth weights and both get the geometry for free, so the
//! ratio is the data layout alone. `lss_per_frame` is the pooling as LSS did it before
//! BEVFusion's precomputation: geometry per frame, every kept point scattered, zero weights
//! included. `build_table` is the one-time geometry + sort.
//! Throughput: multiply-accumulates (kept points × channels).
//!
//! `pillars/34k/*`: a 34 000-point sweep (a nuScenes LIDAR_TOP sweep holds about 34 000
//! points) through 0.4 m pillars (256×256), ≤ 16 000 pillars of ≤ 20 points, a 64-channel PFN.
//! Throughput: points.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use std::time::Duration;
use xalign_cli::int8::bev_pool::{nuscenes_rig, OwnedGeometry};
use xalign_cli::int8::pillars::OwnedPillarNet;
use xalign_cli::reference::pillars::PillarNetF32;
use xalign_core::fixed::requantize;
use xalign_core::kernels::pillars::{
    self, PaddedPoints, PillarAxis, PillarParams, PillarPlan, DECORATED_FEATURES,
};
use xalign_core::kernels::voxel_pool::geometry::{Frustum, Interval, PointCell};
use xalign_core::kernels::voxel_pool::{self, DepthQuant, VoxelPoolParams, VoxelPoolPlan};
use xalign_core::tensor::QuantParams;

const CHANNELS: usize = 80;

struct Lcg(u64);
impl Lcg {
    fn uniform(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let (u, v) = (self.uniform().max(1e-12), self.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// A depth softmax per pixel (logits N(0, spread²)), quantized to u8 at 1/256.
fn depth_u8(rng: &mut Lcg, pixels: usize, d: usize, spread: f64) -> Vec<u8> {
    let mut out = Vec::with_capacity(pixels * d);
    for _ in 0..pixels {
        let l: Vec<f64> = (0..d).map(|_| spread * rng.normal()).collect();
        let m = l.iter().cloned().fold(f64::MIN, f64::max);
        let e: Vec<f64> = l.iter().map(|v| (v - m).exp()).collect();
        let s: f64 = e.iter().sum();
        out.extend(e.iter().map(|v| (v / s * 256.0).round().min(255.0) as u8));
    }
    out
}

/// The per-point scatter the interval table replaces (see the module docs).
#[allow(clippy::too_many_arguments)]
fn naive_scatter(
    cells: &[u32],
    depth: &[u8],
    context: &[i8],
    d_bins: usize,
    acc: &mut [i32],
    out: &mut [i8],
    m: (i32, i32),
    zc: i32,
) {
    acc.fill(0);
    for (i, &cell) in cells.iter().enumerate() {
        if cell == u32::MAX {
            continue;
        }
        let p = depth[i] as i32;
        if p == 0 {
            continue;
        }
        let pixel = i / d_bins;
        let row = &context[pixel * CHANNELS..(pixel + 1) * CHANNELS];
        let a = &mut acc[cell as usize * CHANNELS..(cell as usize + 1) * CHANNELS];
        for (a, &x) in a.iter_mut().zip(row) {
            *a += p * (x as i32 - zc);
        }
    }
    for (o, &a) in out.iter_mut().zip(acc.iter()) {
        *o = requantize(a, m.0, m.1, 0, -128, 127) as i8;
    }
}

/// LSS's way (before BEVFusion's precomputation): the geometry of every frustum point
/// recomputed per frame, then every kept point's product scattered (no zero skipping: LSS
/// multiplies the dense frustum feature tensor), then requantization.
#[allow(clippy::too_many_arguments)]
fn lss_per_frame(
    frustum: &Frustum,
    cams: &[xalign_core::kernels::voxel_pool::geometry::Camera],
    depth: &[u8],
    context: &[i8],
    d_bins: usize,
    acc: &mut [i32],
    out: &mut [i8],
    m: (i32, i32),
) {
    acc.fill(0);
    let mut i = 0usize;
    frustum
        .walk(cams, |_, c| {
            if let PointCell::Cell(cell) = c {
                let p = depth[i] as i32;
                let pixel = i / d_bins;
                let row = &context[pixel * CHANNELS..(pixel + 1) * CHANNELS];
                let a = &mut acc[cell as usize * CHANNELS..(cell as usize + 1) * CHANNELS];
                for (a, &x) in a.iter_mut().zip(row) {
                    *a += p * x as i32;
                }
            }
            i += 1;
        })
        .unwrap();
    for (o, &a) in out.iter_mut().zip(acc.iter()) {
        *o = requantize(a, m.0, m.1, 0, -128, 127) as i8;
    }
}

fn bench_voxel_pool(c: &mut Criterion) {
    let mut group = c.benchmark_group("voxel_pool");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(4));
    let (params, cams) = nuscenes_rig();
    let g = OwnedGeometry::build(params, &cams).unwrap();
    let table = g.table();
    let shape = table.shape();
    let mut rng = Lcg(7);
    let context: Vec<i8> = (0..shape.pixels * CHANNELS)
        .map(|_| (rng.normal() * 30.0).clamp(-128.0, 127.0) as i8)
        .collect();
    let qp = VoxelPoolParams {
        channels: CHANNELS,
        depth: DepthQuant {
            scale: 1.0 / 256.0,
            zero_point: 0,
        },
        context: QuantParams::new(0.03, 0).unwrap(),
        output: QuantParams::new(0.05, 0).unwrap(),
    };
    let plan = VoxelPoolPlan::new(qp, &table).unwrap();
    // Per-point cells for the naive scatter, precomputed so it pays no geometry either.
    let frustum = Frustum::new(params, cams.len()).unwrap();
    let mut cells = Vec::with_capacity(g.counts.frustum_points);
    frustum
        .walk(&cams, |_, c| {
            cells.push(match c {
                PointCell::Cell(c) => c,
                _ => u32::MAX,
            })
        })
        .unwrap();
    let mut acc = vec![0i32; plan.output_len()];
    let mut naive_out = vec![0i8; plan.output_len()];
    let mut out = vec![0i8; plan.output_len()];
    let mut scratch = vec![0u8; plan.scratch_bytes];
    let m = (plan.multiplier.multiplier, plan.multiplier.shift);
    // `nuscenes`: a peaked depth softmax (most bins quantize to 0); `nuscenes_dense`: a flat
    // one (every bin non-zero), the worst case for both.
    for (id, spread) in [("nuscenes", 3.0), ("nuscenes_dense", 0.3)] {
        let depth = depth_u8(&mut rng, shape.pixels, shape.depth_bins, spread);
        let nonzero = table
            .entries()
            .iter()
            .filter(|&&e| {
                let (p, d) = shape.decode(e);
                depth[p * shape.depth_bins + d] != 0
            })
            .count();
        eprintln!(
            "voxel_pool/{id}: {} frustum points, {} kept, {} with a non-zero depth weight, \
             {} occupied cells, fullest {}, table {} bytes, naive accumulator {} bytes",
            g.counts.frustum_points,
            g.counts.kept,
            nonzero,
            g.counts.occupied_cells,
            g.counts.max_interval,
            g.entries.len() * 4 + g.intervals.len() * 12,
            acc.len() * 4,
        );
        naive_scatter(
            &cells,
            &depth,
            &context,
            shape.depth_bins,
            &mut acc,
            &mut naive_out,
            m,
            0,
        );
        voxel_pool::eval(&plan, &table, &depth, &context, &mut out, &mut scratch).unwrap();
        assert_eq!(naive_out, out, "the naive scatter computes the same BEV");
        group.throughput(Throughput::Elements(plan.macs(&table)));
        group.bench_function(BenchmarkId::new(id, "interval"), |b| {
            b.iter(|| {
                voxel_pool::simd::eval(&plan, &table, &depth, &context, &mut out, &mut scratch)
                    .unwrap()
            })
        });
        group.bench_function(BenchmarkId::new(id, "naive_scatter"), |b| {
            b.iter(|| {
                naive_scatter(
                    &cells,
                    &depth,
                    &context,
                    shape.depth_bins,
                    &mut acc,
                    &mut naive_out,
                    m,
                    0,
                )
            })
        });
        if id == "nuscenes" {
            lss_per_frame(
                &frustum,
                &cams,
                &depth,
                &context,
                shape.depth_bins,
                &mut acc,
                &mut naive_out,
                m,
            );
            assert_eq!(
                naive_out, out,
                "the LSS-style pooling computes the same BEV"
            );
            group.bench_function(BenchmarkId::new(id, "lss_per_frame"), |b| {
                b.iter(|| {
                    lss_per_frame(
                        &frustum,
                        &cams,
                        &depth,
                        &context,
                        shape.depth_bins,
                        &mut acc,
                        &mut naive_out,
                        m,
                    )
                })
            });
            group.bench_function(BenchmarkId::new(id, "interval_reference"), |b| {
                b.iter(|| {
                    voxel_pool::reference::eval(&plan, &table, &depth, &context, &mut out).unwrap()
                })
            });
        }
    }
    group.throughput(Throughput::Elements(g.counts.frustum_points as u64));
    let mut counts = vec![0u32; shape.cells];
    let mut entries = vec![0u32; g.counts.kept];
    let mut intervals = vec![Interval::default(); g.counts.occupied_cells];
    group.bench_function(BenchmarkId::new("nuscenes", "build_table"), |b| {
        b.iter(|| {
            frustum
                .build(&cams, &mut counts, &mut entries, &mut intervals)
                .unwrap()
                .1
        })
    });
    group.finish();
}

fn sweep_bytes(rng: &mut Lcg, n: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(n * 20);
    for i in 0..n {
        let r = 2.0 + 70.0 * rng.uniform() * rng.uniform();
        let a = rng.uniform() * std::f64::consts::TAU;
        let z = if i % 4 == 0 {
            rng.uniform() * 3.0 - 1.5
        } else {
            -1.8 + 0.05 * rng.normal()
        };
        for v in [
            r * a.cos(),
            r * a.sin(),
            z,
            rng.uniform() * 255.0,
            (i % 32) as f64,
        ] {
            out.extend((v as f32).to_le_bytes());
        }
    }
    out
}

fn bench_pillars(c: &mut Criterion) {
    let mut group = c.benchmark_group("pillars");
    group
        .sample_size(20)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3));
    let axis = PillarAxis {
        min: -51.2,
        max: 51.2,
        step: 0.4,
    };
    let p = PillarParams {
        x: axis,
        y: axis,
        z_min: -5.0,
        z_max: 3.0,
        intensity_max: 255.0,
        max_pillars: 16_000,
        max_points: 20,
        padding: PaddedPoints::ZeroFeatures,
    };
    let mut rng = Lcg(11);
    let channels = 64;
    let net = PillarNetF32 {
        channels,
        weights: (0..channels * DECORATED_FEATURES)
            .map(|_| rng.normal() as f32 * 0.1)
            .collect(),
        bias: (0..channels).map(|_| rng.normal() as f32 * 0.1).collect(),
    };
    let qnet = OwnedPillarNet::quantize(&p, &net, 0.02, -128).unwrap();
    let plan = PillarPlan::new(p, qnet.net()).unwrap();
    let sweep = sweep_bytes(&mut rng, 34_000);
    let mut canvas = vec![0i8; plan.canvas_len()];
    let mut scratch = vec![0u8; plan.scratch_bytes];
    let stats = pillars::eval(&plan, &sweep, &mut canvas, &mut scratch).unwrap();
    eprintln!(
        "pillars/34k: {stats:?}, scratch {} bytes",
        plan.scratch_bytes
    );
    group.throughput(Throughput::Elements(34_000));
    group.bench_function(BenchmarkId::new("34k", "simd"), |b| {
        b.iter(|| pillars::simd::eval(&plan, &sweep, &mut canvas, &mut scratch).unwrap())
    });
    group.bench_function(BenchmarkId::new("34k", "reference"), |b| {
        b.iter(|| pillars::reference::eval(&plan, &sweep, &mut canvas, &mut scratch).unwrap())
    });
    group.finish();
}

criterion_group!(benches, bench_voxel_pool, bench_pillars);
criterion_main!(benches);
