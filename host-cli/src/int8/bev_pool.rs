//! Host helpers for the core's voxel pooling: size and build the interval table in owned
//! buffers (the firmware gets the same table as constant data), plan, run.

use xalign_core::kernels::voxel_pool::geometry::{
    Camera, Frustum, FrustumParams, GeometryCounts, GeometryTable, Interval,
};
use xalign_core::kernels::voxel_pool::{self, VoxelPoolParams, VoxelPoolPlan};
use xalign_core::Error;

/// An interval table in owned buffers, sized exactly by a counting pass.
#[derive(Debug, Clone)]
pub struct OwnedGeometry {
    /// Entries (`pixel << depth_bits | d`), grouped by cell.
    pub entries: Vec<u32>,
    /// One interval per occupied cell.
    pub intervals: Vec<Interval>,
    /// What the build counted.
    pub counts: GeometryCounts,
    /// The frustum it was built from.
    pub frustum: Frustum,
}

impl OwnedGeometry {
    /// Counts, allocates exactly, builds.
    pub fn build(params: FrustumParams, cameras: &[Camera]) -> Result<Self, Error> {
        let frustum = Frustum::new(params, cameras.len())?;
        let mut cell_counts = vec![0u32; frustum.shape().cells];
        let counts = frustum.count(cameras, &mut cell_counts)?;
        let mut entries = vec![0u32; counts.kept];
        let mut intervals = vec![Interval::default(); counts.occupied_cells];
        frustum.build(cameras, &mut cell_counts, &mut entries, &mut intervals)?;
        Ok(OwnedGeometry {
            entries,
            intervals,
            counts,
            frustum,
        })
    }

    /// The validated view the kernel takes.
    pub fn table(&self) -> GeometryTable<'_> {
        // Built by the core's own builder, so validation cannot fail; validate anyway, it is
        // cheap next to building and makes a bug here an error instead of garbage.
        GeometryTable::new(&self.entries, &self.intervals, self.frustum.shape())
            .expect("a table built by Frustum::build is valid")
    }
}

/// Plans and runs the int8 pooling once (scratch allocated here).
pub fn pool_i8(
    geometry: &OwnedGeometry,
    params: VoxelPoolParams,
    depth: &[u8],
    context: &[i8],
) -> Result<Vec<i8>, Error> {
    let table = geometry.table();
    let plan = VoxelPoolPlan::new(params, &table)?;
    let mut out = vec![0i8; plan.output_len()];
    let mut scratch = vec![0u8; plan.scratch_bytes];
    voxel_pool::eval(&plan, &table, depth, context, &mut out, &mut scratch)?;
    Ok(out)
}

/// A nuScenes-like six-camera rig with BEVFusion's nuScenes view-transform settings: 1600×900
/// images resized by 0.48 and cropped to 704×256 (`post_rots = diag(0.48, 0.48, 1)`,
/// `post_trans = (−32, −176, 0)`), 32×88 features, depth bins `[1, 60, 0.5]` (118), BEV
/// `[−51.2, 51.2, 0.4]²` (256×256) and one z cell `[−10, 10, 20]`. Cameras at yaw 0°, ±55°,
/// ±110°, 180° with focal 1266 px (800 px for the back camera), 1.5 m above ground and 0.3 m
/// below the LiDAR. Synthetic but shaped like the real calibration (no dataset ships here).
pub fn nuscenes_rig() -> (FrustumParams, Vec<Camera>) {
    use xalign_core::kernels::voxel_pool::geometry::{Axis, BevGrid, Binning, DepthBins};
    let axis = Axis {
        min: -51.2,
        max: 51.2,
        step: 0.4,
    };
    let params = FrustumParams {
        image_h: 256,
        image_w: 704,
        feature_h: 32,
        feature_w: 88,
        depth: DepthBins {
            start: 1.0,
            stop: 60.0,
            step: 0.5,
        },
        grid: BevGrid {
            x: axis,
            y: axis,
            z: Axis {
                min: -10.0,
                max: 10.0,
                step: 20.0,
            },
        },
        binning: Binning::Floor,
    };
    let cams = [
        (0.0f64, 1266.4, 1.7),
        (-55.0, 1260.0, 0.5),
        (-110.0, 1259.5, -0.5),
        (180.0, 809.2, -1.0),
        (110.0, 1256.7, -0.5),
        (55.0, 1272.6, 0.5),
    ];
    let cameras = cams
        .iter()
        .map(|&(yaw_deg, focal, forward)| {
            let yaw = yaw_deg.to_radians();
            let f = [yaw.cos(), yaw.sin(), 0.0];
            let right = [yaw.sin(), -yaw.cos(), 0.0];
            let down = [0.0, 0.0, -1.0];
            Camera {
                intrinsics: [[focal, 0.0, 816.3], [0.0, focal, 491.5], [0.0, 0.0, 1.0]],
                camera_to_lidar_rotation: [
                    [right[0], down[0], f[0]],
                    [right[1], down[1], f[1]],
                    [right[2], down[2], f[2]],
                ],
                camera_to_lidar_translation: [forward * yaw.cos(), forward * yaw.sin(), -0.3],
                post_rotation: [[0.48, 0.0, 0.0], [0.0, 0.48, 0.0], [0.0, 0.0, 1.0]],
                post_translation: [-32.0, -176.0, 0.0],
            }
        })
        .collect();
    (params, cameras)
}
