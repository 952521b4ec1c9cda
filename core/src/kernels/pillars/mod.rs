//! LiDAR sweep → bounded pillar grid → PointPillars point-feature net (int8) → BEV canvas.
//!
//! Input: the bytes of a nuScenes `LIDAR_TOP` `.pcd.bin` ([`POINT_BYTES`] = 20 per point: x, y, z,
//! intensity, ring as little-endian f32). Any byte string is accepted: a trailing partial record is
//! counted in [`PillarStats::trailing_bytes`] and ignored.
//!
//! Pillars (mmdet3d's hard voxelization with one voxel in z): point `i` is dropped and counted as
//! [`PillarStats::non_finite`] if x, y, z or intensity is NaN or infinite (ring is not used), as
//! [`PillarStats::out_of_range`] unless `ix = floor((x − x.min) / x.step)` is in `0..nx` (same
//! for y) and `z.min ≤ z < z.max`, all in f32 as mmdet3d. `nx = round((max − min) / step)`.
//! Capacity is first come, first served in file order, as mmdet3d: a point whose pillar does not
//! exist yet opens one if fewer than `max_pillars` are open, else it is dropped
//! ([`PillarStats::pillar_overflow`]); a point whose pillar already holds `max_points` points is
//! dropped ([`PillarStats::point_overflow`]). The result depends only on the bytes.
//!
//! Decoration (PointPillars, Lang et al. 2019; mmdet3d `PillarFeatureNet` with cluster and voxel
//! centre, no distance), [`DECORATED_FEATURES`] = 9 per point:
//! `x, y, z, intensity, x − x̄, y − ȳ, z − z̄, x − x_c, y − y_c`, with `x̄` the mean of the
//! pillar's kept points (f32 sum in file order / count) and `x_c = ix·step + step/2 + min` the
//! pillar centre. Each feature `f` is quantized symmetric int8 with its own scale
//! `s_f = bound_f / 127` fixed by the grid ([`feature_scales`]: `max(|min|, |max|)` for x, y, z;
//! `intensity_max` for intensity; the pillar size for `x − x̄`, `y − ȳ`; the z extent for
//! `z − z̄`; half the pillar size for `x − x_c`, `y − y_c`), rounded to nearest (ties to even,
//! exact in f32 by the `1.5·2^23` trick) and clamped to ±127. This is the only floating point of
//! the stage: the input is f32, and IEEE-754 makes it the same on every target.
//!
//! Point net (one PFN layer): `y = max over points ReLU(BN(W·f))` with BN folded into the
//! weights and bias. The per-feature scales are folded into the weights too (`W'[c, f] =
//! W[c, f]·s_f`, then quantized symmetric per output channel), so the FC input is the int8
//! feature vector with scale 1 and zero point 0, and the FC is the core fully connected kernel
//! (TFLite arithmetic) with ReLU as the output clamp. [`PaddedPoints::ZeroFeatures`] also takes
//! the max over one all-zero row when a pillar is not full, as mmdet3d does with its zero-padded
//! point tensor; [`PaddedPoints::Ignore`] takes it over the kept points only.
//!
//! Canvas: int8 `[nx, ny, C]`, rows follow x and columns y (the camera BEV's layout), empty
//! cells at the output zero point.

pub mod reference;
pub mod simd;
#[cfg(vnni512)]
#[allow(unsafe_code)]
mod vnni;

use super::fully_connected::MatMulPlan;
use super::simd_util::{chunk_at, part, part_mut, scratch_bytes_for, take_scratch};
use crate::error::{Error, GridAxis, Result};
use crate::tensor::{check_len, Requant};

/// Bytes per point of a nuScenes `.pcd.bin`.
pub const POINT_BYTES: usize = 20;
/// Decorated features per point.
pub const DECORATED_FEATURES: usize = 9;
/// Largest grid side.
pub const MAX_PILLAR_AXIS: usize = 1 << 14;
/// Largest number of points per pillar.
pub const MAX_POINTS_PER_PILLAR: usize = 1024;
/// Marks an empty grid cell in the cell → pillar map.
const NO_PILLAR: u32 = u32::MAX;

/// One horizontal axis of the pillar grid (f32, as the point coordinates).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PillarAxis {
    /// Lower bound (metres).
    pub min: f32,
    /// Upper bound.
    pub max: f32,
    /// Pillar size.
    pub step: f32,
}

impl PillarAxis {
    /// Pillars along the axis, `round((max − min) / step)` as mmdet3d's `Voxelization`.
    pub fn cells(&self, axis: GridAxis) -> Result<usize> {
        let ok = self.min.is_finite()
            && self.max.is_finite()
            && self.step.is_finite()
            && self.step > 0.0
            && self.max > self.min;
        let n = libm::round(((self.max - self.min) / self.step) as f64);
        if !ok || !(1.0..=MAX_PILLAR_AXIS as f64).contains(&n) {
            return Err(Error::InvalidGridAxis(axis));
        }
        Ok(n as usize)
    }

    /// Pillar index of `v`, if inside: `floor(q)` for `q = (v − min) / step` when it is in
    /// `0..n`. For an integer `n`, `0 ≤ floor(q) < n` exactly when `0 ≤ q < n` (NaN fails
    /// both), and there the truncating cast is the floor, so no `floorf` call is needed (it
    /// was a libm call per coordinate, two per point).
    #[inline]
    fn index(&self, v: f32, n: usize) -> Option<usize> {
        let q = (v - self.min) / self.step;
        (q >= 0.0 && q < n as f32).then_some(q as usize)
    }
}

/// How the point-feature max treats a pillar with fewer than `max_points` points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PaddedPoints {
    /// Include one all-zero feature row (mmdet3d's zero-padded points): `ReLU(bias)` enters
    /// the max.
    #[default]
    ZeroFeatures,
    /// Max over the kept points only.
    Ignore,
}

/// The pillar stage's configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PillarParams {
    /// x range and pillar size (canvas rows).
    pub x: PillarAxis,
    /// y range and pillar size (canvas columns).
    pub y: PillarAxis,
    /// Kept heights: `z_min ≤ z < z_max`.
    pub z_min: f32,
    /// Upper height bound.
    pub z_max: f32,
    /// Intensity that maps to int8 127 (nuScenes: 255); larger values saturate.
    pub intensity_max: f32,
    /// Capacity: pillars.
    pub max_pillars: usize,
    /// Capacity: points per pillar.
    pub max_points: usize,
    /// Padding rule of the max.
    pub padding: PaddedPoints,
}

/// Per-feature int8 scales `s_f` (see the module documentation), in decoration order.
pub fn feature_scales(p: &PillarParams) -> [f32; DECORATED_FEATURES] {
    let b = |lo: f32, hi: f32| libm::fabsf(lo).max(libm::fabsf(hi));
    let bounds = [
        b(p.x.min, p.x.max),
        b(p.y.min, p.y.max),
        b(p.z_min, p.z_max),
        p.intensity_max,
        p.x.step,
        p.y.step,
        p.z_max - p.z_min,
        p.x.step / 2.0,
        p.y.step / 2.0,
    ];
    bounds.map(|v| v / 127.0)
}

/// The folded point-feature net: `[C, 9]` int8 weights (per-feature scales folded in), i32
/// bias, per-channel requantization with ReLU as the clamp (`act_min = output zero point`).
#[derive(Debug, Clone, Copy)]
pub struct PillarNet<'a> {
    /// Output channels `C`.
    pub channels: usize,
    /// Weights `[C, 9]`, symmetric per output channel.
    pub weights: &'a [i8],
    /// Bias per channel, at the weight scale.
    pub bias: &'a [i32],
    /// Requantization to the canvas (`M[c] = s_w[c] / s_out`).
    pub requant: Requant<'a>,
}

/// What happened to the points of one sweep.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PillarStats {
    /// Complete 20-byte records.
    pub points: usize,
    /// Bytes after the last complete record.
    pub trailing_bytes: usize,
    /// Dropped: NaN or infinite x, y, z or intensity.
    pub non_finite: usize,
    /// Dropped: outside the grid or the height range.
    pub out_of_range: usize,
    /// Dropped: their pillar would have exceeded `max_pillars`.
    pub pillar_overflow: usize,
    /// Dropped: their pillar already held `max_points`.
    pub point_overflow: usize,
    /// Points in pillars.
    pub kept: usize,
    /// Pillars opened.
    pub pillars: usize,
}

impl PillarStats {
    /// All dropped points.
    pub fn dropped(&self) -> usize {
        self.non_finite + self.out_of_range + self.pillar_overflow + self.point_overflow
    }
}

/// A checked pillar stage.
#[derive(Debug, Clone, Copy)]
pub struct PillarPlan<'a> {
    /// Configuration.
    pub params: PillarParams,
    /// Canvas rows (x pillars).
    pub nx: usize,
    /// Canvas columns (y pillars).
    pub ny: usize,
    /// Feature scales, decoration order.
    pub scales: [f32; DECORATED_FEATURES],
    /// The point net as a fully connected plan over one pillar (`rows` set per pillar).
    pub net: MatMulPlan<'a>,
    /// Scratch bytes `eval` needs.
    pub scratch_bytes: usize,
    /// The requantization is monotone on every reachable accumulator (no left shift, no bias
    /// wrap-around), so the fast path may take the max before requantizing.
    pub max_before_requant: bool,
}

/// The nine features as five `pmaddwd` pairs (the last padded with a zero weight).
pub(crate) const WEIGHT_PAIRS: usize = DECORATED_FEATURES.div_ceil(2);

/// Largest |Σ_f w·q| of one point: 9 features × 127 × 128.
const MAX_POINT_DOT: i64 = (DECORATED_FEATURES * 127 * 128) as i64;

/// The scratch of one sweep, carved from the caller's bytes.
pub(crate) struct Work<'s> {
    /// Cell → pillar id, `nx·ny`.
    pub cell_pillar: &'s mut [u32],
    /// Pillar → cell, `max_pillars`.
    pub pillar_cell: &'s mut [u32],
    /// Points per pillar.
    pub counts: &'s mut [u32],
    /// Point record index per slot, `max_pillars·max_points`.
    pub slots: &'s mut [u32],
    /// Decorated int8 features of one pillar, `max_points·9`.
    pub features: &'s mut [i8],
    /// Point-net outputs of one pillar, `(max_points + 1)·C`.
    pub rows: &'s mut [i8],
    /// The fast path's FC scratch.
    pub fc: &'s mut [u8],
    /// The fast path's weights as feature pairs, `[5, C, 2]` i16 (see [`WEIGHT_PAIRS`]).
    pub wt: &'s mut [i16],
}

impl<'a> PillarPlan<'a> {
    /// Validates the configuration and the point net.
    pub fn new(params: PillarParams, net: PillarNet<'a>) -> Result<Self> {
        let nx = params.x.cells(GridAxis::X)?;
        let ny = params.y.cells(GridAxis::Y)?;
        let z_ok = params.z_min.is_finite() && params.z_max.is_finite();
        if !z_ok || params.z_max <= params.z_min {
            return Err(Error::InvalidGridAxis(GridAxis::Z));
        }
        if !(params.intensity_max.is_finite() && params.intensity_max > 0.0) {
            return Err(Error::InvalidScale);
        }
        if params.max_pillars == 0 || params.max_points == 0 || net.channels == 0 {
            return Err(Error::ZeroDimension);
        }
        if params.max_points > MAX_POINTS_PER_PILLAR
            || params.max_pillars > u32::MAX as usize / 2
            || params.max_pillars.checked_mul(params.max_points).is_none()
        {
            return Err(Error::SizeOverflow);
        }
        let scales = feature_scales(&params);
        if scales.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(Error::InvalidScale);
        }
        check_len(net.bias.len(), net.channels)?;
        let fc = MatMulPlan::fully_connected(
            params.max_points + 1,
            DECORATED_FEATURES,
            net.channels,
            0,
            net.weights,
            0,
            Some(net.bias),
            net.requant,
        )?;
        let c = net.channels;
        let slots = params
            .max_pillars
            .checked_mul(params.max_points)
            .ok_or(Error::SizeOverflow)?;
        let scratch_bytes = scratch_bytes_for::<u32>(nx * ny)
            + 2 * scratch_bytes_for::<u32>(params.max_pillars)
            + scratch_bytes_for::<u32>(slots)
            + params.max_points * DECORATED_FEATURES
            + (params.max_points + 1) * c
            + fc.scratch_bytes
            + scratch_bytes_for::<i16>(2 * WEIGHT_PAIRS * c);
        // Requantization `clamp(zp + MBQM(acc + bias))` is monotone in acc when nothing wraps:
        // the bias add cannot (|bias| + MAX_POINT_DOT < 2^31) and there is no wrapping left
        // shift (shift ≤ 0; single rounding saturates instead of wrapping).
        let no_wrap_bias = net
            .bias
            .iter()
            .all(|&b| (b as i64).abs() + MAX_POINT_DOT < i32::MAX as i64);
        let no_left_shift =
            cfg!(feature = "single-rounding") || net.requant.shifts.iter().all(|&s| s <= 0);
        let max_before_requant = no_wrap_bias && no_left_shift;
        Ok(PillarPlan {
            params,
            nx,
            ny,
            scales,
            net: fc,
            scratch_bytes,
            max_before_requant,
        })
    }

    /// Canvas elements `nx·ny·C`.
    pub fn canvas_len(&self) -> usize {
        self.nx * self.ny * self.net.shape.units
    }

    /// Carves the scratch.
    pub(crate) fn work<'s>(&self, scratch: &'s mut [u8]) -> Result<Work<'s>> {
        let err = Error::ScratchTooSmall {
            needed: self.scratch_bytes,
            actual: scratch.len(),
        };
        let p = &self.params;
        let c = self.net.shape.units;
        let (cell_pillar, rest) = take_scratch::<u32>(scratch, self.nx * self.ny).ok_or(err)?;
        let (pillar_cell, rest) = take_scratch::<u32>(rest, p.max_pillars).ok_or(err)?;
        let (counts, rest) = take_scratch::<u32>(rest, p.max_pillars).ok_or(err)?;
        let (slots, rest) = take_scratch::<u32>(rest, p.max_pillars * p.max_points).ok_or(err)?;
        let (features, rest) =
            take_scratch::<i8>(rest, p.max_points * DECORATED_FEATURES).ok_or(err)?;
        let (rows, rest) = take_scratch::<i8>(rest, (p.max_points + 1) * c).ok_or(err)?;
        let (wt, fc) = take_scratch::<i16>(rest, 2 * WEIGHT_PAIRS * c).ok_or(err)?;
        if fc.len() < self.net.scratch_bytes {
            return Err(err);
        }
        Ok(Work {
            cell_pillar,
            pillar_cell,
            counts,
            slots,
            features,
            rows,
            fc,
            wt,
        })
    }

    /// Assigns the sweep's points to pillars (shared by both paths: it is bookkeeping, not
    /// arithmetic). Fills `work` and returns the statistics.
    pub(crate) fn assign(&self, sweep: &[u8], work: &mut Work<'_>) -> PillarStats {
        let p = &self.params;
        let mut stats = PillarStats {
            points: sweep.len() / POINT_BYTES,
            trailing_bytes: sweep.len() % POINT_BYTES,
            ..PillarStats::default()
        };
        work.cell_pillar.fill(NO_PILLAR);
        // Every index below is in bounds by construction (`index` < nx, ny; pillars <
        // max_pillars; counts < max_points; `work` sized from the same plan). The `get`s make
        // that visible to the optimizer, so no panic path is left; none of their `else`
        // branches can run.
        let (records, _) = sweep.as_chunks::<POINT_BYTES>();
        for (i, rec) in records.iter().enumerate() {
            let [x, y, z, intensity, _ring] = read_point(rec);
            if !(x.is_finite() && y.is_finite() && z.is_finite() && intensity.is_finite()) {
                stats.non_finite += 1;
                continue;
            }
            let (ix, iy) = match (p.x.index(x, self.nx), p.y.index(y, self.ny)) {
                (Some(ix), Some(iy)) if z >= p.z_min && z < p.z_max => (ix, iy),
                _ => {
                    stats.out_of_range += 1;
                    continue;
                }
            };
            let cell = ix * self.ny + iy;
            let Some(entry) = work.cell_pillar.get_mut(cell) else {
                stats.out_of_range += 1;
                continue;
            };
            let mut pillar = *entry;
            if pillar == NO_PILLAR {
                if stats.pillars == p.max_pillars {
                    stats.pillar_overflow += 1;
                    continue;
                }
                pillar = stats.pillars as u32;
                *entry = pillar;
                if let Some(c) = work.pillar_cell.get_mut(pillar as usize) {
                    *c = cell as u32;
                }
                if let Some(n) = work.counts.get_mut(pillar as usize) {
                    *n = 0;
                }
                stats.pillars += 1;
            }
            let Some(n) = work.counts.get_mut(pillar as usize) else {
                stats.pillar_overflow += 1;
                continue;
            };
            if *n as usize >= p.max_points {
                stats.point_overflow += 1;
                continue;
            }
            if let Some(slot) = work
                .slots
                .get_mut(pillar as usize * p.max_points + *n as usize)
            {
                *slot = i as u32;
            }
            *n += 1;
            stats.kept += 1;
        }
        stats
    }

    /// Decorates and quantizes the points of `pillar` into `features`; returns the point count.
    pub(crate) fn decorate(&self, sweep: &[u8], work: &mut Work<'_>, pillar: usize) -> usize {
        let p = &self.params;
        // In bounds by `assign` (see there); `get` / `run` keep the accesses panic-free.
        let n = work.counts.get(pillar).map_or(0, |&n| n as usize);
        let slots = part(work.slots, pillar * p.max_points, n);
        let n = slots.len();
        let cell = work.pillar_cell.get(pillar).map_or(0, |&c| c as usize);
        let ny = self.ny.max(1);
        let (ix, iy) = (cell / ny, cell % ny);
        let point = |s: u32| {
            chunk_at::<POINT_BYTES, u8>(sweep, s as usize * POINT_BYTES)
                .map_or([0.0; 5], read_point)
        };
        let mut sum = [0.0f32; 3];
        for &s in slots {
            let q = point(s);
            for (a, v) in sum.iter_mut().zip(q) {
                *a += v;
            }
        }
        let mean = sum.map(|v| v / n as f32);
        let cx = ix as f32 * p.x.step + (p.x.step / 2.0 + p.x.min);
        let cy = iy as f32 * p.y.step + (p.y.step / 2.0 + p.y.min);
        for (k, &s) in slots.iter().enumerate() {
            let [x, y, z, intensity, _] = point(s);
            let f = [
                x,
                y,
                z,
                intensity,
                x - mean[0],
                y - mean[1],
                z - mean[2],
                x - cx,
                y - cy,
            ];
            let out = part_mut(work.features, k * DECORATED_FEATURES, DECORATED_FEATURES);
            for ((o, v), s) in out.iter_mut().zip(f).zip(self.scales) {
                *o = quantize_feature(v / s);
            }
        }
        n
    }
}

/// One pillar's point-net work, handed to a path's per-pillar function.
pub(crate) struct PillarJob<'w, 'p> {
    /// The point net with `rows` set to this pillar's rows.
    pub net: MatMulPlan<'p>,
    /// `rows × 9` int8 features (with the all-zero padding row last when it applies).
    pub features: &'w [i8],
    /// Whether the last feature row is the padding row.
    pub padded: bool,
    /// `rows × C` output rows for paths that materialize them.
    pub out_rows: &'w mut [i8],
    /// FC scratch.
    pub fc: &'w mut [u8],
    /// Weights as feature pairs `[5, C, 2]` (i16).
    pub wt: &'w [i16],
}

/// The stage with a given per-pillar point net + max (the only part the two paths do
/// differently): assign, then per pillar decorate, run `pillar` into its canvas cell.
pub(crate) fn run(
    plan: &PillarPlan<'_>,
    sweep: &[u8],
    canvas: &mut [i8],
    scratch: &mut [u8],
    mut pillar_net: impl FnMut(PillarJob<'_, '_>, &mut [i8]) -> Result<()>,
) -> Result<PillarStats> {
    check_len(canvas.len(), plan.canvas_len())?;
    if sweep.len() / POINT_BYTES > u32::MAX as usize {
        return Err(Error::SizeOverflow);
    }
    let mut work = plan.work(scratch)?;
    let stats = plan.assign(sweep, &mut work);
    let c = plan.net.shape.units;
    // Weights as feature pairs for the fast path: wt[(p·C + c)·2 + j] = w[c, 2p + j].
    let w = plan.net.weights.unwrap_or(&[]);
    work.wt.fill(0);
    for (i, &v) in w.iter().enumerate() {
        let (unit, f) = (i / DECORATED_FEATURES, i % DECORATED_FEATURES);
        if let Some(d) = work.wt.get_mut(((f / 2) * c + unit) * 2 + f % 2) {
            *d = v as i16;
        }
    }
    let zero_point = plan.net.requant.output_zero_point as i8;
    canvas.fill(zero_point);
    for pillar in 0..stats.pillars {
        let n = plan.decorate(sweep, &mut work, pillar);
        let padded =
            plan.params.padding == PaddedPoints::ZeroFeatures && n < plan.params.max_points;
        let rows = n + padded as usize;
        if padded {
            part_mut(work.features, n * DECORATED_FEATURES, DECORATED_FEATURES).fill(0);
        }
        let mut net = plan.net;
        net.shape.rows = rows;
        // In bounds: rows ≤ max_points + 1 and the cell < nx·ny, as `work` and the canvas are
        // sized; `run` / `run_mut` keep the slicing panic-free.
        let cell = work.pillar_cell.get(pillar).map_or(0, |&c| c as usize);
        let job = PillarJob {
            net,
            features: part(work.features, 0, rows * DECORATED_FEATURES),
            padded,
            out_rows: part_mut(work.rows, 0, rows * c),
            fc: &mut *work.fc,
            wt: &*work.wt,
        };
        pillar_net(job, part_mut(canvas, cell * c, c))?;
    }
    Ok(stats)
}

/// Reads one record (x, y, z, intensity, ring).
#[inline]
pub(crate) fn read_point(rec: &[u8; POINT_BYTES]) -> [f32; 5] {
    let mut v = [0.0f32; 5];
    for (k, o) in v.iter_mut().enumerate() {
        let b = [rec[4 * k], rec[4 * k + 1], rec[4 * k + 2], rec[4 * k + 3]];
        *o = f32::from_le_bytes(b);
    }
    v
}

/// Round to nearest, ties to even, clamped to ±127: adding and subtracting `1.5·2^23` rounds
/// any `|t| < 2^22` to an integer in the current (nearest-even) rounding mode, exactly.
#[inline]
pub fn quantize_feature(t: f32) -> i8 {
    const MAGIC: f32 = 12_582_912.0;
    let t = t.clamp(-127.0, 127.0);
    ((t + MAGIC) - MAGIC) as i8
}

/// Runs the pillar stage over a sweep into the canvas (every element written).
pub fn eval(
    plan: &PillarPlan<'_>,
    sweep: &[u8],
    canvas: &mut [i8],
    scratch: &mut [u8],
) -> Result<PillarStats> {
    if cfg!(feature = "force-scalar") {
        reference::eval(plan, sweep, canvas, scratch)
    } else {
        simd::eval(plan, sweep, canvas, scratch)
    }
}
