//! Running a whole-model `.xam` (compiled from a manifest) on recorded frames: `xalign run`,
//! `xalign eval` and `xalign demo`. Frames go in through [`Int8Runner`] (the core interpreter
//! over one arena, reused frame after frame); results come out as BEV PNGs, JSON lines and
//! BEVFusion's IoU protocol ([`IouMeter`]).

use crate::frames::{FrameError, RecordedFrame};
use crate::synth::rng::Rng;
use crate::xam::manifest::{read_meta, ModelMeta};
use xalign_core::kernels::pillars::POINT_BYTES;
use xalign_core::model::{Interpreter, Model};

/// BEVFusion's IoU thresholds.
pub const THRESHOLDS: [f32; 7] = [0.35, 0.40, 0.45, 0.50, 0.55, 0.60, 0.65];

/// Pillar statistics as the model reports them (its second output).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct LidarCounts {
    pub points: i32,
    pub trailing_bytes: i32,
    pub non_finite: i32,
    pub out_of_range: i32,
    pub pillar_overflow: i32,
    pub point_overflow: i32,
    pub kept: i32,
    pub pillars: i32,
    /// Points past the model's input capacity (not given to the model).
    pub over_capacity: i32,
}

/// One frame's int8 result.
pub struct FrameResult {
    /// Probabilities `[cells, cells, classes]`, index `(ix, iy, class)`, x and y ascending.
    pub probs: Vec<f32>,
    pub lidar: LidarCounts,
    /// Time in the interpreter.
    pub invoke_ms: f64,
    /// Time to prepare the inputs (normalize, quantize, copy the sweep).
    pub prepare_ms: f64,
}

/// Why a `.xam` cannot be run as a whole model.
#[derive(Debug, Clone, PartialEq)]
pub enum RunnerError {
    /// `xalign.meta` is missing or does not parse.
    Meta(String),
    /// Not the three inputs (images, sweep, point count) and two outputs (probabilities, LiDAR
    /// statistics) of a whole model.
    NotWholeModel { inputs: usize, outputs: usize },
    /// `xalign.meta` disagrees with the graph, or holds a value no frame can use: `field` names
    /// the metadata field (or the tensor) and `reason` says how.
    MetaMismatch { field: &'static str, reason: String },
    /// The core refused the model or the arena, or failed an invoke.
    Core(xalign_core::model::ModelError),
    /// The model file could not be read (`kind` and the OS's message).
    ModelFile {
        path: std::path::PathBuf,
        kind: std::io::ErrorKind,
        message: String,
    },
    /// The model file is not a `.xam` the core reads.
    ModelParse {
        path: std::path::PathBuf,
        error: xalign_core::model::ModelError,
    },
    /// The frame does not fit the model (image size, rig).
    Frame(FrameError),
}

impl std::fmt::Display for RunnerError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RunnerError::Meta(e) => write!(f, "{e}"),
            RunnerError::NotWholeModel { inputs, outputs } => write!(
                f,
                "not a whole-model .xam: {inputs} inputs and {outputs} outputs (3 and 2 expected)"
            ),
            RunnerError::MetaMismatch { field, reason } => {
                write!(
                    f,
                    "xalign.meta field {field} disagrees with the model: {reason}"
                )
            }
            RunnerError::Core(e) => write!(f, "{e}"),
            RunnerError::ModelFile { path, message, .. } => {
                write!(f, "{}: {message}", path.display())
            }
            RunnerError::ModelParse { path, error } => write!(f, "{}: {error}", path.display()),
            RunnerError::Frame(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for RunnerError {}

impl From<xalign_core::model::ModelError> for RunnerError {
    fn from(e: xalign_core::model::ModelError) -> Self {
        RunnerError::Core(e)
    }
}

impl From<FrameError> for RunnerError {
    fn from(e: FrameError) -> Self {
        RunnerError::Frame(e)
    }
}

impl From<RunnerError> for String {
    fn from(e: RunnerError) -> Self {
        e.to_string()
    }
}

/// Parses `json` as an `xalign.meta` and checks it against `model`'s graph as
/// [`Int8Runner::new`] does (the metadata fuzz target's entry point). `arena` must hold the
/// model's arena.
pub fn meta_checked(
    model: Model<'_>,
    arena: &mut [u8],
    json: &[u8],
) -> Result<ModelMeta, RunnerError> {
    let meta: ModelMeta =
        serde_json::from_slice(json).map_err(|e| RunnerError::Meta(e.to_string()))?;
    let interp = Interpreter::new(model, arena)?;
    check_meta(&meta, &interp)?;
    Ok(meta)
}

/// The most classes a model may have: ground-truth masks carry one bit per class in a byte.
pub const MAX_CLASSES: usize = 8;

/// Checks `xalign.meta` against the graph it travels with, so that no later step indexes past a
/// tensor: the image input holds the six cameras at the stated size, the sweep input the stated
/// capacity of points, the count input one i32, the probability output `cells² × classes` int8
/// values and the statistics output whole i32s; the normalization, grid and class count are
/// usable.
fn check_meta(meta: &ModelMeta, interp: &Interpreter<'_, '_>) -> Result<(), RunnerError> {
    let bad =
        |field: &'static str, reason: String| Err(RunnerError::MetaMismatch { field, reason });
    let cams = crate::synth::rig::CAMERA_NAMES.len();
    if meta.rig.cameras.len() != cams {
        return bad(
            "rig",
            format!("{} cameras, {cams} expected", meta.rig.cameras.len()),
        );
    }
    if meta.classes.is_empty() || meta.classes.len() > MAX_CLASSES {
        return bad(
            "classes",
            format!("{} classes (1 to {MAX_CLASSES})", meta.classes.len()),
        );
    }
    if !meta.mean.iter().all(|m| m.is_finite())
        || !meta.std.iter().all(|s| s.is_finite() && *s > 0.0)
    {
        return bad(
            "mean/std",
            format!("{:?} / {:?}: finite, std > 0", meta.mean, meta.std),
        );
    }
    let [lo, hi, step] = meta.output_grid;
    if !(lo.is_finite() && hi.is_finite() && step.is_finite() && step > 0.0 && hi > lo) {
        return bad("output_grid", format!("{:?}", meta.output_grid));
    }
    let bytes = |info: Result<xalign_core::model::TensorInfo, _>| info.map(|i| i.bytes);
    let expect = |field: &'static str, have: usize, want: Option<usize>| match want {
        Some(w) if w == have => Ok(()),
        Some(w) => bad(
            field,
            format!("it implies {w} bytes, the tensor holds {have}"),
        ),
        None => bad(field, "its size overflows".into()),
    };
    let image = cams
        .checked_mul(3)
        .and_then(|n| n.checked_mul(meta.image_width))
        .and_then(|n| n.checked_mul(meta.image_height))
        .filter(|&n| n > 0);
    expect(
        "image_width/image_height",
        bytes(interp.input_info(0))?,
        image,
    )?;
    expect(
        "lidar_capacity",
        bytes(interp.input_info(1))?,
        meta.lidar_capacity.checked_mul(POINT_BYTES),
    )?;
    expect("point count input", bytes(interp.input_info(2))?, Some(4))?;
    let probs = meta
        .output_cells
        .checked_mul(meta.output_cells)
        .and_then(|n| n.checked_mul(meta.classes.len()))
        .filter(|&n| n > 0);
    expect("output_cells/classes", bytes(interp.output_info(0))?, probs)?;
    let stats = bytes(interp.output_info(1))?;
    if stats % 4 != 0 {
        return bad(
            "LiDAR statistics output",
            format!("{stats} bytes, not whole i32s"),
        );
    }
    Ok(())
}

/// A whole-model interpreter with its input and output conventions.
pub struct Int8Runner<'m, 'a> {
    interp: Interpreter<'m, 'a>,
    pub meta: ModelMeta,
    image_q: (f32, i32),
    probs_q: (f32, i32),
    /// Per channel: u8 pixel → int8 of the normalized value (no noise).
    lut: [[i8; 256]; 3],
}

impl<'m, 'a> Int8Runner<'m, 'a> {
    pub fn new(model: Model<'m>, arena: &'a mut [u8]) -> Result<Self, RunnerError> {
        let meta = read_meta(&model).map_err(RunnerError::Meta)?;
        if model.header().input_count != 3 || model.header().output_count != 2 {
            return Err(RunnerError::NotWholeModel {
                inputs: model.header().input_count,
                outputs: model.header().output_count,
            });
        }
        let interp = Interpreter::new(model, arena).map_err(RunnerError::Core)?;
        check_meta(&meta, &interp)?;
        let q = |info: xalign_core::model::TensorInfo, what: &'static str| {
            info.per_tensor().ok_or(RunnerError::MetaMismatch {
                field: what,
                reason: "the tensor has no per-tensor quantization".into(),
            })
        };
        let image_q = q(interp.input_info(0)?, "image input")?;
        let probs_q = q(interp.output_info(0)?, "probability output")?;
        let mut lut = [[0i8; 256]; 3];
        for (c, table) in lut.iter_mut().enumerate() {
            for (p, v) in table.iter_mut().enumerate() {
                let x = (p as f32 / 255.0 - meta.mean[c]) / meta.std[c];
                *v = quantize(x, image_q);
            }
        }
        Ok(Int8Runner {
            interp,
            meta,
            image_q,
            probs_q,
            lut,
        })
    }

    /// The bytes of `lidar.bin` the model's sweep input holds: what to load of a frame
    /// ([`crate::frames::load_bounded`]).
    pub fn lidar_bytes(&self) -> u64 {
        (self.meta.lidar_capacity * POINT_BYTES) as u64
    }

    /// Whether `frame` fits the model: image size and the rig the geometry was compiled for.
    pub fn check_frame(&self, frame: &RecordedFrame) -> Result<(), FrameError> {
        let want = (self.meta.image_width, self.meta.image_height);
        if (frame.calib.image_width, frame.calib.image_height) != want {
            return Err(FrameError::ImageSize {
                path: frame.dir.join("calib.json"),
                expected: want,
                actual: (frame.calib.image_width, frame.calib.image_height),
            });
        }
        for (a, b) in frame.calib.cameras.iter().zip(&self.meta.rig.cameras) {
            let mut diff = 0.0f64;
            let flat = |c: &crate::synth::rig::CameraCalib| {
                let mut v: Vec<f64> = c.intrinsics.iter().flatten().copied().collect();
                v.extend(c.camera_to_lidar.rotation.iter().flatten());
                v.extend(c.camera_to_lidar.translation);
                v
            };
            for (x, y) in flat(a).iter().zip(flat(b)) {
                diff = diff.max((x - y).abs());
            }
            if diff > 1e-6 {
                return Err(FrameError::CalibrationMismatch {
                    camera: a.name.clone(),
                    largest_difference: diff,
                });
            }
        }
        Ok(())
    }

    /// How many attention nodes keep a persistent exponential table in this arena
    /// (`Interpreter::tables_kept`).
    pub fn tables_kept(&self) -> usize {
        self.interp.tables_kept()
    }

    /// Runs one frame. `noise` adds σ·N(0, 1) to the normalized images; `dropped` cameras
    /// deliver nothing (all-zero normalized images).
    pub fn run(
        &mut self,
        frame: &RecordedFrame,
        noise: Option<(f32, &mut Rng)>,
        dropped: &[usize],
    ) -> Result<FrameResult, RunnerError> {
        let t0 = std::time::Instant::now();
        let over_capacity = self.prepare(frame, noise, dropped)?;
        let t1 = std::time::Instant::now();
        self.interp.invoke()?;
        let t2 = std::time::Instant::now();
        let (s, z) = self.probs_q;
        let probs = self
            .interp
            .output(0)?
            .iter()
            .map(|&b| s * (b as i8 as i32 - z) as f32)
            .collect();
        let st: Vec<i32> = self
            .interp
            .output(1)?
            .chunks_exact(4)
            .map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        let g = |k: usize| st.get(k).copied().unwrap_or(0);
        Ok(FrameResult {
            probs,
            lidar: LidarCounts {
                points: g(0),
                trailing_bytes: g(1),
                non_finite: g(2),
                out_of_range: g(3),
                pillar_overflow: g(4),
                point_overflow: g(5),
                kept: g(6),
                pillars: g(7),
                over_capacity,
            },
            prepare_ms: (t1 - t0).as_secs_f64() * 1e3,
            invoke_ms: (t2 - t1).as_secs_f64() * 1e3,
        })
    }

    /// Runs `frame` node by node and returns each node's wall time in ms (`xalign run --profile`).
    pub fn profile(&mut self, frame: &RecordedFrame) -> Result<Vec<f64>, RunnerError> {
        self.prepare(frame, None, &[])?;
        let mut times = Vec::new();
        let mut last = std::time::Instant::now();
        self.interp.invoke_with(|_, _| {
            let now = std::time::Instant::now();
            times.push((now - last).as_secs_f64() * 1e3);
            last = now;
        })?;
        Ok(times)
    }

    /// The model's inputs' bytes, concatenated in order (what the firmware images load).
    pub fn input_bytes(&mut self) -> Result<Vec<u8>, RunnerError> {
        let mut out = Vec::new();
        for i in 0..3 {
            out.extend_from_slice(self.interp.input_mut(i)?);
        }
        Ok(out)
    }

    /// Fills the model's inputs from `frame`; returns the points past the sweep capacity.
    pub fn prepare(
        &mut self,
        frame: &RecordedFrame,
        noise: Option<(f32, &mut Rng)>,
        dropped: &[usize],
    ) -> Result<i32, RunnerError> {
        self.check_frame(frame)?;
        let (w, h) = (self.meta.image_width, self.meta.image_height);
        let zero = quantize(0.0, self.image_q);
        {
            let input = self.interp.input_mut(0)?;
            if input.len() != frame.images.len() * h * w * 3 {
                return Err(RunnerError::MetaMismatch {
                    field: "image_width/image_height",
                    reason: format!(
                        "{} images of {w}x{h} for an input of {} bytes",
                        frame.images.len(),
                        input.len()
                    ),
                });
            }
            match noise {
                None => {
                    for (cam, img) in frame.images.iter().enumerate() {
                        let dst = &mut input[cam * h * w * 3..(cam + 1) * h * w * 3];
                        for (i, (d, &p)) in dst.iter_mut().zip(img).enumerate() {
                            *d = if dropped.contains(&cam) {
                                zero
                            } else {
                                self.lut[i % 3][p as usize]
                            } as u8;
                        }
                    }
                }
                Some((sigma, rng)) => {
                    for (cam, img) in frame.images.iter().enumerate() {
                        let dst = &mut input[cam * h * w * 3..(cam + 1) * h * w * 3];
                        for (i, (d, &p)) in dst.iter_mut().zip(img).enumerate() {
                            let c = i % 3;
                            *d = if dropped.contains(&cam) {
                                zero
                            } else {
                                let x = (p as f32 / 255.0 - self.meta.mean[c]) / self.meta.std[c];
                                quantize(x + sigma * rng.normal() as f32, self.image_q)
                            } as u8;
                        }
                    }
                }
            }
        }
        let capacity = self.meta.lidar_capacity * POINT_BYTES;
        let used = frame.lidar.len().min(capacity);
        // Points past the capacity: those read and not used, and those never read.
        let past = (frame.lidar.len() - used) as u64 + frame.lidar_unread;
        let over_capacity = i32::try_from(past / POINT_BYTES as u64).unwrap_or(i32::MAX);
        let points = self.interp.input_mut(1)?;
        points[..used].copy_from_slice(&frame.lidar[..used]);
        // Bytes past the count are not read; zero them so the input is the same bytes every time.
        points[used..].fill(0);
        self.interp
            .input_mut(2)?
            .copy_from_slice(&(used as i32).to_le_bytes());
        Ok(over_capacity)
    }
}

fn quantize(x: f32, (s, z): (f32, i32)) -> i8 {
    ((x / s).round() as i32 + z).clamp(-128, 127) as i8
}

/// Ground truth in the model's `(ix, iy)` order from the front-up PNG: `[cells, cells]` masks;
/// `None` when the picture is not `cells × cells` (a model on another output grid).
pub fn gt_model_order(png: &[u8], cells: usize) -> Option<Vec<u8>> {
    if cells.checked_mul(cells) != Some(png.len()) {
        return None;
    }
    let mut out = vec![0u8; cells * cells];
    for ix in 0..cells {
        for iy in 0..cells {
            out[ix * cells + iy] = png[(cells - 1 - ix) * cells + (cells - 1 - iy)];
        }
    }
    Some(out)
}

/// BEVFusion's map-segmentation metric: intersection and union per class and threshold, summed
/// over frames; a class's IoU is its best over the thresholds; mIoU their mean.
#[derive(Debug, Clone)]
pub struct IouMeter {
    pub classes: usize,
    inter: Vec<[u64; 7]>,
    union: Vec<[u64; 7]>,
    pub frames: usize,
}

impl IouMeter {
    pub fn new(classes: usize) -> Self {
        IouMeter {
            classes,
            inter: vec![[0; 7]; classes],
            union: vec![[0; 7]; classes],
            frames: 0,
        }
    }

    /// `probs` `[cells, cells, classes]`, `gt` `[cells, cells]` bit masks, both `(ix, iy)`.
    pub fn add(&mut self, probs: &[f32], gt: &[u8]) {
        for (cell, &mask) in gt.iter().enumerate() {
            for c in 0..self.classes {
                let g = mask >> c & 1 == 1;
                let p = probs[cell * self.classes + c];
                for (k, &t) in THRESHOLDS.iter().enumerate() {
                    let pred = p >= t;
                    self.inter[c][k] += (pred && g) as u64;
                    self.union[c][k] += (pred || g) as u64;
                }
            }
        }
        self.frames += 1;
    }

    /// Best IoU per class (0..1).
    pub fn per_class(&self) -> Vec<f64> {
        (0..self.classes)
            .map(|c| {
                (0..7)
                    .map(|k| {
                        if self.union[c][k] == 0 {
                            0.0
                        } else {
                            self.inter[c][k] as f64 / self.union[c][k] as f64
                        }
                    })
                    .fold(0.0, f64::max)
            })
            .collect()
    }

    pub fn miou(&self) -> f64 {
        let v = self.per_class();
        v.iter().sum::<f64>() / v.len().max(1) as f64
    }
}

/// Class colours of the BEV PNGs, in drawing order (later classes drawn over earlier ones).
pub const CLASS_COLORS: [[u8; 3]; 6] = [
    [110, 110, 110], // drivable area
    [255, 140, 0],   // ped crossing
    [40, 120, 255],  // walkway
    [230, 20, 20],   // stop line
    [200, 0, 200],   // carpark
    [255, 230, 0],   // divider
];
const DRAW_ORDER: [usize; 6] = [0, 4, 2, 1, 3, 5];

/// A front-up RGB picture `[cells, cells, 3]` of per-cell class masks given in `(ix, iy)` order.
pub fn paint_bev(masks: impl Fn(usize, usize) -> u8, cells: usize) -> Vec<u8> {
    let mut img = vec![255u8; cells * cells * 3];
    for r in 0..cells {
        for c in 0..cells {
            let m = masks(cells - 1 - r, cells - 1 - c);
            let px = &mut img[(r * cells + c) * 3..(r * cells + c) * 3 + 3];
            for &k in &DRAW_ORDER {
                if m >> k & 1 == 1 {
                    px.copy_from_slice(&CLASS_COLORS[k]);
                }
            }
        }
    }
    // The ego car: a small black box at the centre, facing up.
    let mid = cells / 2;
    for r in mid.saturating_sub(4)..(mid + 4).min(cells) {
        for c in mid.saturating_sub(2)..(mid + 2).min(cells) {
            img[(r * cells + c) * 3..(r * cells + c) * 3 + 3].copy_from_slice(&[0, 0, 0]);
        }
    }
    img
}

/// Prediction (thresholded at 0.5) and, when present, ground truth side by side with a 4-pixel
/// gap: `(width, height, rgb)`.
pub fn bev_picture(
    probs: &[f32],
    classes: usize,
    cells: usize,
    gt: Option<&[u8]>,
) -> (usize, usize, Vec<u8>) {
    let pred = paint_bev(
        |ix, iy| {
            (0..classes.min(8)).fold(0u8, |m, c| {
                m | (((probs[(ix * cells + iy) * classes + c] >= 0.5) as u8) << c)
            })
        },
        cells,
    );
    let Some(gt) = gt else {
        return (cells, cells, pred);
    };
    let truth = paint_bev(|ix, iy| gt[ix * cells + iy], cells);
    let width = 2 * cells + 4;
    let mut img = vec![255u8; width * cells * 3];
    for r in 0..cells {
        img[r * width * 3..(r * width + cells) * 3]
            .copy_from_slice(&pred[r * cells * 3..(r + 1) * cells * 3]);
        let off = (r * width + cells + 4) * 3;
        img[off..off + cells * 3].copy_from_slice(&truth[r * cells * 3..(r + 1) * cells * 3]);
    }
    (width, cells, img)
}

/// Loads a whole-model `.xam`: `(model bytes, arena bytes)`, the bytes owned and aligned. The
/// arena also holds the persistent exponential tables of the attention nodes
/// (`Interpreter::table_bytes`; `XALIGN_NO_TABLES=1`: the model's plan only, every invoke
/// fills its tables in the scratch).
pub fn load_model(
    path: &std::path::Path,
) -> Result<(crate::xam::builder::AlignedBytes, usize), RunnerError> {
    let bytes = std::fs::read(path).map_err(|e| RunnerError::ModelFile {
        path: path.to_path_buf(),
        kind: e.kind(),
        message: e.to_string(),
    })?;
    let owned = crate::xam::builder::AlignedBytes::new(&bytes);
    let arena = {
        let m = Model::parse(owned.as_slice()).map_err(|error| RunnerError::ModelParse {
            path: path.to_path_buf(),
            error,
        })?;
        let tables = match std::env::var_os("XALIGN_NO_TABLES") {
            Some(v) if v == "1" => 0,
            _ => Interpreter::table_bytes(&m),
        };
        m.arena_bytes() + tables
    };
    Ok((owned, arena))
}
