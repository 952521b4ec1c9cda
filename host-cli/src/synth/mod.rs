//! `xalign synth`: recorded frames with ground truth, made procedurally (no driving data can be
//! downloaded here). Each frame is a random road scene ([`scene`]) seen by a nuScenes-like rig
//! ([`rig`]) through a ray caster ([`render`]), written in the recorded-frame layout of
//! `docs/frames.md`. Deterministic: frame `i` of seed `s` is the same bytes whatever else is made.

pub mod render;
pub mod rig;
pub mod rng;
pub mod scene;

use std::fmt;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

use rig::{Calibration, HDL32};
use rng::Rng;
use scene::{Scene, CLASS_NAMES};

/// The BEV ground-truth grid: 200 × 200 cells of 0.5 m over [−50, 50] m (the paper's).
pub const BEV_CELLS: usize = 200;
pub const BEV_RANGE: f64 = 50.0;
pub const BEV_STEP: f64 = 0.5;

#[derive(Clone, Debug)]
pub struct SynthConfig {
    pub frames: usize,
    pub seed: u64,
    pub image_width: usize,
    pub image_height: usize,
    /// Index of the first frame (so a data set can be extended or split across runs).
    pub first: usize,
}

#[derive(Debug)]
pub enum SynthError {
    BadImageSize {
        width: usize,
        height: usize,
    },
    Io {
        path: PathBuf,
        error: io::Error,
    },
    Png {
        path: PathBuf,
        error: png::EncodingError,
    },
}

impl fmt::Display for SynthError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SynthError::BadImageSize { width, height } => {
                write!(
                    f,
                    "image size {width}x{height} is out of range (8..=4096 each)"
                )
            }
            SynthError::Io { path, error } => write!(f, "{}: {error}", path.display()),
            SynthError::Png { path, error } => write!(f, "{}: {error}", path.display()),
        }
    }
}

impl std::error::Error for SynthError {}

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> SynthError + '_ {
    move |error| SynthError::Io {
        path: path.to_path_buf(),
        error,
    }
}

/// An 8-bit PNG (`channels` 1 or 3) in memory.
pub fn encode_png(
    width: usize,
    height: usize,
    channels: usize,
    data: &[u8],
) -> Result<Vec<u8>, png::EncodingError> {
    let mut bytes = Vec::new();
    let mut enc = png::Encoder::new(&mut bytes, width as u32, height as u32);
    enc.set_color(if channels == 3 {
        png::ColorType::Rgb
    } else {
        png::ColorType::Grayscale
    });
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header()?;
    w.write_image_data(data)?;
    w.finish()?;
    Ok(bytes)
}

/// Writes an 8-bit PNG (`channels` 1 or 3).
pub fn write_png(
    path: &Path,
    width: usize,
    height: usize,
    channels: usize,
    data: &[u8],
) -> Result<(), SynthError> {
    let file = std::fs::File::create(path).map_err(io_err(path))?;
    let mut enc = png::Encoder::new(io::BufWriter::new(file), width as u32, height as u32);
    enc.set_color(if channels == 3 {
        png::ColorType::Rgb
    } else {
        png::ColorType::Grayscale
    });
    enc.set_depth(png::BitDepth::Eight);
    let png_err = |error| SynthError::Png {
        path: path.to_path_buf(),
        error,
    };
    let mut w = enc.write_header().map_err(png_err)?;
    w.write_image_data(data).map_err(png_err)?;
    w.finish().map_err(png_err)
}

/// The centre of BEV ground-truth pixel `(row, col)` in the LiDAR frame. Row 0 is the front
/// (x = +50 m), column 0 the left (y = +50 m), so the PNG shows the scene as seen from above
/// with the car facing up.
pub fn bev_cell_center(row: usize, col: usize) -> [f64; 2] {
    [
        BEV_RANGE - BEV_STEP * (row as f64 + 0.5),
        BEV_RANGE - BEV_STEP * (col as f64 + 0.5),
    ]
}

/// The multi-label BEV ground truth: one byte per cell, bit `k` = class `k` of `CLASS_NAMES`.
pub fn bev_ground_truth(scene: &Scene) -> Vec<u8> {
    let mut gt = Vec::with_capacity(BEV_CELLS * BEV_CELLS);
    for row in 0..BEV_CELLS {
        for col in 0..BEV_CELLS {
            gt.push(scene.sample(bev_cell_center(row, col)).labels & 0x3f);
        }
    }
    gt
}

/// One synthesized frame in memory.
pub struct Frame {
    pub scene: Scene,
    pub calib: Calibration,
    pub images: Vec<render::CameraImage>,
    pub lidar: Vec<[f32; 5]>,
    pub gt_bev: Vec<u8>,
}

/// Makes frame `index` of `cfg` (pure: no files).
pub fn make_frame(cfg: &SynthConfig, index: usize) -> Frame {
    let mut rng = Rng::for_frame(cfg.seed, index as u64);
    let scene = Scene::generate(&mut rng);
    let calib = Calibration::nuscenes_like(cfg.image_width, cfg.image_height);
    let images = calib
        .cameras
        .iter()
        .map(|cam| render::render_camera(&scene, cam, cfg.image_width, cfg.image_height, &mut rng))
        .collect();
    let lidar = render::lidar_sweep(&scene, &HDL32, &mut rng);
    let gt_bev = bev_ground_truth(&scene);
    Frame {
        scene,
        calib,
        images,
        lidar,
        gt_bev,
    }
}

pub fn frame_dir_name(index: usize) -> String {
    format!("frame_{index:06}")
}

fn write_json(path: &Path, value: &serde_json::Value) -> Result<(), SynthError> {
    let mut text = serde_json::to_string_pretty(value).expect("a JSON value always serializes");
    text.push('\n');
    std::fs::write(path, text).map_err(io_err(path))
}

/// Writes one frame folder in the layout of `docs/frames.md`.
pub fn write_frame(
    dir: &Path,
    cfg: &SynthConfig,
    index: usize,
    frame: &Frame,
) -> Result<(), SynthError> {
    let pv = dir.join("pv");
    std::fs::create_dir_all(&pv).map_err(io_err(&pv))?;
    let (w, h) = (cfg.image_width, cfg.image_height);
    for (cam, img) in frame.calib.cameras.iter().zip(&frame.images) {
        write_png(&dir.join(format!("{}.png", cam.name)), w, h, 3, &img.rgb)?;
        write_png(&pv.join(format!("{}.png", cam.name)), w, h, 1, &img.labels)?;
    }
    let mut bytes = Vec::with_capacity(frame.lidar.len() * 20);
    for p in &frame.lidar {
        for v in p {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    let lidar = dir.join("lidar.bin");
    std::fs::write(&lidar, bytes).map_err(io_err(&lidar))?;
    let calib = serde_json::to_value(&frame.calib).expect("calibration serializes");
    write_json(&dir.join("calib.json"), &calib)?;
    // Frames are independent scenes: the world pose only places them apart on a line.
    let pose = serde_json::json!({
        "ego_to_world": {
            "rotation": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            "translation": [1000.0 * index as f64, 0.0, 0.0],
        },
        "timestamp_us": 500_000u64 * index as u64,
    });
    write_json(&dir.join("pose.json"), &pose)?;
    write_png(
        &dir.join("gt_bev.png"),
        BEV_CELLS,
        BEV_CELLS,
        1,
        &frame.gt_bev,
    )?;
    let meta = serde_json::json!({
        "seed": cfg.seed,
        "index": index,
        "scene": frame.scene.kind.name(),
        "roads": frame.scene.roads.len(),
        "crossings": frame.scene.crossings,
        "carparks": frame.scene.carparks.len(),
        "blocks": frame.scene.blocks.len(),
        "lidar_points": frame.lidar.len(),
    });
    write_json(&dir.join("scene.json"), &meta)
}

/// Makes and writes `cfg.frames` frames under `out`, with `dataset.json`; `progress` is called
/// after each frame. Frames are made on all cores; the bytes do not depend on how many.
pub fn generate(
    out: &Path,
    cfg: &SynthConfig,
    progress: &(dyn Fn() + Sync),
) -> Result<(), SynthError> {
    let ok = |v: usize| (8..=4096).contains(&v);
    if !ok(cfg.image_width) || !ok(cfg.image_height) {
        return Err(SynthError::BadImageSize {
            width: cfg.image_width,
            height: cfg.image_height,
        });
    }
    std::fs::create_dir_all(out).map_err(io_err(out))?;
    let workers = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(cfg.frames.max(1));
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<Result<(), SynthError>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..workers)
            .map(|_| {
                s.spawn(|| loop {
                    let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    if k >= cfg.frames {
                        return Ok(());
                    }
                    let index = cfg.first + k;
                    let frame = make_frame(cfg, index);
                    write_frame(&out.join(frame_dir_name(index)), cfg, index, &frame)?;
                    progress();
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("a synth worker panicked"))
            .collect()
    });
    results.into_iter().collect::<Result<Vec<()>, _>>()?;
    let dataset = serde_json::json!({
        "format": "xalign-frames",
        "version": 1,
        "generator": "xalign synth",
        "seed": cfg.seed,
        "first": cfg.first,
        "frames": cfg.frames,
        "image_width": cfg.image_width,
        "image_height": cfg.image_height,
        "classes": CLASS_NAMES,
        "bev_grid": { "x": [-BEV_RANGE, BEV_RANGE, BEV_STEP], "y": [-BEV_RANGE, BEV_RANGE, BEV_STEP] },
    });
    write_json(&out.join("dataset.json"), &dataset)?;
    io::stdout().flush().ok();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small(frames: usize) -> SynthConfig {
        SynthConfig {
            frames,
            seed: 9,
            image_width: 48,
            image_height: 27,
            first: 3,
        }
    }

    #[test]
    fn frames_are_deterministic_per_seed_and_index() {
        let cfg = small(1);
        let (a, b) = (make_frame(&cfg, 4), make_frame(&cfg, 4));
        assert_eq!(a.gt_bev, b.gt_bev);
        assert_eq!(a.lidar, b.lidar);
        assert!(a
            .images
            .iter()
            .zip(&b.images)
            .all(|(x, y)| x.rgb == y.rgb && x.labels == y.labels));
        let c = make_frame(&cfg, 5);
        assert_ne!(a.lidar, c.lidar);
    }

    #[test]
    fn a_data_set_has_the_documented_layout() {
        let dir = std::env::temp_dir().join(format!("xalign-synth-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let cfg = small(2);
        generate(&dir, &cfg, &|| {}).unwrap();
        for index in [3, 4] {
            let f = dir.join(frame_dir_name(index));
            for cam in rig::CAMERA_NAMES {
                let png = png::Decoder::new(std::io::BufReader::new(
                    std::fs::File::open(f.join(format!("{cam}.png"))).unwrap(),
                ));
                let info = png.read_info().unwrap().info().clone();
                assert_eq!(
                    (info.width, info.height, info.color_type),
                    (48, 27, png::ColorType::Rgb)
                );
                assert!(f.join("pv").join(format!("{cam}.png")).is_file());
            }
            let lidar = std::fs::read(f.join("lidar.bin")).unwrap();
            assert!(!lidar.is_empty() && lidar.len().is_multiple_of(20));
            let calib: rig::Calibration =
                serde_json::from_slice(&std::fs::read(f.join("calib.json")).unwrap()).unwrap();
            assert_eq!(calib, rig::Calibration::nuscenes_like(48, 27));
            let gt = png::Decoder::new(std::io::BufReader::new(
                std::fs::File::open(f.join("gt_bev.png")).unwrap(),
            ));
            let mut reader = gt.read_info().unwrap();
            assert_eq!((reader.info().width, reader.info().height), (200, 200));
            let mut buf = vec![0; reader.output_buffer_size()];
            reader.next_frame(&mut buf).unwrap();
            assert!(buf.iter().all(|&b| b < 64));
            // The ego stands on the road: the four cells around the grid centre are drivable.
            for (r, c) in [(99, 99), (99, 100), (100, 99), (100, 100)] {
                assert!(buf[r * 200 + c] & scene::DRIVABLE != 0);
            }
        }
        assert!(dir.join("dataset.json").is_file());
        assert!(matches!(
            generate(
                &dir,
                &SynthConfig {
                    image_width: 4,
                    ..cfg
                },
                &|| {}
            ),
            Err(SynthError::BadImageSize { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
