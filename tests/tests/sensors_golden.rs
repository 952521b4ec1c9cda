//! The sensor front ends against PyTorch re-implementations of the peers' code
//! (tests/golden/sensors/generate.py): BEVFusion's get_geometry + bev_pool, and mmdet3d's
//! hard voxelization + PillarFeatureNet + PointPillarsScatter, both in float64.
//!
//! LSS: the core's cell of every frustum point equals BEVFusion's exactly; the host f32 pooling
//! is within 1e-5 of the peak; the int8 pooling within 1 output LSB of the golden BEV computed on
//! the same (quantized) inputs. Pillars: the statistics equal mmdet3d's rules exactly, the host
//! f32 canvas is within 1e-5 of the peak, the int8 canvas within 3 LSB.

use serde_json::Value;
use std::path::PathBuf;
use xalign_cli::int8::bev_pool::{pool_i8, OwnedGeometry};
use xalign_cli::int8::pillars::{pillars_i8, OwnedPillarNet};
use xalign_cli::onnx::load;
use xalign_cli::reference::lss;
use xalign_cli::reference::pillars::{pillars_f32, PillarNetF32};
use xalign_core::kernels::pillars::{PaddedPoints, PillarAxis, PillarParams};
use xalign_core::kernels::voxel_pool::geometry::{
    Axis, BevGrid, Binning, Camera, DepthBins, Frustum, FrustumParams, PointCell,
};
use xalign_core::kernels::voxel_pool::{DepthQuant, VoxelPoolParams};
use xalign_core::tensor::QuantParams;

fn dir(case: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("golden/sensors")
        .join(case)
}

fn tensor(case: &str, name: &str) -> Vec<f64> {
    let b = std::fs::read(dir(case).join(format!("{name}.pb"))).unwrap();
    load::tensor_from_bytes(&b).unwrap().1.data.to_f64()
}

fn json(case: &str) -> Value {
    serde_json::from_slice(&std::fs::read(dir(case).join("case.json")).unwrap()).unwrap()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}
fn vec3(v: &Value) -> [f64; 3] {
    std::array::from_fn(|i| f(&v[i]))
}
fn mat3(v: &Value) -> [[f64; 3]; 3] {
    std::array::from_fn(|i| vec3(&v[i]))
}
fn axis(v: &Value) -> Axis {
    Axis {
        min: f(&v[0]),
        max: f(&v[1]),
        step: f(&v[2]),
    }
}

fn lss_setup(j: &Value) -> (FrustumParams, Vec<Camera>, usize) {
    let params = FrustumParams {
        image_h: j["image"][0].as_u64().unwrap() as usize,
        image_w: j["image"][1].as_u64().unwrap() as usize,
        feature_h: j["feature"][0].as_u64().unwrap() as usize,
        feature_w: j["feature"][1].as_u64().unwrap() as usize,
        depth: DepthBins {
            start: f(&j["dbound"][0]),
            stop: f(&j["dbound"][1]),
            step: f(&j["dbound"][2]),
        },
        grid: BevGrid {
            x: axis(&j["xbound"]),
            y: axis(&j["ybound"]),
            z: axis(&j["zbound"]),
        },
        binning: match j["binning"].as_str().unwrap() {
            "truncate" => Binning::TruncateTowardZero,
            _ => Binning::Floor,
        },
    };
    let cams = j["cameras"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| Camera {
            intrinsics: mat3(&c["intrinsics"]),
            camera_to_lidar_rotation: mat3(&c["camera_to_lidar_rotation"]),
            camera_to_lidar_translation: vec3(&c["camera_to_lidar_translation"]),
            post_rotation: mat3(&c["post_rotation"]),
            post_translation: vec3(&c["post_translation"]),
        })
        .collect();
    (params, cams, j["channels"].as_u64().unwrap() as usize)
}

const LSS: [&str; 3] = ["lss_nuscenes_small", "lss_two_z_truncate", "lss_one_column"];

#[test]
fn lss_cells_equal_bevfusion() {
    for case in LSS {
        let (params, cams, _) = lss_setup(&json(case));
        let want = tensor(case, "cells");
        let frustum = Frustum::new(params, cams.len()).unwrap();
        let mut got = Vec::new();
        frustum
            .walk(&cams, |_, c| {
                got.push(match c {
                    PointCell::Cell(c) => c as f64,
                    _ => -1.0,
                })
            })
            .unwrap();
        assert_eq!(got.len(), want.len(), "{case}");
        let bad = got.iter().zip(&want).filter(|(a, b)| a != b).count();
        assert_eq!(bad, 0, "{case}: {bad} frustum points in another cell");
    }
}

fn peak_error(got: &[f32], want: &[f64]) -> f64 {
    let peak = want.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    let err = got
        .iter()
        .zip(want)
        .fold(0.0f64, |a, (&g, &w)| a.max((g as f64 - w).abs()));
    err / peak
}

#[test]
fn lss_pooling_equals_bevfusion_f32_and_int8() {
    for case in LSS {
        let (params, cams, ch) = lss_setup(&json(case));
        let depth: Vec<f32> = tensor(case, "depth").iter().map(|&v| v as f32).collect();
        let context: Vec<f32> = tensor(case, "context").iter().map(|&v| v as f32).collect();
        let want = tensor(case, "bev");
        let got = lss::bev_pool(&params, &cams, &depth, &context, ch).unwrap();
        let e = peak_error(&got, &want);
        assert!(e <= 1e-5, "{case}: f32 error / peak {e:e}");

        // int8: quantize the inputs, run the golden formula on the dequantized values (the
        // host reference, just shown equal to the golden), compare in output LSB.
        let sd = 1.0f32 / 256.0;
        let dq: Vec<u8> = depth
            .iter()
            .map(|&p| (p / sd).round().min(255.0) as u8)
            .collect();
        let max = context.iter().fold(0.0f32, |a, v| a.max(v.abs()));
        let sc = max / 127.0;
        let cq: Vec<i8> = context.iter().map(|&x| (x / sc).round() as i8).collect();
        let df: Vec<f32> = dq.iter().map(|&q| q as f32 * sd).collect();
        let cf: Vec<f32> = cq.iter().map(|&q| q as f32 * sc).collect();
        let r = lss::bev_pool(&params, &cams, &df, &cf, ch).unwrap();
        let (lo, hi) = r
            .iter()
            .fold((0.0f32, 0.0f32), |(a, b), &v| (a.min(v), b.max(v)));
        let (so, zo) = xalign_cli::int8::int8_params(lo, hi);
        let g = OwnedGeometry::build(params, &cams).unwrap();
        let qp = VoxelPoolParams {
            channels: ch,
            depth: DepthQuant {
                scale: sd,
                zero_point: 0,
            },
            context: QuantParams::new(sc, 0).unwrap(),
            output: QuantParams::new(so, zo).unwrap(),
        };
        let out = pool_i8(&g, qp, &dq, &cq).unwrap();
        let worst = out.iter().zip(&r).fold(0.0f64, |a, (&q, &v)| {
            let w = (v as f64 / so as f64 + zo as f64).clamp(-128.0, 127.0);
            a.max((q as f64 - w).abs())
        });
        assert!(worst <= 1.0, "{case}: int8 max error {worst} LSB");
    }
}

#[test]
fn pillars_equal_mmdet3d() {
    for case in ["pillars_nuscenes", "pillars_tight_capacity"] {
        let j = json(case);
        let fv = |k: &str| -> Vec<f64> {
            j[k].as_array()
                .unwrap()
                .iter()
                .flat_map(|v| match v.as_array() {
                    Some(row) => row.iter().map(f).collect::<Vec<_>>(),
                    None => vec![f(v)],
                })
                .collect()
        };
        let pax = |k: &str| PillarAxis {
            min: f(&j[k][0]) as f32,
            max: f(&j[k][1]) as f32,
            step: f(&j[k][2]) as f32,
        };
        let p = PillarParams {
            x: pax("x"),
            y: pax("y"),
            z_min: f(&j["z"][0]) as f32,
            z_max: f(&j["z"][1]) as f32,
            intensity_max: f(&j["intensity_max"]) as f32,
            max_pillars: j["max_pillars"].as_u64().unwrap() as usize,
            max_points: j["max_points"].as_u64().unwrap() as usize,
            padding: PaddedPoints::ZeroFeatures,
        };
        let net = PillarNetF32::from_linear_bn(
            &fv("linear_weight"),
            &fv("bn_weight"),
            &fv("bn_bias"),
            &fv("bn_mean"),
            &fv("bn_var"),
            f(&j["bn_eps"]),
        );
        let sweep = std::fs::read(dir(case).join("sweep.pcd.bin")).unwrap();
        let want = tensor(case, "canvas");
        let (canvas, stats) = pillars_f32(&p, &net, &sweep);
        let s = &j["stats"];
        let n = |k: &str| s[k].as_u64().unwrap() as usize;
        assert_eq!(
            (
                stats.points,
                stats.non_finite,
                stats.out_of_range,
                stats.pillar_overflow,
                stats.point_overflow,
                stats.kept,
                stats.pillars
            ),
            (
                n("points"),
                n("non_finite"),
                n("out_of_range"),
                n("pillar_overflow"),
                n("point_overflow"),
                n("kept"),
                n("pillars")
            ),
            "{case}"
        );
        let e = peak_error(&canvas, &want);
        assert!(e <= 1e-5, "{case}: f32 error / peak {e:e}");
        let hi = want.iter().fold(0.0f64, |a, &v| a.max(v)) as f32;
        let (so, zo) = (hi / 255.0, -128);
        let qnet = OwnedPillarNet::quantize(&p, &net, so, zo).unwrap();
        let (q, qstats) = pillars_i8(p, &qnet, &sweep).unwrap();
        assert_eq!(qstats, stats);
        let worst = q.iter().zip(&want).fold(0.0f64, |a, (&q, &v)| {
            let w = (v / so as f64 + zo as f64).clamp(-128.0, 127.0);
            a.max((q as f64 - w).abs())
        });
        println!("{case}: int8 canvas max error {worst:.3} LSB");
        assert!(worst <= 3.0, "{case}: int8 max error {worst} LSB");
    }
}
