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
        op: Op::VoxelPool,
        inputs: vec![depth, context, entries, intervals],
        output: y,
        params: vec![],
        scratch,
    });
    Ok(y)
}
