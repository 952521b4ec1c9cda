//! Frustum geometry → BEV cell of every frustum point → interval table: BEVFusion's
//! `create_frustum` + `get_geometry` + the sort and interval reduction of `bev_pool`, computed
//! once per calibration into caller-provided buffers.
//!
//! Frustum (BEVFusion `create_frustum`): for feature pixel `(h, w)` of an `fH × fW` feature map
//! taken from an `iH × iW` image, and depth bin `d`,
//! `(x, y, z) = (w·(iW − 1)/(fW − 1), h·(iH − 1)/(fH − 1), start + d·step)` (`torch.linspace` and
//! `torch.arange`; a single row or column sits at 0).
//!
//! Geometry (BEVFusion `get_geometry`, in this order): `q = post_rots⁻¹ · (f − post_trans)`,
//! `r = (q_x·q_z, q_y·q_z, q_z)`, `p = (R · K⁻¹) · r + t` with `R`, `t` the camera→LiDAR rotation
//! and translation and `K` the 3×3 intrinsics.
//!
//! Cell (BEVFusion `bev_pool`): per axis `i = bin((p − ((min + step/2) − step/2)) / step)`, kept
//! when `0 ≤ i < n`, `n = trunc((max − min) / step)` (BEVFusion's `gen_dx_bx`). `bin` is `floor`
//! ([`Binning::Floor`], the default) or truncation toward zero ([`Binning::TruncateTowardZero`]:
//! BEVFusion's `.long()`, which also keeps points up to one step *below* `min` in cell 0 — choose
//! it to reproduce a BEVFusion checkpoint bit for bit). Cell id `(ix·ny + iy)·nz + iz`; the pooled
//! BEV is `[nx, ny, nz·C]` NHWC with channel `iz·C + c` (BEVFusion's `torch.cat(x.unbind(2), 1)`):
//! BEV rows follow x, columns follow y, as BEVFusion's camera BEV.
//!
//! Numbers: everything is computed in f64 from f64 calibration (BEVFusion uses f32 on the GPU;
//! a point within ~1e-5 m of a cell boundary can land one cell apart, see docs/quantization.md).
//! Bounds, intrinsics and augmentation matrices are validated first: a NaN or infinity is
//! [`Error::NonFiniteCalibration`], a matrix to invert with `|det| ≤ 1e-12·max|a|³` is
//! [`Error::SingularCalibration`], both naming the camera and the matrix. A frustum point whose
//! coordinates are not finite is dropped and counted.
//!
//! The table: each kept frustum point is one `u32` entry `pixel << depth_bits | d`
//! (`pixel = (camera·fH + h)·fW + w`, `depth_bits` = bits of `D − 1`), grouped by cell in
//! ascending cell order, frustum order inside a cell (a counting sort: deterministic, stable,
//! O(points + cells)); an [`Interval`] `(start, len, cell)` per occupied cell.

use crate::error::{CalibMatrix, Error, GridAxis, Result};

/// Largest cell count along one axis.
pub const MAX_AXIS_CELLS: usize = 1 << 16;
/// Largest number of cells of the whole grid (cell ids are `u32`).
pub const MAX_GRID_CELLS: usize = 1 << 28;
/// Largest number of depth bins.
pub const MAX_DEPTH_BINS: usize = 4096;

/// One axis of the BEV grid, as BEVFusion's `xbound`/`ybound`/`zbound`: `[min, max, step]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Axis {
    /// Lower bound (metres).
    pub min: f64,
    /// Upper bound.
    pub max: f64,
    /// Cell size.
    pub step: f64,
}

impl Axis {
    /// Cells along the axis: `trunc((max − min) / step)`, as BEVFusion's `gen_dx_bx`.
    pub fn cells(&self, axis: GridAxis) -> Result<usize> {
        let ok = self.min.is_finite()
            && self.max.is_finite()
            && self.step.is_finite()
            && self.step > 0.0
            && self.max > self.min;
        let n = (self.max - self.min) / self.step;
        if !ok || !(1.0..=MAX_AXIS_CELLS as f64).contains(&n) {
            return Err(Error::InvalidGridAxis(axis));
        }
        Ok(n as usize)
    }

    /// The offset BEVFusion subtracts, `bx − dx/2` with `bx = min + step/2`.
    fn origin(&self) -> f64 {
        (self.min + self.step / 2.0) - self.step / 2.0
    }
}

/// The BEV grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BevGrid {
    /// Forward axis (BEV rows).
    pub x: Axis,
    /// Left axis (BEV columns).
    pub y: Axis,
    /// Height (collapsed into channels).
    pub z: Axis,
}

impl BevGrid {
    /// `[nx, ny, nz]`.
    pub fn dims(&self) -> Result<[usize; 3]> {
        let d = [
            self.x.cells(GridAxis::X)?,
            self.y.cells(GridAxis::Y)?,
            self.z.cells(GridAxis::Z)?,
        ];
        if d[0] * d[1] > MAX_GRID_CELLS / d[2] {
            return Err(Error::SizeOverflow);
        }
        Ok(d)
    }

    /// `nx·ny·nz`.
    pub fn cells(&self) -> Result<usize> {
        let d = self.dims()?;
        Ok(d[0] * d[1] * d[2])
    }
}

/// Depth bins, as BEVFusion's `dbound = [start, stop, step]` (`torch.arange(start, stop, step)`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthBins {
    /// First bin centre (metres).
    pub start: f64,
    /// Exclusive end.
    pub stop: f64,
    /// Spacing.
    pub step: f64,
}

impl DepthBins {
    /// `D = ceil((stop − start) / step)`, as `torch.arange`.
    pub fn count(&self) -> Result<usize> {
        let ok = self.start.is_finite()
            && self.stop.is_finite()
            && self.step.is_finite()
            && self.step > 0.0
            && self.stop > self.start;
        let n = libm::ceil((self.stop - self.start) / self.step);
        if !ok || !(1.0..=MAX_DEPTH_BINS as f64).contains(&n) {
            return Err(Error::InvalidGridAxis(GridAxis::Depth));
        }
        Ok(n as usize)
    }

    /// Depth of bin `d`.
    pub fn value(&self, d: usize) -> f64 {
        self.start + d as f64 * self.step
    }
}

/// How a scaled coordinate becomes a cell index.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Binning {
    /// `floor`: cell `i` holds `[min + i·step, min + (i + 1)·step)`.
    #[default]
    Floor,
    /// Truncation toward zero, as BEVFusion's `.long()`: cell 0 also holds `(min − step, min)`.
    TruncateTowardZero,
}

/// Calibration of one camera, as BEVFusion's per-camera tensors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// 3×3 intrinsics `K` (row-major; BEVFusion's `camera_intrinsics[..., :3, :3]`).
    pub intrinsics: [[f64; 3]; 3],
    /// Camera→LiDAR rotation (row-major).
    pub camera_to_lidar_rotation: [[f64; 3]; 3],
    /// Camera→LiDAR translation.
    pub camera_to_lidar_translation: [f64; 3],
    /// Image augmentation (resize, crop, flip, rotate) 3×3 matrix (`img_aug_matrix[..., :3, :3]`).
    pub post_rotation: [[f64; 3]; 3],
    /// Image augmentation translation (`img_aug_matrix[..., :3, 3]`).
    pub post_translation: [f64; 3],
}

/// What the frustum looks like: image and feature sizes, depth bins, grid and binning rule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrustumParams {
    /// Network input image height (after augmentation), pixels.
    pub image_h: usize,
    /// Network input image width.
    pub image_w: usize,
    /// Feature map height.
    pub feature_h: usize,
    /// Feature map width.
    pub feature_w: usize,
    /// Depth bins.
    pub depth: DepthBins,
    /// BEV grid.
    pub grid: BevGrid,
    /// Cell rounding.
    pub binning: Binning,
}

/// The sizes a table is built for; [`GeometryTable::new`] checks entries against them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TableShape {
    /// `cameras·fH·fW`.
    pub pixels: usize,
    /// `D`.
    pub depth_bins: usize,
    /// `nx·ny·nz`.
    pub cells: usize,
}

impl TableShape {
    /// Bits of the depth index inside an entry.
    pub fn depth_bits(&self) -> u32 {
        if self.depth_bins <= 1 {
            0
        } else {
            usize::BITS - (self.depth_bins - 1).leading_zeros()
        }
    }

    /// Checks the sizes and that `pixel << depth_bits | d` fits a `u32`.
    pub fn check(&self) -> Result<()> {
        if self.pixels == 0 || self.depth_bins == 0 || self.cells == 0 {
            return Err(Error::ZeroDimension);
        }
        if self.depth_bins > MAX_DEPTH_BINS || self.cells > MAX_GRID_CELLS {
            return Err(Error::SizeOverflow);
        }
        let pixel_bits = 32 - self.depth_bits();
        if (self.pixels as u64) > (1u64 << pixel_bits) {
            return Err(Error::SizeOverflow);
        }
        Ok(())
    }

    /// Splits an entry into `(pixel, depth bin)`.
    #[inline]
    pub fn decode(&self, entry: u32) -> (usize, usize) {
        let bits = self.depth_bits();
        let mask = (1u32 << bits) - 1;
        ((entry >> bits) as usize, (entry & mask) as usize)
    }
}

/// The frustum points of one occupied BEV cell: `entries[start .. start + len]`. 12 bytes, no
/// padding (a model file stores the table as constant data and reads it in place).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
pub struct Interval {
    /// First entry.
    pub start: u32,
    /// Entries (≥ 1).
    pub len: u32,
    /// Cell id `(ix·ny + iy)·nz + iz`.
    pub cell: u32,
}

/// What building (or counting) a table found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct GeometryCounts {
    /// `cameras·fH·fW·D`.
    pub frustum_points: usize,
    /// Points inside the grid (the table's entries).
    pub kept: usize,
    /// Points outside the grid on some axis.
    pub outside: usize,
    /// Points whose coordinates overflowed to NaN or infinity.
    pub non_finite: usize,
    /// Cells that receive at least one point (the table's intervals).
    pub occupied_cells: usize,
    /// Points of the fullest cell.
    pub max_interval: usize,
}

/// A validated interval table: every entry decodes inside the shape, intervals are sorted by
/// cell, non-empty and partition the entries exactly.
#[derive(Debug, Clone, Copy)]
pub struct GeometryTable<'a> {
    entries: &'a [u32],
    intervals: &'a [Interval],
    shape: TableShape,
    max_interval: usize,
}

impl<'a> GeometryTable<'a> {
    /// Validates a table from elsewhere (a model file, another tool). O(entries + intervals).
    pub fn new(entries: &'a [u32], intervals: &'a [Interval], shape: TableShape) -> Result<Self> {
        shape.check()?;
        if entries.len() > u32::MAX as usize {
            return Err(Error::SizeOverflow);
        }
        for (i, &e) in entries.iter().enumerate() {
            let (p, d) = shape.decode(e);
            if p >= shape.pixels || d >= shape.depth_bins {
                return Err(Error::CorruptGeometryTable { index: i });
            }
        }
        let mut next_start = 0usize;
        let mut max_interval = 0usize;
        let mut previous_cell = None;
        for (i, iv) in intervals.iter().enumerate() {
            let bad = iv.len == 0
                || iv.start as usize != next_start
                || iv.cell as usize >= shape.cells
                || previous_cell.is_some_and(|c| iv.cell <= c);
            previous_cell = Some(iv.cell);
            if bad {
                return Err(Error::CorruptGeometryTable { index: i });
            }
            next_start += iv.len as usize;
            if next_start > entries.len() {
                return Err(Error::CorruptGeometryTable { index: i });
            }
            max_interval = max_interval.max(iv.len as usize);
        }
        if next_start != entries.len() {
            return Err(Error::CorruptGeometryTable {
                index: intervals.len(),
            });
        }
        Ok(GeometryTable {
            entries,
            intervals,
            shape,
            max_interval,
        })
    }

    /// Binds a table that [`GeometryTable::new`] already accepted (a model validated at parse
    /// and borrowed immutably since): only the longest interval is recomputed, O(intervals).
    pub(crate) fn revalidated(
        entries: &'a [u32],
        intervals: &'a [Interval],
        shape: TableShape,
    ) -> Self {
        let max_interval = intervals.iter().map(|i| i.len as usize).max().unwrap_or(0);
        GeometryTable {
            entries,
            intervals,
            shape,
            max_interval,
        }
    }

    /// Entries, grouped by cell.
    pub fn entries(&self) -> &'a [u32] {
        self.entries
    }
    /// One interval per occupied cell, ascending cell id.
    pub fn intervals(&self) -> &'a [Interval] {
        self.intervals
    }
    /// The sizes the table was built for.
    pub fn shape(&self) -> TableShape {
        self.shape
    }
    /// Points of the fullest cell.
    pub fn max_interval(&self) -> usize {
        self.max_interval
    }
}

/// A camera's transforms, inverted once.
#[derive(Debug, Clone, Copy)]
struct CameraTransform {
    post_inv: [[f64; 3]; 3],
    post_t: [f64; 3],
    combine: [[f64; 3]; 3],
    trans: [f64; 3],
}

fn all_finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn check_finite3(m: &[[f64; 3]; 3], camera: usize, matrix: CalibMatrix) -> Result<()> {
    if m.iter().all(|r| all_finite(r)) {
        Ok(())
    } else {
        Err(Error::NonFiniteCalibration { camera, matrix })
    }
}

/// Inverse by the adjugate; `None` when singular (`|det| ≤ 1e-12·max|a|³`) or not finite.
fn inverse3(m: &[[f64; 3]; 3]) -> Option<[[f64; 3]; 3]> {
    let c00 = m[1][1] * m[2][2] - m[1][2] * m[2][1];
    let c01 = m[1][2] * m[2][0] - m[1][0] * m[2][2];
    let c02 = m[1][0] * m[2][1] - m[1][1] * m[2][0];
    let det = m[0][0] * c00 + m[0][1] * c01 + m[0][2] * c02;
    let scale = m
        .iter()
        .flat_map(|r| r.iter())
        .fold(0.0f64, |a, &x| a.max(libm::fabs(x)));
    if !det.is_finite() || det == 0.0 || libm::fabs(det) <= 1e-12 * scale * scale * scale {
        return None;
    }
    let inv_det = 1.0 / det;
    let r = [
        [
            c00 * inv_det,
            (m[0][2] * m[2][1] - m[0][1] * m[2][2]) * inv_det,
            (m[0][1] * m[1][2] - m[0][2] * m[1][1]) * inv_det,
        ],
        [
            c01 * inv_det,
            (m[0][0] * m[2][2] - m[0][2] * m[2][0]) * inv_det,
            (m[0][2] * m[1][0] - m[0][0] * m[1][2]) * inv_det,
        ],
        [
            c02 * inv_det,
            (m[0][1] * m[2][0] - m[0][0] * m[2][1]) * inv_det,
            (m[0][0] * m[1][1] - m[0][1] * m[1][0]) * inv_det,
        ],
    ];
    r.iter().all(|row| all_finite(row)).then_some(r)
}

fn mat_mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut r = [[0.0; 3]; 3];
    for (i, row) in r.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    r
}

fn mat_vec(a: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [
        a[0][0] * v[0] + a[0][1] * v[1] + a[0][2] * v[2],
        a[1][0] * v[0] + a[1][1] * v[1] + a[1][2] * v[2],
        a[2][0] * v[0] + a[2][1] * v[1] + a[2][2] * v[2],
    ]
}

impl CameraTransform {
    fn new(cam: &Camera, camera: usize) -> Result<Self> {
        check_finite3(&cam.intrinsics, camera, CalibMatrix::Intrinsics)?;
        check_finite3(
            &cam.camera_to_lidar_rotation,
            camera,
            CalibMatrix::CameraToLidarRotation,
        )?;
        check_finite3(&cam.post_rotation, camera, CalibMatrix::PostRotation)?;
        if !all_finite(&cam.camera_to_lidar_translation) {
            return Err(Error::NonFiniteCalibration {
                camera,
                matrix: CalibMatrix::CameraToLidarTranslation,
            });
        }
        if !all_finite(&cam.post_translation) {
            return Err(Error::NonFiniteCalibration {
                camera,
                matrix: CalibMatrix::PostTranslation,
            });
        }
        let singular = |matrix| Error::SingularCalibration { camera, matrix };
        let post_inv =
            inverse3(&cam.post_rotation).ok_or_else(|| singular(CalibMatrix::PostRotation))?;
        let k_inv = inverse3(&cam.intrinsics).ok_or_else(|| singular(CalibMatrix::Intrinsics))?;
        Ok(CameraTransform {
            post_inv,
            post_t: cam.post_translation,
            combine: mat_mul(&cam.camera_to_lidar_rotation, &k_inv),
            trans: cam.camera_to_lidar_translation,
        })
    }

    /// LiDAR-frame point of frustum coordinate `f = (x_img, y_img, depth)`.
    #[inline]
    fn point(&self, f: [f64; 3]) -> [f64; 3] {
        let q = mat_vec(
            &self.post_inv,
            [
                f[0] - self.post_t[0],
                f[1] - self.post_t[1],
                f[2] - self.post_t[2],
            ],
        );
        let p = mat_vec(&self.combine, [q[0] * q[2], q[1] * q[2], q[2]]);
        [
            p[0] + self.trans[0],
            p[1] + self.trans[1],
            p[2] + self.trans[2],
        ]
    }
}

/// Where one frustum point goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PointCell {
    /// Inside the grid: the cell id.
    Cell(u32),
    /// Outside the grid on some axis.
    Outside,
    /// NaN or infinite coordinates.
    NonFinite,
}

/// The validated frustum: sizes, grid and the depth values, ready to walk.
#[derive(Debug, Clone, Copy)]
pub struct Frustum {
    params: FrustumParams,
    dims: [usize; 3],
    depth_bins: usize,
    shape: TableShape,
}

impl Frustum {
    /// Validates everything but the cameras (those are checked by each walk, before it writes).
    pub fn new(params: FrustumParams, cameras: usize) -> Result<Self> {
        if params.image_h == 0
            || params.image_w == 0
            || params.feature_h == 0
            || params.feature_w == 0
            || cameras == 0
        {
            return Err(Error::ZeroDimension);
        }
        let dims = params.grid.dims()?;
        let depth_bins = params.depth.count()?;
        let pixels = cameras
            .checked_mul(params.feature_h)
            .and_then(|v| v.checked_mul(params.feature_w))
            .ok_or(Error::SizeOverflow)?;
        let shape = TableShape {
            pixels,
            depth_bins,
            cells: dims[0] * dims[1] * dims[2],
        };
        shape.check()?;
        Ok(Frustum {
            params,
            dims,
            depth_bins,
            shape,
        })
    }

    /// The table shape (`pixels`, `D`, cells).
    pub fn shape(&self) -> TableShape {
        self.shape
    }
    /// `[nx, ny, nz]`.
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }
    /// Cameras.
    pub fn cameras(&self) -> usize {
        self.shape.pixels / (self.params.feature_h * self.params.feature_w)
    }

    /// Image coordinate of feature column `w` / row `h` (`torch.linspace(0, size − 1, n)`).
    fn linspace(size: usize, n: usize, i: usize) -> f64 {
        if n == 1 {
            0.0
        } else {
            (size - 1) as f64 * i as f64 / (n - 1) as f64
        }
    }

    fn bin(&self, v: f64, axis: &Axis, n: usize) -> Option<u32> {
        let t = (v - axis.origin()) / axis.step;
        let i = match self.params.binning {
            Binning::Floor => libm::floor(t),
            Binning::TruncateTowardZero => libm::trunc(t),
        };
        (i >= 0.0 && i < n as f64).then_some(i as u32)
    }

    /// Cell of a LiDAR-frame point.
    pub fn cell_of(&self, p: [f64; 3]) -> PointCell {
        if !all_finite(&p) {
            return PointCell::NonFinite;
        }
        let g = &self.params.grid;
        let [nx, ny, nz] = self.dims;
        match (
            self.bin(p[0], &g.x, nx),
            self.bin(p[1], &g.y, ny),
            self.bin(p[2], &g.z, nz),
        ) {
            (Some(ix), Some(iy), Some(iz)) => {
                PointCell::Cell((ix * ny as u32 + iy) * nz as u32 + iz)
            }
            _ => PointCell::Outside,
        }
    }

    /// Calls `f(entry, cell)` for every frustum point, in frustum order (camera, row, column,
    /// depth). Validates every camera before the first call.
    pub fn walk(&self, cameras: &[Camera], mut f: impl FnMut(u32, PointCell)) -> Result<()> {
        if cameras.len() != self.cameras() {
            return Err(Error::ShapeMismatch);
        }
        for (i, cam) in cameras.iter().enumerate() {
            CameraTransform::new(cam, i)?;
        }
        let p = &self.params;
        let bits = self.shape.depth_bits();
        let mut pixel = 0u32;
        for (i, cam) in cameras.iter().enumerate() {
            let t = CameraTransform::new(cam, i)?;
            for h in 0..p.feature_h {
                let y = Self::linspace(p.image_h, p.feature_h, h);
                for w in 0..p.feature_w {
                    let x = Self::linspace(p.image_w, p.feature_w, w);
                    for d in 0..self.depth_bins {
                        let pt = t.point([x, y, p.depth.value(d)]);
                        f(pixel << bits | d as u32, self.cell_of(pt));
                    }
                    pixel += 1;
                }
            }
        }
        Ok(())
    }

    /// Counts without building: `cell_counts` (one `u32` per cell) is scratch.
    pub fn count(&self, cameras: &[Camera], cell_counts: &mut [u32]) -> Result<GeometryCounts> {
        if cell_counts.len() < self.shape.cells {
            return Err(Error::TableTooSmall {
                needed: self.shape.cells,
                actual: cell_counts.len(),
            });
        }
        let counts = &mut cell_counts[..self.shape.cells];
        counts.fill(0);
        let mut g = GeometryCounts {
            frustum_points: self.shape.pixels * self.depth_bins,
            ..GeometryCounts::default()
        };
        self.walk(cameras, |_, c| match c {
            PointCell::Cell(c) => counts[c as usize] += 1,
            PointCell::Outside => g.outside += 1,
            PointCell::NonFinite => g.non_finite += 1,
        })?;
        for &n in counts.iter() {
            if n > 0 {
                g.kept += n as usize;
                g.occupied_cells += 1;
                g.max_interval = g.max_interval.max(n as usize);
            }
        }
        Ok(g)
    }

    /// Builds the interval table into `entries` (≥ kept points) and `intervals` (≥ occupied
    /// cells); `cell_counts` (≥ cells) is scratch. Too-small buffers are an error before anything
    /// is written to `entries` or `intervals`.
    pub fn build<'t>(
        &self,
        cameras: &[Camera],
        cell_counts: &mut [u32],
        entries: &'t mut [u32],
        intervals: &'t mut [Interval],
    ) -> Result<(GeometryTable<'t>, GeometryCounts)> {
        let g = self.count(cameras, cell_counts)?;
        if entries.len() < g.kept {
            return Err(Error::TableTooSmall {
                needed: g.kept,
                actual: entries.len(),
            });
        }
        if intervals.len() < g.occupied_cells {
            return Err(Error::TableTooSmall {
                needed: g.occupied_cells,
                actual: intervals.len(),
            });
        }
        // Counts become each cell's next write position (exclusive prefix sums).
        let counts = &mut cell_counts[..self.shape.cells];
        let mut offset = 0u32;
        let mut k = 0;
        for (cell, n) in counts.iter_mut().enumerate() {
            if *n > 0 {
                intervals[k] = Interval {
                    start: offset,
                    len: *n,
                    cell: cell as u32,
                };
                k += 1;
            }
            let len = *n;
            *n = offset;
            offset += len;
        }
        self.walk(cameras, |e, c| {
            if let PointCell::Cell(c) = c {
                let slot = &mut counts[c as usize];
                entries[*slot as usize] = e;
                *slot += 1;
            }
        })?;
        let table = GeometryTable {
            entries: &entries[..g.kept],
            intervals: &intervals[..g.occupied_cells],
            shape: self.shape,
            max_interval: g.max_interval,
        };
        Ok((table, g))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverse_of_a_typical_intrinsics_matrix() {
        let k = [[1266.4, 0.0, 816.3], [0.0, 1266.4, 491.5], [0.0, 0.0, 1.0]];
        let inv = inverse3(&k).unwrap();
        let id = mat_mul(&k, &inv);
        for (i, row) in id.iter().enumerate() {
            for (j, &v) in row.iter().enumerate() {
                let e = if i == j { 1.0 } else { 0.0 };
                assert!((v - e).abs() < 1e-12, "{i},{j}: {v}");
            }
        }
        assert!(inverse3(&[[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]]).is_none());
        assert!(inverse3(&[[0.0; 3]; 3]).is_none());
    }

    #[test]
    fn depth_bits_and_decode() {
        let s = TableShape {
            pixels: 16896,
            depth_bins: 118,
            cells: 65536,
        };
        assert_eq!(s.depth_bits(), 7);
        assert_eq!(s.decode(5 << 7 | 117), (5, 117));
        let one = TableShape { depth_bins: 1, ..s };
        assert_eq!(one.depth_bits(), 0);
        assert_eq!(one.decode(77), (77, 0));
    }

    #[test]
    fn axis_cell_count_truncates_like_bevfusion() {
        let a = Axis {
            min: -51.2,
            max: 51.2,
            step: 0.4,
        };
        assert_eq!(a.cells(GridAxis::X), Ok(256));
        let z = Axis {
            min: -10.0,
            max: 10.0,
            step: 20.0,
        };
        assert_eq!(z.cells(GridAxis::Z), Ok(1));
        let bad = Axis { step: 0.0, ..a };
        assert_eq!(
            bad.cells(GridAxis::Y),
            Err(Error::InvalidGridAxis(GridAxis::Y))
        );
        let d = DepthBins {
            start: 1.0,
            stop: 60.0,
            step: 0.5,
        };
        assert_eq!(d.count(), Ok(118));
    }
}
