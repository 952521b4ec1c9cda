//! The specification: per cell and channel, the exact i64 sum over the cell's interval, saturated
//! and requantized once. Plain loops, no scratch.

use super::VoxelPoolPlan;
use crate::error::Result;
use crate::kernels::voxel_pool::geometry::GeometryTable;

/// Reference voxel pooling.
pub fn eval(
    plan: &VoxelPoolPlan,
    table: &GeometryTable<'_>,
    depth: &[u8],
    context: &[i8],
    output: &mut [i8],
) -> Result<()> {
    plan.check_io(table, depth, context, output)?;
    let ch = plan.params.channels;
    let d_bins = plan.shape.depth_bins;
    let zd = plan.params.depth.zero_point as i64;
    let zc = plan.params.context.zero_point as i64;
    output.fill(plan.params.output.zero_point as i8);
    let entries = table.entries();
    for iv in table.intervals() {
        let points = &entries[iv.start as usize..(iv.start + iv.len) as usize];
        for c in 0..ch {
            let mut acc = 0i64;
            for &e in points {
                let (pixel, d) = plan.shape.decode(e);
                let p = depth[pixel * d_bins + d] as i64 - zd;
                let x = context[pixel * ch + c] as i64 - zc;
                acc += p * x;
            }
            output[iv.cell as usize * ch + c] = plan.requantize(acc);
        }
    }
    Ok(())
}
