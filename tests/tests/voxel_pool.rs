//! LSS voxel pooling: the core's geometry equals the BEVFusion formula (the host reference's own
//! f64 implementation) on random valid calibrations; the table holds every kept frustum point
//! once, sorted by cell; f32 pooling conserves mass; int8 pooling is within 1 output LSB of f32
//! pooling on the dequantized inputs; the fast path equals the reference bit for bit (odd
//! channel counts, extreme zero points, intervals beyond the i32 bound); every error is typed
//! and leaves the caller's buffers untouched. Fixed seeds.

mod common;

use common::Rng;
use xalign_cli::int8::bev_pool::{nuscenes_rig, pool_i8, OwnedGeometry};
use xalign_cli::reference::lss;
use xalign_core::error::{CalibMatrix, GridAxis};
use xalign_core::kernels::voxel_pool::geometry::{
    Axis, BevGrid, Binning, Camera, DepthBins, Frustum, FrustumParams, GeometryTable, Interval,
    PointCell, TableShape,
};
use xalign_core::kernels::voxel_pool::{
    self, reference, simd, DepthQuant, VoxelPoolParams, VoxelPoolPlan, MAX_I32_INTERVAL,
};
use xalign_core::tensor::QuantParams;
use xalign_core::Error;

/// A random but physically sensible rig: `n` cameras at random yaw, pitch and roll of a few
/// degrees, random focal length and principal point, a random resize and crop.
fn random_rig(rng: &mut Rng, n: usize, binning: Binning) -> (FrustumParams, Vec<Camera>) {
    let (mut params, _) = nuscenes_rig();
    params.feature_h = 4 + (rng.uniform() * 12.0) as usize;
    params.feature_w = 4 + (rng.uniform() * 30.0) as usize;
    params.image_h = params.feature_h * 8;
    params.image_w = params.feature_w * 8;
    params.depth = DepthBins {
        start: 0.5 + rng.uniform(),
        stop: 30.0 + 30.0 * rng.uniform(),
        step: 0.25 + rng.uniform(),
    };
    let step = 0.3 + rng.uniform();
    let half = 20.0 + 30.0 * rng.uniform();
    let axis = Axis {
        min: -half,
        max: half,
        step,
    };
    params.grid = BevGrid {
        x: axis,
        y: Axis {
            min: -half * 0.8,
            ..axis
        },
        z: Axis {
            min: -3.0,
            max: 5.0,
            step: 2.0 + 2.0 * rng.uniform(),
        },
    };
    params.binning = binning;
    let cams = (0..n)
        .map(|_| {
            let yaw = rng.uniform() * std::f64::consts::TAU;
            let pitch = (rng.uniform() - 0.5) * 0.2;
            let roll = (rng.uniform() - 0.5) * 0.1;
            let (cy, sy, cp, sp, cr, sr) = (
                yaw.cos(),
                yaw.sin(),
                pitch.cos(),
                pitch.sin(),
                roll.cos(),
                roll.sin(),
            );
            // Camera axes (right, down, forward) in LiDAR coordinates: yaw about z, then
            // pitch about the camera's right axis, then roll about its forward axis.
            let fwd = [cy * cp, sy * cp, -sp];
            let right0 = [sy, -cy, 0.0];
            let down0 = [
                fwd[1] * right0[2] - fwd[2] * right0[1],
                fwd[2] * right0[0] - fwd[0] * right0[2],
                fwd[0] * right0[1] - fwd[1] * right0[0],
            ];
            let right: [f64; 3] = std::array::from_fn(|k| cr * right0[k] + sr * down0[k]);
            let down: [f64; 3] = std::array::from_fn(|k| -sr * right0[k] + cr * down0[k]);
            let focal = 300.0 + 1000.0 * rng.uniform();
            let resize = 0.3 + 0.5 * rng.uniform();
            Camera {
                intrinsics: [
                    [focal, 0.0, 400.0 + 400.0 * rng.uniform()],
                    [
                        0.0,
                        focal * (0.98 + 0.04 * rng.uniform()),
                        250.0 + 250.0 * rng.uniform(),
                    ],
                    [0.0, 0.0, 1.0],
                ],
                camera_to_lidar_rotation: std::array::from_fn(|i| [right[i], down[i], fwd[i]]),
                camera_to_lidar_translation: [
                    (rng.uniform() - 0.5) * 3.0,
                    (rng.uniform() - 0.5) * 2.0,
                    -0.5 + rng.uniform(),
                ],
                post_rotation: [[resize, 0.0, 0.0], [0.0, resize, 0.0], [0.0, 0.0, 1.0]],
                post_translation: [-40.0 * rng.uniform(), -100.0 * rng.uniform(), 0.0],
            }
        })
        .collect();
    (params, cams)
}

/// Distance of a coordinate, in cells, to the nearest cell boundary on any axis.
fn boundary_distance(p: &FrustumParams, point: [f64; 3]) -> f64 {
    let axes = [&p.grid.x, &p.grid.y, &p.grid.z];
    (0..3)
        .map(|k| {
            let t = (point[k] - axes[k].min) / axes[k].step;
            (t - t.round()).abs()
        })
        .fold(f64::MAX, f64::min)
}

#[test]
fn geometry_equals_the_bevfusion_formula_on_random_calibrations() {
    let mut rng = Rng(0x6e0);
    let mut checked = 0usize;
    for trial in 0..24 {
        let binning = if trial % 3 == 2 {
            Binning::TruncateTowardZero
        } else {
            Binning::Floor
        };
        let (params, cams) = random_rig(&mut rng, 1 + trial % 6, binning);
        let frustum = Frustum::new(params, cams.len()).unwrap();
        let points = lss::frustum_points(&params, &cams).unwrap();
        let [_, ny, nz] = frustum.dims();
        let mut i = 0;
        frustum
            .walk(&cams, |_, cell| {
                let want = lss::cell(&params, points[i]);
                let got = match cell {
                    PointCell::Cell(c) => {
                        let c = c as usize;
                        Some([c / nz / ny, c / nz % ny, c % nz])
                    }
                    PointCell::Outside => None,
                    PointCell::NonFinite => panic!("finite calibration gave a non-finite point"),
                };
                // Two f64 evaluations of the same formula may disagree only for a point
                // within rounding distance of a cell boundary.
                if got != want {
                    let d = boundary_distance(&params, points[i]);
                    assert!(
                        d < 1e-9,
                        "trial {trial} point {i}: {got:?} vs {want:?}, {d}"
                    );
                }
                i += 1;
                checked += 1;
            })
            .unwrap();
    }
    assert!(checked > 100_000, "{checked}");
}

#[test]
fn table_holds_every_kept_point_once_sorted_by_cell() {
    let mut rng = Rng(0x7ab);
    for trial in 0..8 {
        let (params, cams) = random_rig(&mut rng, 1 + trial % 4, Binning::Floor);
        let g = OwnedGeometry::build(params, &cams).unwrap();
        let table = g.table();
        let mut expected = Vec::new();
        g.frustum
            .walk(&cams, |e, cell| {
                if let PointCell::Cell(c) = cell {
                    expected.push((c, e));
                }
            })
            .unwrap();
        // A stable counting sort: by cell, frustum order inside a cell.
        expected.sort_by_key(|&(c, _)| c);
        let mut got = Vec::new();
        for iv in table.intervals() {
            for &e in &table.entries()[iv.start as usize..(iv.start + iv.len) as usize] {
                got.push((iv.cell, e));
            }
        }
        assert_eq!(got, expected, "trial {trial}");
        let c = g.counts;
        assert_eq!(c.kept + c.outside + c.non_finite, c.frustum_points);
        assert_eq!(c.occupied_cells, table.intervals().len());
        assert_eq!(
            c.max_interval,
            table
                .intervals()
                .iter()
                .map(|i| i.len as usize)
                .max()
                .unwrap_or(0)
        );
    }
}

#[test]
fn nuscenes_rig_keeps_most_points_and_cells_stay_far_below_the_i32_bound() {
    let (params, cams) = nuscenes_rig();
    let g = OwnedGeometry::build(params, &cams).unwrap();
    let c = g.counts;
    assert_eq!(c.frustum_points, 6 * 32 * 88 * 118);
    assert!(c.kept > c.frustum_points / 2, "{c:?}");
    assert!(c.max_interval < MAX_I32_INTERVAL / 10, "{c:?}");
    println!("nuScenes rig: {c:?}");
}

fn random_inputs(rng: &mut Rng, pixels: usize, d: usize, ch: usize) -> (Vec<f32>, Vec<f32>) {
    // A peaked softmax per pixel, as a depth head produces.
    let mut depth = Vec::with_capacity(pixels * d);
    for _ in 0..pixels {
        let logits: Vec<f64> = (0..d).map(|_| rng.normal() as f64 * 3.0).collect();
        let m = logits.iter().cloned().fold(f64::MIN, f64::max);
        let e: Vec<f64> = logits.iter().map(|l| (l - m).exp()).collect();
        let s: f64 = e.iter().sum();
        depth.extend(e.iter().map(|v| (v / s) as f32));
    }
    let context = (0..pixels * ch).map(|_| rng.normal()).collect();
    (depth, context)
}

#[test]
fn f32_pooling_conserves_mass() {
    let mut rng = Rng(0x3a55);
    for trial in 0..6 {
        let (params, cams) = random_rig(&mut rng, 1 + trial, Binning::Floor);
        let ch = 1 + trial * 3;
        let frustum = Frustum::new(params, cams.len()).unwrap();
        let shape = frustum.shape();
        let (depth, context) = random_inputs(&mut rng, shape.pixels, shape.depth_bins, ch);
        let bev = lss::bev_pool(&params, &cams, &depth, &context, ch).unwrap();
        let points = lss::frustum_points(&params, &cams).unwrap();
        for c in 0..ch {
            let mut want = 0.0f64;
            let mut abs = 0.0f64;
            for (i, &p) in points.iter().enumerate() {
                if lss::cell(&params, p).is_some() {
                    let v = depth[i] as f64 * context[i / shape.depth_bins * ch + c] as f64;
                    want += v;
                    abs += v.abs();
                }
            }
            let got: f64 = bev.iter().skip(c).step_by(ch).map(|&v| v as f64).sum();
            assert!(
                (got - want).abs() <= 1e-6 * abs.max(1.0),
                "trial {trial} channel {c}: {got} vs {want}"
            );
        }
    }
}

struct Quantized {
    depth: Vec<u8>,
    context: Vec<i8>,
    params: VoxelPoolParams,
    depth_f: Vec<f32>,
    context_f: Vec<f32>,
}

fn quantize(depth: &[f32], context: &[f32], ch: usize, zc: i32, out: QuantParams) -> Quantized {
    let sd = 1.0 / 256.0;
    let dq: Vec<u8> = depth
        .iter()
        .map(|&p| (p / sd).round().clamp(0.0, 255.0) as u8)
        .collect();
    let max = context.iter().fold(0.0f32, |a, v| a.max(v.abs()));
    let sc = max / 100.0;
    let cq: Vec<i8> = context
        .iter()
        .map(|&x| ((x / sc).round() as i32 + zc).clamp(-128, 127) as i8)
        .collect();
    Quantized {
        depth_f: dq.iter().map(|&q| q as f32 * sd).collect(),
        context_f: cq.iter().map(|&q| (q as i32 - zc) as f32 * sc).collect(),
        depth: dq,
        context: cq,
        params: VoxelPoolParams {
            channels: ch,
            depth: DepthQuant {
                scale: sd,
                zero_point: 0,
            },
            context: QuantParams {
                scale: sc,
                zero_point: zc,
            },
            output: out,
        },
    }
}

#[test]
fn int8_pooling_is_within_one_lsb_of_f32_on_dequantized_inputs() {
    let mut rng = Rng(0x1b8);
    let mut worst = 0.0f64;
    let mut sum = 0.0f64;
    let mut n = 0usize;
    for trial in 0..6 {
        let (params, cams) = random_rig(&mut rng, 1 + trial, Binning::Floor);
        let ch = [1, 7, 8, 17, 32, 80][trial];
        let zc = [-128, -3, 0, 5, 127, 0][trial];
        let g = OwnedGeometry::build(params, &cams).unwrap();
        let shape = g.frustum.shape();
        let (depth, context) = random_inputs(&mut rng, shape.pixels, shape.depth_bins, ch);
        // Calibrate the output on the f32 result of the dequantized inputs.
        let probe = quantize(&depth, &context, ch, zc, QuantParams::new(1.0, 0).unwrap());
        let bev = lss::bev_pool(&params, &cams, &probe.depth_f, &probe.context_f, ch).unwrap();
        let (lo, hi) = bev
            .iter()
            .fold((0.0f32, 0.0f32), |(a, b), &v| (a.min(v), b.max(v)));
        let (so, zo) = xalign_cli::int8::int8_params(lo, hi);
        let q = quantize(&depth, &context, ch, zc, QuantParams::new(so, zo).unwrap());
        let got = pool_i8(&g, q.params, &q.depth, &q.context).unwrap();
        for (&o, &r) in got.iter().zip(&bev) {
            let want = (r as f64 / so as f64 + zo as f64).clamp(-128.0, 127.0);
            let e = (o as f64 - want).abs();
            worst = worst.max(e);
            sum += e;
            n += 1;
        }
    }
    println!(
        "int8 vs f32: max {worst:.3} LSB, mean {:.4} LSB",
        sum / n as f64
    );
    assert!(worst <= 1.0, "max error {worst} LSB");
}

/// A synthetic table: `pixels·d` entries scattered over `cells` with a few long intervals.
fn synthetic_table(
    rng: &mut Rng,
    shape: TableShape,
    points: usize,
    hot: usize,
) -> (Vec<u32>, Vec<Interval>) {
    let bits = shape.depth_bits();
    let mut pairs: Vec<(u32, u32)> = (0..points)
        .map(|i| {
            let pixel = (rng.uniform() * shape.pixels as f64) as u32 % shape.pixels as u32;
            let d = (rng.uniform() * shape.depth_bins as f64) as u32 % shape.depth_bins as u32;
            let cell = if i < hot {
                0
            } else {
                (rng.uniform() * shape.cells as f64) as u32 % shape.cells as u32
            };
            (cell, pixel << bits | d)
        })
        .collect();
    pairs.sort_by_key(|p| p.0);
    let entries = pairs.iter().map(|p| p.1).collect();
    let mut intervals: Vec<Interval> = Vec::new();
    for (i, &(cell, _)) in pairs.iter().enumerate() {
        match intervals.last_mut() {
            Some(iv) if iv.cell == cell => iv.len += 1,
            _ => intervals.push(Interval {
                start: i as u32,
                len: 1,
                cell,
            }),
        }
    }
    (entries, intervals)
}

#[test]
fn fast_path_equals_reference_bit_for_bit() {
    let mut rng = Rng(0x51d);
    let cases = [
        // (channels, zd, zc, zo, points, hot)
        (1, 0, 0, 0, 3000, 0),
        (7, 255, -128, 127, 3000, 40),
        (8, 0, 127, -128, 5000, 0),
        (15, 17, -1, 3, 4000, 0),
        (16, 0, 0, -7, 4000, 0),
        (33, 128, 64, 0, 4000, 700),
        (80, 0, -5, -100, 6000, 0),
        // AVX-512 builds sum 32 then 16 channels per step, then 8, then one: every mix.
        (57, 255, -128, 127, 5000, 901),
        (48, 3, 100, -3, 5000, 0),
        // Beyond the i32 bound: the long-interval path, with the saturation in play.
        (
            9,
            0,
            -128,
            0,
            MAX_I32_INTERVAL + 500,
            MAX_I32_INTERVAL + 100,
        ),
    ];
    for (k, &(ch, zd, zc, zo, points, hot)) in cases.iter().enumerate() {
        let shape = TableShape {
            pixels: 97,
            depth_bins: 41,
            cells: 300,
        };
        let (entries, intervals) = synthetic_table(&mut rng, shape, points, hot);
        let table = GeometryTable::new(&entries, &intervals, shape).unwrap();
        let extreme = k % 2 == 1;
        let depth: Vec<u8> = (0..shape.pixels * shape.depth_bins)
            .map(|i| match (extreme, i % 5) {
                (true, 0) => 255,
                (true, 1) => 0,
                _ => (rng.uniform() * 256.0) as u8,
            })
            .collect();
        let context: Vec<i8> = (0..shape.pixels * ch)
            .map(|i| match (extreme, i % 3) {
                (true, 0) => -128,
                (true, 1) => 127,
                _ => (rng.uniform() * 256.0 - 128.0) as i8,
            })
            .collect();
        let params = VoxelPoolParams {
            channels: ch,
            depth: DepthQuant {
                scale: 1.0 / 256.0,
                zero_point: zd,
            },
            context: QuantParams::new(0.05, zc).unwrap(),
            output: QuantParams::new(0.02 + 0.3 * k as f32, zo).unwrap(),
        };
        let plan = VoxelPoolPlan::new(params, &table).unwrap();
        let mut want = vec![0i8; plan.output_len()];
        let mut got = vec![1i8; plan.output_len()];
        let mut scratch = vec![0u8; plan.scratch_bytes];
        reference::eval(&plan, &table, &depth, &context, &mut want).unwrap();
        simd::eval(&plan, &table, &depth, &context, &mut got, &mut scratch).unwrap();
        assert_eq!(got, want, "case {k}");
        // Empty cells hold the output zero point.
        let occupied: std::collections::HashSet<u32> = intervals.iter().map(|i| i.cell).collect();
        for cell in (0..shape.cells as u32).filter(|c| !occupied.contains(c)) {
            let row = &got[cell as usize * ch..(cell as usize + 1) * ch];
            assert!(row.iter().all(|&v| v as i32 == zo), "case {k} cell {cell}");
        }
        if hot > MAX_I32_INTERVAL {
            let hot_row = &want[..ch];
            assert!(
                hot_row.iter().any(|&v| v == 127 || v == -128),
                "{hot_row:?}"
            );
        }
        let mut dispatch = vec![0i8; plan.output_len()];
        voxel_pool::eval(&plan, &table, &depth, &context, &mut dispatch, &mut scratch).unwrap();
        assert_eq!(dispatch, want);
    }
}

#[test]
fn calibration_errors_name_the_camera_and_the_matrix() {
    let (params, mut cams) = nuscenes_rig();
    let frustum = Frustum::new(params, cams.len()).unwrap();
    let mut counts = vec![0u32; frustum.shape().cells];
    cams[2].intrinsics = [[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]];
    let e = frustum.count(&cams, &mut counts).unwrap_err();
    assert_eq!(
        e,
        Error::SingularCalibration {
            camera: 2,
            matrix: CalibMatrix::Intrinsics
        }
    );
    assert!(e.to_string().contains("camera 2") && e.to_string().contains("intrinsics"));
    let (_, mut cams) = nuscenes_rig();
    cams[4].post_rotation[1][1] = 0.0;
    cams[4].post_rotation[1][0] = 0.0;
    assert_eq!(
        frustum.count(&cams, &mut counts),
        Err(Error::SingularCalibration {
            camera: 4,
            matrix: CalibMatrix::PostRotation
        })
    );
    let (_, mut cams) = nuscenes_rig();
    cams[5].camera_to_lidar_translation[2] = f64::NAN;
    assert_eq!(
        frustum.count(&cams, &mut counts),
        Err(Error::NonFiniteCalibration {
            camera: 5,
            matrix: CalibMatrix::CameraToLidarTranslation
        })
    );
    cams[5].camera_to_lidar_translation[2] = 0.0;
    cams[0].camera_to_lidar_rotation[0][0] = f64::INFINITY;
    assert_eq!(
        frustum.count(&cams, &mut counts),
        Err(Error::NonFiniteCalibration {
            camera: 0,
            matrix: CalibMatrix::CameraToLidarRotation
        })
    );
    // The host reference refuses the same calibrations.
    assert!(lss::frustum_points(&params, &cams).is_err());
    // Wrong camera count.
    assert_eq!(
        frustum.count(&cams[..3], &mut counts),
        Err(Error::ShapeMismatch)
    );
}

#[test]
fn grid_and_buffer_errors_are_typed_and_write_nothing() {
    let (params, cams) = nuscenes_rig();
    for (axis, p) in [
        (GridAxis::X, {
            let mut p = params;
            p.grid.x.step = 0.0;
            p
        }),
        (GridAxis::Y, {
            let mut p = params;
            p.grid.y.max = f64::NAN;
            p
        }),
        (GridAxis::Z, {
            let mut p = params;
            p.grid.z.max = p.grid.z.min;
            p
        }),
        (GridAxis::Depth, {
            let mut p = params;
            p.depth.step = -0.5;
            p
        }),
    ] {
        assert_eq!(
            Frustum::new(p, cams.len()).unwrap_err(),
            Error::InvalidGridAxis(axis)
        );
    }
    let frustum = Frustum::new(params, cams.len()).unwrap();
    let cells = frustum.shape().cells;
    let mut counts = vec![0u32; cells];
    let need = frustum.count(&cams, &mut counts).unwrap();
    let mut entries = vec![7u32; need.kept - 1];
    let mut intervals = vec![Interval::default(); need.occupied_cells];
    let e = frustum
        .build(&cams, &mut counts, &mut entries, &mut intervals)
        .unwrap_err();
    assert_eq!(
        e,
        Error::TableTooSmall {
            needed: need.kept,
            actual: need.kept - 1
        }
    );
    assert!(entries.iter().all(|&v| v == 7));
    assert!(intervals.iter().all(|&v| v == Interval::default()));
    let mut entries = vec![7u32; need.kept];
    let mut few = vec![Interval::default(); need.occupied_cells - 1];
    assert!(matches!(
        frustum.build(&cams, &mut counts, &mut entries, &mut few),
        Err(Error::TableTooSmall { .. })
    ));
    assert!(entries.iter().all(|&v| v == 7));
    let mut short_counts = vec![0u32; cells - 1];
    assert!(matches!(
        frustum.count(&cams, &mut short_counts),
        Err(Error::TableTooSmall { .. })
    ));
}

#[test]
fn corrupt_tables_are_rejected() {
    let shape = TableShape {
        pixels: 10,
        depth_bins: 5,
        cells: 8,
    };
    let e = |p: u32, d: u32| p << 3 | d;
    let entries = vec![e(0, 0), e(9, 4), e(3, 2)];
    let ok = vec![
        Interval {
            start: 0,
            len: 2,
            cell: 1,
        },
        Interval {
            start: 2,
            len: 1,
            cell: 7,
        },
    ];
    assert!(GeometryTable::new(&entries, &ok, shape).is_ok());
    let bad_entry = vec![e(10, 0), e(9, 4), e(3, 2)];
    assert_eq!(
        GeometryTable::new(&bad_entry, &ok, shape).unwrap_err(),
        Error::CorruptGeometryTable { index: 0 }
    );
    let bad_depth = vec![e(0, 0), e(9, 5), e(3, 2)];
    assert_eq!(
        GeometryTable::new(&bad_depth, &ok, shape).unwrap_err(),
        Error::CorruptGeometryTable { index: 1 }
    );
    let mutate = |f: &dyn Fn(&mut Vec<Interval>)| {
        let mut v = ok.clone();
        f(&mut v);
        GeometryTable::new(&entries, &v, shape).map(|_| ())
    };
    assert!(mutate(&|v| v[1].cell = 8).is_err()); // cell out of range
    assert!(mutate(&|v| v[1].cell = 1).is_err()); // not ascending
    assert!(mutate(&|v| v[0].len = 0).is_err()); // empty
    assert!(mutate(&|v| v[1].start = 1).is_err()); // overlap
    assert!(mutate(&|v| v[1].len = 5).is_err()); // past the end
    assert!(mutate(&|v| {
        v.pop();
    })
    .is_err()); // entries left over
    assert!(mutate(&|v| v[0].start = u32::MAX).is_err());
}

#[test]
fn plan_and_eval_errors() {
    let shape = TableShape {
        pixels: 97,
        depth_bins: 41,
        cells: 300,
    };
    let mut rng = Rng(9);
    let (entries, intervals) = synthetic_table(&mut rng, shape, 40_000, 34_000);
    let table = GeometryTable::new(&entries, &intervals, shape).unwrap();
    let mut params = VoxelPoolParams {
        channels: 4,
        depth: DepthQuant {
            scale: 1.0 / 256.0,
            zero_point: 0,
        },
        context: QuantParams::new(0.05, 0).unwrap(),
        output: QuantParams::new(0.5, 0).unwrap(),
    };
    assert!(VoxelPoolPlan::new(params, &table).is_ok());
    // An output scale so coarse that an i32-saturated sum would not already be clamped.
    params.output.scale = 1e6;
    assert_eq!(
        VoxelPoolPlan::new(params, &table).unwrap_err(),
        Error::AccumulationTooDeep
    );
    params.output.scale = 0.5;
    params.depth.zero_point = 256;
    assert_eq!(
        VoxelPoolPlan::new(params, &table).unwrap_err(),
        Error::InvalidZeroPoint
    );
    params.depth.zero_point = 0;
    params.channels = 0;
    assert_eq!(
        VoxelPoolPlan::new(params, &table).unwrap_err(),
        Error::ZeroDimension
    );
    params.channels = 4;
    let plan = VoxelPoolPlan::new(params, &table).unwrap();
    let depth = vec![0u8; shape.pixels * shape.depth_bins];
    let context = vec![0i8; shape.pixels * 4];
    let mut out = vec![0i8; plan.output_len()];
    let mut scratch = vec![0u8; plan.scratch_bytes];
    assert!(matches!(
        voxel_pool::eval(&plan, &table, &depth[1..], &context, &mut out, &mut scratch),
        Err(Error::BufferLength { .. })
    ));
    assert!(matches!(
        voxel_pool::eval(&plan, &table, &depth, &context, &mut out[1..], &mut scratch),
        Err(Error::BufferLength { .. })
    ));
    assert!(matches!(
        simd::eval(&plan, &table, &depth, &context, &mut out, &mut scratch[..8]),
        Err(Error::ScratchTooSmall { .. })
    ));
    // A table of another shape is refused.
    let other = TableShape {
        cells: 301,
        ..shape
    };
    let t2 = GeometryTable::new(&entries, &intervals, other).unwrap();
    assert_eq!(
        voxel_pool::eval(&plan, &t2, &depth, &context, &mut out, &mut scratch),
        Err(Error::ShapeMismatch)
    );
}
