//! Sensor front-end nodes for a `.xam` model built on the host (the manifest compiler's
//! pieces): LSS voxel pooling over a calibration's interval table, stored as constants.

use super::builder::{ModelSpec, NodeSpec, QuantSpec, TensorSpec};
use crate::int8::bev_pool::OwnedGeometry;
use xalign_core::model::{DType, Op};

/// Adds a voxel-pooling node reading arena tensors `depth` (u8 `[cams, fH, fW, D]`) and
/// `context` (int8 `[cams, fH, fW, C]`) into a new int8 BEV `[1, nx, ny, nz·C]` named `name`
/// with quantization `(scale, zero point)`; returns the output's id. An empty table (no frustum
/// point in the grid) is an error.
pub fn add_voxel_pool(
    spec: &mut ModelSpec,
    geometry: &OwnedGeometry,
    depth: usize,
    context: usize,
    name: &str,
    output: (f32, i32),
) -> Result<usize, String> {
    if geometry.entries.is_empty() {
        return Err(format!("{name}: no frustum point lands in the BEV grid"));
    }
    let [nx, ny, nz] = geometry.frustum.dims();
    let c = *spec.tensors[context].dims.last().unwrap_or(&1);
    let entries = spec.add(TensorSpec {
        name: format!("{name}/entries"),
        dtype: DType::I32,
        dims: vec![geometry.entries.len()],
        quant: QuantSpec::None,
        data: Some(
            geometry
                .entries
                .iter()
                .flat_map(|e| e.to_le_bytes())
                .collect(),
        ),
    });
    let intervals = spec.add(TensorSpec {
        name: format!("{name}/intervals"),
        dtype: DType::I32,
        dims: vec![geometry.intervals.len(), 3],
        quant: QuantSpec::None,
        data: Some(bytemuck::cast_slice(&geometry.intervals).to_vec()),
    });
    let y = spec.add(TensorSpec {
        name: name.to_string(),
        dtype: DType::I8,
        dims: vec![1, nx, ny, nz * c],
        quant: QuantSpec::PerTensor(output.0, output.1),
        data: None,
    });
    let table = geometry.table();
    let params = xalign_core::kernels::voxel_pool::VoxelPoolParams {
        channels: c,
        depth: xalign_core::kernels::voxel_pool::DepthQuant {
            scale: 1.0 / 256.0,
            zero_point: 0,
        },
        context: xalign_core::tensor::QuantParams {
            scale: 1.0,
            zero_point: 0,
        },
        output: xalign_core::tensor::QuantParams {
            scale: 1.0,
            zero_point: 0,
        },
    };
    let scratch = xalign_core::kernels::voxel_pool::VoxelPoolPlan::new(params, &table)
        .map(|p| p.scratch_bytes)
        .unwrap_or(0);
    spec.nodes.push(NodeSpec {
        second_output: None,
        op: Op::VoxelPool,
        inputs: vec![depth, context, entries, intervals],
        output: y,
        params: vec![],
        scratch,
    });
    Ok(y)
}

/// The tensors of a pillar node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PillarIo {
    /// Graph input: the sweep's bytes (u8 `[capacity·20]`).
    pub points: usize,
    /// Graph input: how many of those bytes hold the sweep (i32 `[1]`).
    pub used_bytes: usize,
    /// The canvas (int8 `[1, nx, ny, C]`).
    pub canvas: usize,
    /// The statistics (i32 `[8]`: points, trailing bytes, non-finite, out of range, pillar
    /// overflow, point overflow, kept, pillars).
    pub stats: usize,
}

/// Adds a LiDAR pillar node with its two inputs (sized for `capacity` points) and two outputs.
pub fn add_pillars(
    spec: &mut ModelSpec,
    params: &xalign_core::kernels::pillars::PillarParams,
    net: &crate::int8::pillars::OwnedPillarNet,
    capacity: usize,
    name: &str,
) -> Result<PillarIo, String> {
    use xalign_core::kernels::pillars::{
        PaddedPoints, PillarPlan, DECORATED_FEATURES, POINT_BYTES,
    };
    let plan = PillarPlan::new(*params, net.net()).map_err(|e| e.to_string())?;
    let c = net.channels;
    let arena = |spec: &mut ModelSpec, n: String, dtype, dims, quant| {
        spec.add(TensorSpec {
            name: n,
            dtype,
            dims,
            quant,
            data: None,
        })
    };
    let points = arena(
        spec,
        format!("{name}/points"),
        DType::U8,
        vec![capacity * POINT_BYTES],
        QuantSpec::PerTensor(1.0, 0),
    );
    let used_bytes = arena(
        spec,
        format!("{name}/used_bytes"),
        DType::I32,
        vec![1],
        QuantSpec::None,
    );
    let i32_const = |spec: &mut ModelSpec, n: String, v: &[i32]| {
        spec.add(TensorSpec {
            name: n,
            dtype: DType::I32,
            dims: vec![v.len()],
            quant: QuantSpec::None,
            data: Some(v.iter().flat_map(|x| x.to_le_bytes()).collect()),
        })
    };
    let w = spec.add(TensorSpec {
        name: format!("{name}/weights"),
        dtype: DType::I8,
        dims: vec![c, DECORATED_FEATURES],
        quant: QuantSpec::PerChannel {
            axis: 0,
            scales: net.weight_scales.clone(),
        },
        data: Some(net.weights.iter().map(|&v| v as u8).collect()),
    });
    let b = i32_const(spec, format!("{name}/bias"), &net.bias);
    let m = i32_const(spec, format!("{name}/multipliers"), &net.multipliers);
    let s = i32_const(spec, format!("{name}/shifts"), &net.shifts);
    let canvas = arena(
        spec,
        name.to_string(),
        DType::I8,
        vec![1, plan.nx, plan.ny, c],
        QuantSpec::PerTensor(net.output_scale, net.output_zero_point),
    );
    let stats = arena(
        spec,
        format!("{name}/stats"),
        DType::I32,
        vec![8],
        QuantSpec::None,
    );
    let f = |v: f32| v.to_bits() as i32;
    let p = params;
    spec.nodes.push(NodeSpec {
        second_output: Some(stats),
        op: Op::Pillars,
        inputs: vec![points, used_bytes, w, b, m, s],
        output: canvas,
        params: vec![
            f(p.x.min),
            f(p.x.max),
            f(p.x.step),
            f(p.y.min),
            f(p.y.max),
            f(p.y.step),
            f(p.z_min),
            f(p.z_max),
            f(p.intensity_max),
            p.max_pillars as i32,
            p.max_points as i32,
            (p.padding == PaddedPoints::Ignore) as i32,
        ],
        scratch: plan.scratch_bytes,
    });
    Ok(PillarIo {
        points,
        used_bytes,
        canvas,
        stats,
    })
}
