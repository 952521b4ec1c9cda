//! Any f64 bit patterns as camera calibration (intrinsics, extrinsics, augmentation) through
//! the geometry: a typed error or a table, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;
use xalign_core::kernels::voxel_pool::geometry::{
    Axis, BevGrid, Binning, Camera, DepthBins, Frustum, FrustumParams, Interval,
};

fn f(d: &[u8], k: usize) -> f64 {
    let mut b = [0u8; 8];
    for (i, v) in b.iter_mut().enumerate() {
        *v = d.get(k * 8 + i).copied().unwrap_or(0);
    }
    f64::from_le_bytes(b)
}

fuzz_target!(|data: &[u8]| {
    let m = |o: usize| -> [[f64; 3]; 3] { std::array::from_fn(|i| std::array::from_fn(|j| f(data, o + i * 3 + j))) };
    let v = |o: usize| -> [f64; 3] { std::array::from_fn(|i| f(data, o + i)) };
    let cam = Camera {
        intrinsics: m(0),
        camera_to_lidar_rotation: m(9),
        camera_to_lidar_translation: v(18),
        post_rotation: m(21),
        post_translation: v(30),
    };
    let axis = Axis { min: -20.0, max: 20.0, step: 1.0 };
    let params = FrustumParams {
        image_h: 32,
        image_w: 64,
        feature_h: 4,
        feature_w: 8,
        depth: DepthBins { start: 1.0, stop: 30.0, step: f(data, 33).abs().clamp(0.5, 30.0) },
        grid: BevGrid { x: axis, y: axis, z: Axis { min: -5.0, max: 5.0, step: 10.0 } },
        binning: if data.first().is_some_and(|b| b & 1 == 1) { Binning::TruncateTowardZero } else { Binning::Floor },
    };
    let Ok(fr) = Frustum::new(params, 1) else { return };
    let mut counts = vec![0u32; fr.shape().cells];
    let mut entries = vec![0u32; fr.shape().pixels * fr.shape().depth_bins];
    let mut ivs = vec![Interval::default(); fr.shape().cells];
    if let Ok((t, c)) = fr.build(&[cam], &mut counts, &mut entries, &mut ivs) {
        assert_eq!(t.entries().len(), c.kept);
        assert_eq!(c.kept + c.outside + c.non_finite, c.frustum_points);
    }
});
