//! LiDAR pillars: the fast path equals the reference bit for bit; the statistics and the pillar
//! assignment equal the host reference's independent implementation of mmdet3d's rules; int8
//! canvas against the f32 reference; hostile sweeps (all NaN, infinities, huge counts, one
//! pillar, duplicates, boundary coordinates, random bytes, truncated records) never panic and
//! are counted. Fixed seeds.

mod common;

use common::Rng;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use xalign_cli::int8::pillars::{pillars_i8, OwnedPillarNet};
use xalign_cli::reference::pillars::{assign, pillars_f32, PillarNetF32};
use xalign_core::kernels::pillars::{
    self, reference, simd, PaddedPoints, PillarAxis, PillarParams, PillarPlan, PillarStats,
    DECORATED_FEATURES, POINT_BYTES,
};
use xalign_core::Error;

fn params(max_pillars: usize, max_points: usize, padding: PaddedPoints) -> PillarParams {
    PillarParams {
        x: PillarAxis {
            min: -51.2,
            max: 51.2,
            step: 0.8,
        },
        y: PillarAxis {
            min: -51.2,
            max: 51.2,
            step: 0.8,
        },
        z_min: -5.0,
        z_max: 3.0,
        intensity_max: 255.0,
        max_pillars,
        max_points,
        padding,
    }
}

fn to_bytes(points: &[[f32; 5]]) -> Vec<u8> {
    points
        .iter()
        .flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes()))
        .collect()
}

/// A street-like sweep: a ground ring pattern, walls and cars, plus some far points.
fn sweep(rng: &mut Rng, n: usize) -> Vec<[f32; 5]> {
    (0..n)
        .map(|i| {
            let ring = (i % 32) as f32;
            let r = 2.0 + 70.0 * rng.uniform() as f32 * rng.uniform() as f32;
            let a = (rng.uniform() * std::f64::consts::TAU) as f32;
            let z = if i % 4 == 0 {
                rng.uniform() as f32 * 3.0 - 1.5
            } else {
                -1.8 + 0.05 * rng.normal()
            };
            [
                r * a.cos(),
                r * a.sin(),
                z,
                (rng.uniform() * 255.0) as f32,
                ring,
            ]
        })
        .collect()
}

fn random_net(rng: &mut Rng, channels: usize) -> PillarNetF32 {
    // Feature magnitudes differ by 1000× (metres vs offsets); weights scaled so each
    // feature contributes comparably, as a trained PFN's do.
    let mag = [0.02f32, 0.02, 0.3, 0.004, 2.0, 2.0, 0.3, 3.0, 3.0];
    PillarNetF32 {
        channels,
        weights: (0..channels * DECORATED_FEATURES)
            .map(|i| rng.normal() * mag[i % DECORATED_FEATURES])
            .collect(),
        bias: (0..channels).map(|_| rng.normal() * 0.3).collect(),
    }
}

fn canvas_params(canvas: &[f32]) -> (f32, i32) {
    let hi = canvas.iter().fold(0.0f32, |a, &v| a.max(v));
    // ReLU output: the whole int8 range covers [0, hi], zero at −128.
    (hi.max(1e-3) / 255.0, -128)
}

fn run_both(p: PillarParams, net: &OwnedPillarNet, bytes: &[u8]) -> (Vec<i8>, PillarStats) {
    let plan = PillarPlan::new(p, net.net()).unwrap();
    let mut want = vec![0i8; plan.canvas_len()];
    let mut got = vec![5i8; plan.canvas_len()];
    let mut scratch = vec![0u8; plan.scratch_bytes];
    let s1 = reference::eval(&plan, bytes, &mut want, &mut scratch).unwrap();
    let s2 = simd::eval(&plan, bytes, &mut got, &mut scratch).unwrap();
    assert_eq!(s1, s2);
    assert_eq!(got, want);
    (want, s1)
}

#[test]
fn int8_canvas_against_f32_and_fast_path_equals_reference() {
    let mut rng = Rng(0x9111);
    let mut worst = 0.0f64;
    let mut sum = 0.0f64;
    let mut n = 0usize;
    for (trial, &(channels, max_pillars, max_points, padding)) in [
        (64, 12_000, 32, PaddedPoints::ZeroFeatures),
        (17, 4_000, 20, PaddedPoints::Ignore),
        (1, 800, 7, PaddedPoints::ZeroFeatures),
        (33, 16_384, 64, PaddedPoints::Ignore),
    ]
    .iter()
    .enumerate()
    {
        let p = params(max_pillars, max_points, padding);
        let net = random_net(&mut rng, channels);
        let bytes = to_bytes(&sweep(&mut rng, 20_000));
        let (canvas, fstats) = pillars_f32(&p, &net, &bytes);
        let (so, zo) = canvas_params(&canvas);
        let qnet = OwnedPillarNet::quantize(&p, &net, so, zo).unwrap();
        let (got, stats) = run_both(p, &qnet, &bytes);
        assert_eq!(stats, fstats, "trial {trial}");
        assert_eq!(stats.points, stats.kept + stats.dropped());
        // Over the cells that hold a pillar (the empty ones are exact by construction).
        let a = assign(&p, &bytes);
        for ((ix, iy), _) in &a.pillars {
            let base = (ix * 128 + iy) * channels;
            for k in base..base + channels {
                let want = (canvas[k] as f64 / so as f64 + zo as f64).clamp(-128.0, 127.0);
                let e = (got[k] as f64 - want).abs();
                worst = worst.max(e);
                sum += e;
                n += 1;
            }
        }
    }
    println!(
        "pillar canvas int8 vs f32 over occupied cells: max {worst:.3} LSB, mean {:.4} LSB",
        sum / n as f64
    );
    // Nine int8 features, each within half a step, move a unit by at most the sum of nine
    // half-step contributions; with weights that weigh every feature alike that is ~3 output
    // LSB at worst, and the mean stays near the rounding floor (docs/quantization.md).
    assert!(worst <= 3.0, "max error {worst} LSB");
    assert!(sum / n as f64 <= 0.5, "mean error {} LSB", sum / n as f64);
}

#[test]
fn capacity_is_first_come_first_served_in_file_order() {
    let p = params(3, 2, PaddedPoints::Ignore);
    let at = |x: f32, y: f32, tag: f32| [x, y, 0.0, tag, 0.0];
    let pts = [
        at(0.1, 0.1, 1.0),   // pillar A
        at(0.2, 0.2, 2.0),   // A
        at(0.3, 0.3, 3.0),   // A is full: point overflow
        at(5.1, 5.1, 4.0),   // pillar B
        at(9.1, 9.1, 5.0),   // pillar C
        at(20.0, 0.0, 6.0),  // a fourth pillar: pillar overflow
        at(5.2, 5.2, 7.0),   // B
        at(-60.0, 0.0, 8.0), // outside
        [f32::NAN, 0.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, f32::INFINITY, 0.0],
        [0.0, 0.0, 0.0, 0.0, f32::NAN], // ring is not used: kept
    ];
    let bytes = to_bytes(&pts);
    let a = assign(&p, &bytes);
    let tags: Vec<Vec<f32>> = a
        .pillars
        .iter()
        .map(|(_, pts)| pts.iter().map(|q| q[3]).collect())
        .collect();
    assert_eq!(tags, vec![vec![1.0, 2.0], vec![4.0, 7.0], vec![5.0]]);
    let want = PillarStats {
        points: 11,
        trailing_bytes: 0,
        non_finite: 2,
        out_of_range: 1,
        pillar_overflow: 1,
        point_overflow: 2, // the third A point and the ring-NaN point (also in A)
        kept: 5,
        pillars: 3,
    };
    assert_eq!(a.stats, want);
    let mut rng = Rng(4);
    let net = random_net(&mut rng, 5);
    let qnet = OwnedPillarNet::quantize(&p, &net, 0.01, -128).unwrap();
    let (_, stats) = run_both(p, &qnet, &bytes);
    assert_eq!(stats, want);
}

#[test]
fn grid_boundaries_follow_floor_and_half_open_ranges() {
    let p = params(100, 4, PaddedPoints::Ignore);
    let pts = [
        [-51.2, -51.2, -5.0, 0.0, 0.0],   // both minima: kept, cell (0, 0)
        [51.2, 0.0, 0.0, 0.0, 0.0],       // x max: out
        [0.0, 51.2, 0.0, 0.0, 0.0],       // y max: out
        [0.0, 0.0, 3.0, 0.0, 0.0],        // z max: out
        [-51.200005, 0.0, 0.0, 0.0, 0.0], // just below x min: out (floor, not truncation)
        [51.19999, 51.19999, 2.99999, 0.0, 0.0], // last cell: kept
    ];
    let bytes = to_bytes(&pts);
    let a = assign(&p, &bytes);
    assert_eq!(a.stats.kept, 2);
    assert_eq!(a.stats.out_of_range, 4);
    assert_eq!(a.pillars[0].0, (0, 0));
    assert_eq!(a.pillars[1].0, (127, 127));
    let mut rng = Rng(5);
    let qnet = OwnedPillarNet::quantize(&p, &random_net(&mut rng, 3), 0.01, -128).unwrap();
    let (canvas, stats) = run_both(p, &qnet, &bytes);
    assert_eq!(stats, a.stats);
    let filled = canvas
        .chunks_exact(3)
        .filter(|c| c.iter().any(|&v| v != -128));
    assert!(filled.count() <= 2);
}

fn hostile_case(name: &str, pts: Vec<[f32; 5]>, extra: &[u8], p: PillarParams) -> PillarStats {
    let mut bytes = to_bytes(&pts);
    bytes.extend_from_slice(extra);
    let mut rng = Rng(77);
    let net = random_net(&mut rng, 8);
    let qnet = OwnedPillarNet::quantize(&p, &net, 0.01, -128).unwrap();
    let (canvas, stats) = run_both(p, &qnet, &bytes);
    let (_, fstats) = pillars_f32(&p, &net, &bytes);
    assert_eq!(stats, fstats, "{name}");
    assert_eq!(stats.points, stats.kept + stats.dropped(), "{name}");
    assert_eq!(canvas.len(), 128 * 128 * 8);
    stats
}

#[test]
fn hostile_sweeps_are_counted_not_fatal() {
    let p = params(1000, 16, PaddedPoints::ZeroFeatures);
    let s = hostile_case("all NaN", vec![[f32::NAN; 5]; 5000], &[], p);
    assert_eq!((s.non_finite, s.kept, s.pillars), (5000, 0, 0));
    let s = hostile_case(
        "infinities",
        vec![[f32::INFINITY, f32::NEG_INFINITY, 0.0, 1.0, 0.0]; 100],
        &[],
        p,
    );
    assert_eq!(s.non_finite, 100);
    let s = hostile_case(
        "huge coordinates",
        vec![[f32::MAX, -f32::MAX, 1e30, f32::MAX, 0.0]; 100],
        &[],
        p,
    );
    assert_eq!(s.out_of_range, 100);
    // 200 000 copies of one point: one pillar, 16 kept.
    let s = hostile_case(
        "duplicates",
        vec![[1.0, 2.0, 0.0, 9.0, 3.0]; 200_000],
        &[],
        p,
    );
    assert_eq!((s.pillars, s.kept, s.point_overflow), (1, 16, 199_984));
    // Every point in one pillar, all different.
    let mut rng = Rng(6);
    let one: Vec<[f32; 5]> = (0..5000)
        .map(|_| {
            [
                0.05 + 0.7 * rng.uniform() as f32,
                0.05 + 0.7 * rng.uniform() as f32,
                rng.uniform() as f32,
                1e6,
                0.0,
            ]
        })
        .collect();
    let s = hostile_case("one pillar", one, &[], p);
    assert_eq!((s.pillars, s.kept), (1, 16));
    // More occupied cells than capacity.
    let grid: Vec<[f32; 5]> = (0..128 * 128)
        .map(|i| {
            let (ix, iy) = (i / 128, i % 128);
            [
                -51.0 + ix as f32 * 0.8,
                -51.0 + iy as f32 * 0.8,
                0.0,
                1.0,
                0.0,
            ]
        })
        .collect();
    let s = hostile_case("capacity", grid, &[], p);
    assert_eq!((s.pillars, s.pillar_overflow), (1000, 128 * 128 - 1000));
    // A truncated record at the end.
    let s = hostile_case("truncated", vec![[0.0; 5]; 3], &[1, 2, 3, 4, 5, 6, 7], p);
    assert_eq!((s.points, s.trailing_bytes, s.kept), (3, 7, 3));
    let s = hostile_case("empty", vec![], &[], p);
    assert_eq!(s, PillarStats::default());
}

#[test]
fn random_bytes_never_panic() {
    // A coarse grid (32×32) keeps each case cheap; the boundaries stay at ±51.2.
    let mut p = params(64, 8, PaddedPoints::ZeroFeatures);
    p.x.step = 3.2;
    p.y.step = 3.2;
    let mut rng = Rng(8);
    let net = random_net(&mut rng, 4);
    let qnet = OwnedPillarNet::quantize(&p, &net, 0.01, -128).unwrap();
    let plan = PillarPlan::new(p, qnet.net()).unwrap();
    let bufs = std::cell::RefCell::new((
        vec![0u8; plan.scratch_bytes],
        vec![0i8; plan.canvas_len()],
        vec![0i8; plan.canvas_len()],
    ));
    let mut runner = TestRunner::new_with_rng(
        Config {
            cases: 2000,
            failure_persistence: None,
            ..Config::default()
        },
        TestRng::from_seed(RngAlgorithm::ChaCha, &[11; 32]),
    );
    // Raw bytes, and records whose floats are drawn from the awkward ones (built from a
    // drawn seed: proptest's per-value trees are slow for thousands of floats in debug builds).
    let awkward = [
        f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        -0.0,
        51.2,
        -51.2,
        f32::MIN_POSITIVE,
        f32::MAX,
        3.0,
        -5.0,
    ];
    let records = (any::<u64>(), 0usize..300).prop_map(move |(seed, n)| {
        let mut rng = Rng(seed | 1);
        let pts: Vec<[f32; 5]> = (0..n)
            .map(|_| {
                std::array::from_fn(|_| {
                    if rng.uniform() < 0.3 {
                        awkward[(rng.uniform() * awkward.len() as f64) as usize % awkward.len()]
                    } else {
                        (rng.uniform() as f32 - 0.5) * 120.0
                    }
                })
            })
            .collect();
        to_bytes(&pts)
    });
    let bytes = prop_oneof![proptest::collection::vec(any::<u8>(), 0..2000), records];
    runner
        .run(&bytes, |b| {
            let (scratch, canvas, canvas2) = &mut *bufs.borrow_mut();
            let s = pillars::eval(&plan, &b, canvas, scratch).unwrap();
            let s2 = reference::eval(&plan, &b, canvas2, scratch).unwrap();
            prop_assert_eq!(s, s2);
            prop_assert_eq!(&*canvas, &*canvas2);
            prop_assert_eq!(s.points, s.kept + s.dropped());
            prop_assert_eq!(s.points * POINT_BYTES + s.trailing_bytes, b.len());
            Ok(())
        })
        .unwrap();
}

#[test]
fn plan_and_eval_errors() {
    let mut rng = Rng(10);
    let p = params(100, 8, PaddedPoints::Ignore);
    let net = random_net(&mut rng, 4);
    let qnet = OwnedPillarNet::quantize(&p, &net, 0.01, -128).unwrap();
    let bad = |f: &dyn Fn(&mut PillarParams)| {
        let mut q = p;
        f(&mut q);
        PillarPlan::new(q, qnet.net()).map(|_| ()).unwrap_err()
    };
    use xalign_core::error::GridAxis;
    assert_eq!(
        bad(&|q| q.x.step = 0.0),
        Error::InvalidGridAxis(GridAxis::X)
    );
    assert_eq!(
        bad(&|q| q.y.min = f32::NAN),
        Error::InvalidGridAxis(GridAxis::Y)
    );
    assert_eq!(
        bad(&|q| q.z_max = q.z_min),
        Error::InvalidGridAxis(GridAxis::Z)
    );
    assert_eq!(bad(&|q| q.max_pillars = 0), Error::ZeroDimension);
    assert_eq!(bad(&|q| q.max_points = 0), Error::ZeroDimension);
    assert_eq!(bad(&|q| q.max_points = 5000), Error::SizeOverflow);
    assert_eq!(bad(&|q| q.intensity_max = -1.0), Error::InvalidScale);
    let mut short = qnet.clone();
    short.weights.pop();
    assert!(matches!(
        PillarPlan::new(p, short.net()),
        Err(Error::BufferLength { .. })
    ));
    let plan = PillarPlan::new(p, qnet.net()).unwrap();
    let mut canvas = vec![0i8; plan.canvas_len()];
    let mut scratch = vec![0u8; plan.scratch_bytes];
    assert!(matches!(
        pillars::eval(&plan, &[], &mut canvas[1..], &mut scratch),
        Err(Error::BufferLength { .. })
    ));
    assert!(matches!(
        pillars::eval(&plan, &[], &mut canvas, &mut scratch[..100]),
        Err(Error::ScratchTooSmall { .. })
    ));
    let (c, s) = pillars_i8(p, &qnet, &[]).unwrap();
    assert_eq!(s, PillarStats::default());
    assert!(c.iter().all(|&v| v == -128));
}

#[test]
fn both_fast_path_variants_equal_the_reference() {
    let mut rng = Rng(12);
    let p = params(3000, 12, PaddedPoints::ZeroFeatures);
    let bytes = to_bytes(&sweep(&mut rng, 8000));
    // 16-channel blocks on AVX-512 VNNI (`pillars/vnni.rs`, two per pass): one, an odd count
    // (48: a pair then one), an even one (64), and blocks with an 8-lane and a scalar tail (40,
    // 37) after them.
    for channels in [1, 8, 13, 16, 37, 40, 48, 64] {
        let net = random_net(&mut rng, channels);
        // A normal canvas scale: max before requantization.
        let q = OwnedPillarNet::quantize(&p, &net, 0.02, -128).unwrap();
        assert!(PillarPlan::new(p, q.net()).unwrap().max_before_requant);
        run_both(p, &q, &bytes);
        // Per-tensor requantization (one multiplier and shift for every channel).
        let mut pt = OwnedPillarNet::quantize(&p, &net, 0.02, -128).unwrap();
        pt.multipliers.truncate(1);
        pt.shifts.truncate(1);
        assert!(PillarPlan::new(p, pt.net()).unwrap().max_before_requant);
        run_both(p, &pt, &bytes);
        // A canvas scale far below the weight scale (multiplier > 1, a left shift that can
        // wrap under double rounding): the fast path must fall back to requantizing every
        // row. Single rounding saturates instead of wrapping, so it keeps the shortcut.
        let q = OwnedPillarNet::quantize(&p, &net, 1e-7, -128).unwrap();
        assert!(q.shifts.iter().any(|&s| s > 0));
        assert_eq!(
            PillarPlan::new(p, q.net()).unwrap().max_before_requant,
            xalign_core::SINGLE_ROUNDING
        );
        run_both(p, &q, &bytes);
        // A bias next to the i32 limit (the bias add could wrap): fallback as well.
        let mut q = OwnedPillarNet::quantize(&p, &net, 0.02, -128).unwrap();
        q.bias[0] = i32::MAX - 1000;
        q.bias[channels - 1] = i32::MIN + 1000;
        assert!(!PillarPlan::new(p, q.net()).unwrap().max_before_requant);
        run_both(p, &q, &bytes);
    }
}
