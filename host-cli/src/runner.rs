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
    pub fn new(model: Model<'m>, arena: &'a mut [u8]) -> Result<Self, String> {
        let meta = read_meta(&model)?;
        if model.header().input_count != 3 || model.header().output_count != 2 {
            return Err("not a whole-model .xam (3 inputs, 2 outputs)".into());
        }
        let interp = Interpreter::new(model, arena).map_err(|e| e.to_string())?;
        let q = |info: xalign_core::model::TensorInfo| {
            info.per_tensor()
                .ok_or("tensor without quantization".to_string())
        };
        let image_q = q(interp.input_info(0).map_err(|e| e.to_string())?)?;
        let probs_q = q(interp.output_info(0).map_err(|e| e.to_string())?)?;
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
    ) -> Result<FrameResult, String> {
        let t0 = std::time::Instant::now();
        let over_capacity = self.prepare(frame, noise, dropped)?;
        let t1 = std::time::Instant::now();
        self.interp.invoke().map_err(|e| e.to_string())?;
        let t2 = std::time::Instant::now();
        let (s, z) = self.probs_q;
        let probs = self
            .interp
            .output(0)
            .map_err(|e| e.to_string())?
            .iter()
            .map(|&b| s * (b as i8 as i32 - z) as f32)
            .collect();
        let st: Vec<i32> = self
            .interp
            .output(1)
            .map_err(|e| e.to_string())?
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
    pub fn profile(&mut self, frame: &RecordedFrame) -> Result<Vec<f64>, String> {
        self.prepare(frame, None, &[])?;
        let mut times = Vec::new();
        let mut last = std::time::Instant::now();
        self.interp
            .invoke_with(|_, _| {
                let now = std::time::Instant::now();
                times.push((now - last).as_secs_f64() * 1e3);
                last = now;
            })
            .map_err(|e| e.to_string())?;
        Ok(times)
    }

    /// The model's inputs' bytes, concatenated in order (what the firmware images load).
    pub fn input_bytes(&mut self) -> Result<Vec<u8>, String> {
        let mut out = Vec::new();
        for i in 0..3 {
            out.extend_from_slice(self.interp.input_mut(i).map_err(|e| e.to_string())?);
        }
        Ok(out)
    }

    /// Fills the model's inputs from `frame`; returns the points past the sweep capacity.
    pub fn prepare(
        &mut self,
        frame: &RecordedFrame,
        noise: Option<(f32, &mut Rng)>,
        dropped: &[usize],
    ) -> Result<i32, String> {
        self.check_frame(frame).map_err(|e| e.to_string())?;
        let (w, h) = (self.meta.image_width, self.meta.image_height);
        let zero = quantize(0.0, self.image_q);
        {
            let input = self.interp.input_mut(0).map_err(|e| e.to_string())?;
            if input.len() != frame.images.len() * h * w * 3 {
                return Err(format!("the image input holds {} bytes", input.len()));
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
        let over_capacity = ((frame.lidar.len() - used) / POINT_BYTES) as i32;
        let points = self.interp.input_mut(1).map_err(|e| e.to_string())?;
        points[..used].copy_from_slice(&frame.lidar[..used]);
        // Bytes past the count are not read; zero them so the input is the same bytes every time.
        points[used..].fill(0);
        self.interp
            .input_mut(2)
            .map_err(|e| e.to_string())?
            .copy_from_slice(&(used as i32).to_le_bytes());
        Ok(over_capacity)
    }
}

fn quantize(x: f32, (s, z): (f32, i32)) -> i8 {
    ((x / s).round() as i32 + z).clamp(-128, 127) as i8
}

/// Ground truth in the model's `(ix, iy)` order from the front-up PNG: `[cells, cells]` masks.
pub fn gt_model_order(png: &[u8], cells: usize) -> Vec<u8> {
    let mut out = vec![0u8; cells * cells];
    for ix in 0..cells {
        for iy in 0..cells {
            out[ix * cells + iy] = png[(cells - 1 - ix) * cells + (cells - 1 - iy)];
        }
    }
    out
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
) -> Result<(crate::xam::builder::AlignedBytes, usize), String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let owned = crate::xam::builder::AlignedBytes::new(&bytes);
    let arena = {
        let m = Model::parse(owned.as_slice()).map_err(|e| format!("{}: {e}", path.display()))?;
        let tables = match std::env::var_os("XALIGN_NO_TABLES") {
            Some(v) if v == "1" => 0,
            _ => Interpreter::table_bytes(&m),
        };
        m.arena_bytes() + tables
    };
    Ok((owned, arena))
}
