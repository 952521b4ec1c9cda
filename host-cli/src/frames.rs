//! Reading recorded frames (docs/frames.md): six PNG images, `lidar.bin`, `calib.json`, and the
//! optional BEV ground truth. Every way a frame can be wrong is a [`FrameError`] naming the file
//! and the reason; nothing here panics on file contents.

use crate::synth::rig::{Calibration, CAMERA_NAMES};
use std::fmt;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, PartialEq)]
pub enum FrameError {
    /// A file the frame needs is missing or unreadable.
    Read { path: PathBuf, reason: String },
    /// A PNG that does not decode, or is not 8-bit RGB / RGBA / gray.
    Image { path: PathBuf, reason: String },
    /// A camera image of the wrong size.
    ImageSize {
        path: PathBuf,
        expected: (usize, usize),
        actual: (usize, usize),
    },
    /// `calib.json` does not parse or does not describe the six cameras.
    Calibration { path: PathBuf, reason: String },
    /// A camera whose intrinsics or rotation cannot be inverted, or holds NaN / infinity.
    SingularCalibration { camera: String, reason: String },
    /// The frame's calibration is not the rig the model was compiled for.
    CalibrationMismatch {
        camera: String,
        largest_difference: f64,
    },
    /// `lidar.bin` is empty.
    EmptySweep { path: PathBuf },
}

impl fmt::Display for FrameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FrameError::Read { path, reason } => write!(f, "{}: {reason}", path.display()),
            FrameError::Image { path, reason } => write!(f, "{}: not a usable image: {reason}", path.display()),
            FrameError::ImageSize { path, expected, actual } => write!(
                f,
                "{}: image is {}x{}, the model takes {}x{}",
                path.display(),
                actual.0,
                actual.1,
                expected.0,
                expected.1
            ),
            FrameError::Calibration { path, reason } => write!(f, "{}: {reason}", path.display()),
            FrameError::SingularCalibration { camera, reason } => {
                write!(f, "calibration of {camera} is unusable: {reason}")
            }
            FrameError::CalibrationMismatch { camera, largest_difference } => write!(
                f,
                "calibration of {camera} differs from the model's rig by up to {largest_difference:.3e} \
                 (the view-transform geometry is compiled in: recompile for this rig)"
            ),
            FrameError::EmptySweep { path } => write!(f, "{}: the sweep is empty", path.display()),
        }
    }
}

impl std::error::Error for FrameError {}

/// One frame in memory.
#[derive(Debug, Clone)]
pub struct RecordedFrame {
    /// The folder name.
    pub name: String,
    pub dir: PathBuf,
    pub calib: Calibration,
    /// RGB8 row-major, one per camera in `CAMERA_NAMES` order.
    pub images: Vec<Vec<u8>>,
    /// The raw `.pcd.bin` bytes (up to the limit the frame was loaded with).
    pub lidar: Vec<u8>,
    /// Bytes of `lidar.bin` past that limit, not read.
    pub lidar_unread: u64,
    /// `gt_bev.png` if present: 200×200 bit masks, row 0 = front.
    pub gt_bev: Option<Vec<u8>>,
}

/// The most bytes read of a `calib.json`: a six-camera calibration is a few kilobytes.
pub const MAX_CALIB_BYTES: u64 = 1 << 20;
/// The most bytes read of a PNG (a 1600 × 900 RGB camera image is about 4 MiB uncompressed).
pub const MAX_PNG_BYTES: u64 = 64 << 20;
/// The most bytes of `lidar.bin` read when the caller gives no capacity: 3.3 M points of
/// 20 bytes, ten times a 10-sweep nuScenes aggregate.
pub const MAX_LIDAR_BYTES: u64 = 64 << 20;

/// Opens `path` only if it is a regular file (a FIFO or a device would block or never end),
/// and reads at most `limit` bytes of it; returns the bytes and how many were left unread.
fn read_bounded(path: &Path, limit: u64) -> Result<(Vec<u8>, u64), FrameError> {
    use std::io::Read;
    let fail = |reason: String| FrameError::Read {
        path: path.to_path_buf(),
        reason,
    };
    let meta = std::fs::metadata(path).map_err(|e| fail(e.to_string()))?;
    if !meta.is_file() {
        return Err(fail("not a regular file".into()));
    }
    let file = std::fs::File::open(path).map_err(|e| fail(e.to_string()))?;
    let mut bytes = Vec::with_capacity(meta.len().min(limit) as usize);
    file.take(limit)
        .read_to_end(&mut bytes)
        .map_err(|e| fail(e.to_string()))?;
    let unread = meta.len().saturating_sub(bytes.len() as u64);
    Ok((bytes, unread))
}

/// [`read_bounded`] for a file that must fit whole: past `limit` is an error, not a cut.
fn read(path: &Path, limit: u64) -> Result<Vec<u8>, FrameError> {
    let (bytes, left) = read_bounded(path, limit)?;
    if left > 0 {
        return Err(FrameError::Read {
            path: path.to_path_buf(),
            reason: format!("larger than the {limit} bytes such a file may have"),
        });
    }
    Ok(bytes)
}

/// Decodes an 8-bit PNG to `(width, height, channels, bytes)` with channels 1 or 3 (alpha
/// dropped).
pub fn decode_png(path: &Path) -> Result<(usize, usize, usize, Vec<u8>), FrameError> {
    decode_png_bytes(path, read(path, MAX_PNG_BYTES)?)
}

/// [`decode_png`] of an image that must be `expected` pixels: the size is checked from the
/// header, before any pixel is decoded or its buffer allocated.
pub fn decode_png_sized(
    path: &Path,
    expected: (usize, usize),
) -> Result<(usize, usize, usize, Vec<u8>), FrameError> {
    decode_png_checked(path, read(path, MAX_PNG_BYTES)?, Some(expected))
}

/// [`decode_png`] of bytes already read (`path` only names them in errors).
pub fn decode_png_bytes(
    path: &Path,
    bytes: Vec<u8>,
) -> Result<(usize, usize, usize, Vec<u8>), FrameError> {
    decode_png_checked(path, bytes, None)
}

fn decode_png_checked(
    path: &Path,
    bytes: Vec<u8>,
    expected: Option<(usize, usize)>,
) -> Result<(usize, usize, usize, Vec<u8>), FrameError> {
    let bad = |reason: String| FrameError::Image {
        path: path.to_path_buf(),
        reason,
    };
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::EXPAND);
    let mut reader = decoder.read_info().map_err(|e| bad(e.to_string()))?;
    let (w, h) = (reader.info().width as usize, reader.info().height as usize);
    if w == 0 || h == 0 || w > 8192 || h > 8192 {
        return Err(bad(format!("size {w}x{h} is out of range")));
    }
    if let Some(expected) = expected.filter(|&e| e != (w, h)) {
        return Err(FrameError::ImageSize {
            path: path.to_path_buf(),
            expected,
            actual: (w, h),
        });
    }
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| bad(e.to_string()))?;
    if info.bit_depth != png::BitDepth::Eight {
        return Err(bad(format!(
            "{:?}-bit samples (8-bit only)",
            info.bit_depth
        )));
    }
    buf.truncate(info.buffer_size());
    let (channels, data) = match info.color_type {
        png::ColorType::Rgb => (3, buf),
        png::ColorType::Grayscale => (1, buf),
        png::ColorType::Rgba => (
            3,
            buf.chunks_exact(4)
                .flat_map(|p| [p[0], p[1], p[2]])
                .collect(),
        ),
        png::ColorType::GrayscaleAlpha => (1, buf.chunks_exact(2).map(|p| p[0]).collect()),
        other => return Err(bad(format!("colour type {other:?}"))),
    };
    Ok((w, h, channels, data))
}

/// Parses and checks `calib.json`: six cameras in BEVFusion's order, finite numbers, invertible
/// intrinsics and orthonormal rotations.
pub fn parse_calibration(path: &Path, bytes: &[u8]) -> Result<Calibration, FrameError> {
    let calib: Calibration =
        serde_json::from_slice(bytes).map_err(|e| FrameError::Calibration {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
    let names: Vec<&str> = calib.cameras.iter().map(|c| c.name.as_str()).collect();
    if names != CAMERA_NAMES {
        return Err(FrameError::Calibration {
            path: path.to_path_buf(),
            reason: format!("cameras {names:?}, expected {CAMERA_NAMES:?}"),
        });
    }
    for cam in &calib.cameras {
        let singular = |reason: &str| FrameError::SingularCalibration {
            camera: cam.name.clone(),
            reason: reason.to_string(),
        };
        let k = cam.intrinsics;
        let r = cam.camera_to_lidar.rotation;
        let all = k
            .iter()
            .chain(r.iter())
            .flatten()
            .chain(cam.camera_to_lidar.translation.iter());
        if all.clone().any(|v| !v.is_finite()) {
            return Err(singular("NaN or infinite entries"));
        }
        let det3 = |m: [[f64; 3]; 3]| {
            m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
                - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
        };
        if det3(k).abs() < 1e-9 || k[2] != [0.0, 0.0, 1.0] {
            return Err(singular(
                "the intrinsics are not an invertible pinhole matrix",
            ));
        }
        // R·Rᵀ = I to 1e-6.
        for i in 0..3 {
            for j in 0..3 {
                let dot: f64 = (0..3).map(|t| r[i][t] * r[j][t]).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                if (dot - want).abs() > 1e-6 {
                    return Err(singular("the camera-to-LiDAR rotation is not a rotation"));
                }
            }
        }
    }
    Ok(calib)
}

/// Loads the frame in `dir`. `image_size` checks every camera against the model's size.
/// `lidar.bin` is read up to [`MAX_LIDAR_BYTES`].
pub fn load(dir: &Path, image_size: Option<(usize, usize)>) -> Result<RecordedFrame, FrameError> {
    load_bounded(dir, image_size, MAX_LIDAR_BYTES)
}

/// [`load`] reading at most `lidar_bytes` of `lidar.bin` (what the model's input holds); the
/// rest is counted in [`RecordedFrame::lidar_unread`], not read.
pub fn load_bounded(
    dir: &Path,
    image_size: Option<(usize, usize)>,
    lidar_bytes: u64,
) -> Result<RecordedFrame, FrameError> {
    let calib_path = dir.join("calib.json");
    let calib = parse_calibration(&calib_path, &read(&calib_path, MAX_CALIB_BYTES)?)?;
    let expected = image_size.unwrap_or((calib.image_width, calib.image_height));
    let mut images = Vec::with_capacity(6);
    for name in CAMERA_NAMES {
        let path = dir.join(format!("{name}.png"));
        let (_, _, channels, data) = decode_png_sized(&path, expected)?;
        if channels != 3 {
            return Err(FrameError::Image {
                path,
                reason: "grayscale (RGB expected)".into(),
            });
        }
        images.push(data);
    }
    let lidar_path = dir.join("lidar.bin");
    let (lidar, lidar_unread) = read_bounded(&lidar_path, lidar_bytes)?;
    if lidar.is_empty() && lidar_unread == 0 {
        return Err(FrameError::EmptySweep { path: lidar_path });
    }
    let gt_path = dir.join("gt_bev.png");
    let gt_bev = if gt_path.exists() {
        let (w, h, channels, data) =
            decode_png_sized(&gt_path, (200, 200)).map_err(|e| match e {
                FrameError::ImageSize { path, actual, .. } => FrameError::Image {
                    path,
                    reason: format!(
                        "ground truth is {}x{}, expected 200x200 gray",
                        actual.0, actual.1
                    ),
                },
                other => other,
            })?;
        if channels != 1 {
            return Err(FrameError::Image {
                path: gt_path,
                reason: format!("ground truth is {w}x{h}x{channels}, expected 200x200 gray"),
            });
        }
        Some(data)
    } else {
        None
    };
    Ok(RecordedFrame {
        name: dir.file_name().map_or_else(
            || dir.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        ),
        dir: dir.to_path_buf(),
        calib,
        images,
        lidar,
        lidar_unread,
        gt_bev,
    })
}

/// The frame folders under `paths`: a path holding `calib.json` is a frame; any other folder
/// contributes its sub-folders that are frames or look like one (`frame_*`), sorted by name.
/// Every path named accounts for at least one entry: one that is not a folder, cannot be listed
/// or holds no frame is itself listed, so that loading it reports why (a missing `calib.json`,
/// a dangling symlink, a loop) instead of the path vanishing from the batch.
pub fn list(paths: &[PathBuf]) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for p in paths {
        if p.join("calib.json").exists() || !p.is_dir() {
            out.push(p.clone());
            continue;
        }
        let Ok(entries) = std::fs::read_dir(p) else {
            out.push(p.clone());
            continue;
        };
        let mut subs: Vec<PathBuf> = entries
            .flatten()
            .map(|e| e.path())
            .filter(|d| {
                d.is_dir()
                    && (d.join("calib.json").exists()
                        || d.file_name()
                            .is_some_and(|n| n.to_string_lossy().starts_with("frame_")))
            })
            .collect();
        if subs.is_empty() {
            out.push(p.clone());
            continue;
        }
        subs.sort();
        out.extend(subs);
    }
    out
}

/// The images as the camera encoder's f32 input, NCHW `[6, 3, H, W]`:
/// `(pixel / 255 − mean[c]) / std[c]`, plus `noise·N(0, 1)` per value when `noise > 0`
/// (the paper's robustness sweep adds it to the normalized images), and zeros for the cameras in
/// `dropped` (a camera that delivered nothing: the normalized image is all zero).
pub fn normalize(
    images: &[Vec<u8>],
    width: usize,
    height: usize,
    mean: [f32; 3],
    std: [f32; 3],
    noise: Option<(f32, &mut crate::synth::rng::Rng)>,
    dropped: &[usize],
) -> Vec<f32> {
    let plane = width * height;
    let mut out = vec![0.0f32; images.len() * 3 * plane];
    for (cam, img) in images.iter().enumerate() {
        if dropped.contains(&cam) {
            continue;
        }
        for c in 0..3 {
            let dst = &mut out[(cam * 3 + c) * plane..(cam * 3 + c + 1) * plane];
            for (i, d) in dst.iter_mut().enumerate() {
                *d = (img[i * 3 + c] as f32 / 255.0 - mean[c]) / std[c];
            }
        }
    }
    if let Some((sigma, rng)) = noise {
        for (k, v) in out.iter_mut().enumerate() {
            if !dropped.contains(&(k / (3 * plane))) {
                *v += sigma * rng.normal() as f32;
            }
        }
    }
    out
}
