//! Whole-model compile from a manifest (TOML) that names the ONNX segments, the way
//! CUDA-BEVFusion splits BEVFusion: the camera encoder (images → depth softmax, context), the
//! LiDAR point net (one PFN layer), and the BEV segment (camera BEV + LiDAR canvas → fuser →
//! encoder → head → probabilities); plus the view-transform grid, the rig calibration and the
//! pillar parameters. The compiler joins them into one `.xam` with the core's voxel-pooling and
//! pillar ops between the segments, calibrated on recorded frames through the f32 pipeline
//! ([`F32Pipeline`], which is also `xalign eval`'s f32 column).
//!
//! Model inputs: `images` int8 `[6, H, W, 3]` (normalized as the manifest says, then quantized),
//! `lidar_bev/points` u8 `[capacity · 20]`, `lidar_bev/used_bytes` i32 `[1]`. Outputs: the
//! probabilities int8 `[1, 200, 200, classes]` (x, y ascending) and the pillar statistics i32
//! `[8]`. A u8 constant `xalign.meta` holds the manifest's metadata as JSON
//! ([`ModelMeta`]) so that one `.xam` is all `xalign run` needs.

use super::builder::{ModelSpec, QuantSpec, TensorSpec};
use super::compile::{
    add_ranges, from_model_layout, lower_into, prepare, to_model_layout, CompileError, Prepared,
    RangeRule,
};
use crate::frames::RecordedFrame;
use crate::int8::bev_pool::OwnedGeometry;
use crate::int8::int8_params;
use crate::int8::pillars::OwnedPillarNet;
use crate::onnx::Graph;
use crate::reference::{self, lss, pillars::PillarNetF32};
use crate::synth::rig::Calibration;
use crate::tensor::{Data, Tensor};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use xalign_core::kernels::pillars::{PaddedPoints, PillarAxis, PillarParams, PillarStats};
use xalign_core::kernels::voxel_pool::geometry::{
    Axis, BevGrid, Binning, DepthBins, FrustumParams,
};
use xalign_core::model::DType;

/// Name of the metadata constant.
pub const META_TENSOR: &str = "xalign.meta";

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelSection {
    name: String,
    classes: Vec<String>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraSection {
    onnx: PathBuf,
    rig: PathBuf,
    image_width: usize,
    image_height: usize,
    mean: [f32; 3],
    std: [f32; 3],
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct ViewSection {
    feature_height: usize,
    feature_width: usize,
    depth: [f64; 3],
    x: [f64; 3],
    y: [f64; 3],
    z: [f64; 3],
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct LidarSection {
    pillar_net: PathBuf,
    x: [f32; 3],
    y: [f32; 3],
    z: [f32; 2],
    intensity_max: f32,
    max_pillars: usize,
    max_points: usize,
    padding: String,
    capacity: usize,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct BevSection {
    onnx: PathBuf,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct CalibrationSection {
    /// Activation ranges from the P-th / (100 − P)-th percentiles (absent: min/max).
    percentile: Option<f64>,
    /// `"mse"`: ranges by least int8 quantization error (not with `percentile`).
    method: Option<String>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct ManifestFile {
    model: ModelSection,
    calibration: Option<CalibrationSection>,
    camera: CameraSection,
    view_transform: ViewSection,
    lidar: LidarSection,
    bev: BevSection,
}

/// What `xalign run` needs besides the graph, stored in the model as `xalign.meta`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelMeta {
    pub name: String,
    pub classes: Vec<String>,
    pub image_width: usize,
    pub image_height: usize,
    pub mean: [f32; 3],
    pub std: [f32; 3],
    /// The rig the view-transform geometry was built for.
    pub rig: Calibration,
    /// Points the LiDAR input holds.
    pub lidar_capacity: usize,
    /// Output grid: cells per side, and `[min, max, step]` in metres (x and y alike).
    pub output_cells: usize,
    pub output_grid: [f64; 3],
}

/// A parsed manifest with its files resolved.
#[derive(Debug, Clone)]
pub struct Manifest {
    file: ManifestFile,
    dir: PathBuf,
    pub rig: Calibration,
}

impl Manifest {
    pub fn load(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let file: ManifestFile =
            toml::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        let dir = path.parent().unwrap_or(Path::new(".")).to_path_buf();
        let rig_path = dir.join(&file.camera.rig);
        let rig_bytes =
            std::fs::read(&rig_path).map_err(|e| format!("{}: {e}", rig_path.display()))?;
        let rig =
            crate::frames::parse_calibration(&rig_path, &rig_bytes).map_err(|e| e.to_string())?;
        if (rig.image_width, rig.image_height)
            != (file.camera.image_width, file.camera.image_height)
        {
            return Err(format!(
                "{}: the rig is for {}x{} images, the manifest says {}x{}",
                path.display(),
                rig.image_width,
                rig.image_height,
                file.camera.image_width,
                file.camera.image_height
            ));
        }
        if !matches!(file.lidar.padding.as_str(), "ignore" | "zero") {
            return Err(format!(
                "{}: lidar.padding is \"ignore\" or \"zero\"",
                path.display()
            ));
        }
        if let Some(p) = file.calibration.as_ref().and_then(|c| c.percentile) {
            if !(50.0..=100.0).contains(&p) {
                return Err(format!(
                    "{}: calibration.percentile {p} is not in 50..=100",
                    path.display()
                ));
            }
        }
        if let Some(c) = &file.calibration {
            match c.method.as_deref() {
                None | Some("minmax") | Some("percentile") => {}
                Some("mse") if c.percentile.is_none() => {}
                Some("mse") => {
                    return Err(format!(
                        "{}: calibration.method \"mse\" takes no percentile",
                        path.display()
                    ))
                }
                Some(m) => {
                    return Err(format!(
                    "{}: calibration.method \"{m}\" is not \"minmax\", \"percentile\" or \"mse\"",
                    path.display()
                ))
                }
            }
        }
        if file.model.classes.is_empty() {
            return Err(format!("{}: model.classes is empty", path.display()));
        }
        Ok(Manifest { file, dir, rig })
    }

    fn path(&self, p: &Path) -> PathBuf {
        self.dir.join(p)
    }

    /// The manifest's activation-range rule (`[calibration] percentile`, else min/max).
    pub fn range_rule(&self) -> RangeRule {
        let c = self.file.calibration.as_ref();
        if c.and_then(|c| c.method.as_deref()) == Some("mse") {
            return RangeRule::Mse;
        }
        match c.and_then(|c| c.percentile) {
            Some(p) => RangeRule::Percentile(p),
            None => RangeRule::MinMax,
        }
    }

    pub fn image_size(&self) -> (usize, usize) {
        (self.file.camera.image_width, self.file.camera.image_height)
    }

    pub fn frustum(&self) -> FrustumParams {
        let v = &self.file.view_transform;
        let axis = |a: [f64; 3]| Axis {
            min: a[0],
            max: a[1],
            step: a[2],
        };
        FrustumParams {
            image_h: self.file.camera.image_height,
            image_w: self.file.camera.image_width,
            feature_h: v.feature_height,
            feature_w: v.feature_width,
            depth: DepthBins {
                start: v.depth[0],
                stop: v.depth[1],
                step: v.depth[2],
            },
            grid: BevGrid {
                x: axis(v.x),
                y: axis(v.y),
                z: axis(v.z),
            },
            binning: Binning::Floor,
        }
    }

    pub fn pillar_params(&self) -> PillarParams {
        let l = &self.file.lidar;
        let axis = |a: [f32; 3]| PillarAxis {
            min: a[0],
            max: a[1],
            step: a[2],
        };
        PillarParams {
            x: axis(l.x),
            y: axis(l.y),
            z_min: l.z[0],
            z_max: l.z[1],
            intensity_max: l.intensity_max,
            max_pillars: l.max_pillars,
            max_points: l.max_points,
            padding: if l.padding == "ignore" {
                PaddedPoints::Ignore
            } else {
                PaddedPoints::ZeroFeatures
            },
        }
    }
}

/// The PFN of `pillar_net.onnx`: one Gemm `[points, 9] → [points, C]` (weights constant, bias
/// optional, `transB` either way) followed by Relu.
fn pillar_net(graph: &Graph) -> Result<PillarNetF32, String> {
    let ops: Vec<&str> = graph.nodes.iter().map(|n| n.op.as_str()).collect();
    if ops != ["Gemm", "Relu"] {
        return Err(format!("pillar net: expected Gemm, Relu; found {ops:?}"));
    }
    let gemm = &graph.nodes[0];
    let weight = graph
        .initializers
        .get(gemm.inputs.get(1).map_or("", |s| s.as_str()))
        .ok_or("pillar net: the Gemm weight is not a constant")?;
    let trans_b = gemm.int("transB", 0).map_err(|e| e.to_string())? == 1;
    let w: Vec<f64> = weight.data.to_f64();
    let (rows, cols) = match weight.shape[..] {
        [r, c] => (r, c),
        _ => return Err("pillar net: the weight is not 2-D".into()),
    };
    let (channels, features) = if trans_b { (rows, cols) } else { (cols, rows) };
    if features != 9 {
        return Err(format!(
            "pillar net: {features} input features, the core decorates 9"
        ));
    }
    let mut weights = vec![0f32; channels * 9];
    for c in 0..channels {
        for f in 0..9 {
            weights[c * 9 + f] = if trans_b {
                w[c * 9 + f]
            } else {
                w[f * channels + c]
            } as f32;
        }
    }
    let bias = match gemm.inputs.get(2).filter(|s| !s.is_empty()) {
        Some(b) => graph
            .initializers
            .get(b)
            .ok_or("pillar net: the Gemm bias is not a constant")?
            .data
            .to_f64()
            .into_iter()
            .map(|v| v as f32)
            .collect(),
        None => vec![0.0; channels],
    };
    if bias.len() != channels {
        return Err("pillar net: bias length".into());
    }
    Ok(PillarNetF32 {
        channels,
        weights,
        bias,
    })
}

/// The f32 model: the ONNX segments on the reference engine, BEVFusion's LSS pooling and the
/// PointPillars stage written independently of the core.
pub struct F32Pipeline {
    pub manifest: Manifest,
    camera: Graph,
    bev: Graph,
    pub pfn: PillarNetF32,
    pub frustum: FrustumParams,
    pub cameras: Vec<xalign_core::kernels::voxel_pool::geometry::Camera>,
    pub pillars: PillarParams,
}

/// One frame through the f32 pipeline: the segment inputs (for calibration) and the result.
pub struct F32Frame {
    pub images: Tensor,
    pub camera_bev: Tensor,
    pub lidar_bev: Tensor,
    /// `[1, classes, 200, 200]`.
    pub probs: Tensor,
    pub stats: PillarStats,
}

impl F32Pipeline {
    pub fn new(manifest: Manifest) -> Result<Self, String> {
        let load = |p: &Path| crate::onnx::load_file(&manifest.path(p)).map_err(|e| e.to_string());
        let camera = load(&manifest.file.camera.onnx)?;
        let bev = load(&manifest.file.bev.onnx)?;
        let pfn = pillar_net(&load(&manifest.file.lidar.pillar_net)?)?;
        let frustum = manifest.frustum();
        let cameras = manifest.rig.geometry_cameras();
        let pillars = manifest.pillar_params();
        Ok(F32Pipeline {
            camera,
            bev,
            pfn,
            frustum,
            cameras,
            pillars,
            manifest,
        })
    }

    /// The normalized camera input `[6, 3, H, W]`.
    pub fn images(
        &self,
        frame: &RecordedFrame,
        noise: Option<(f32, &mut crate::synth::rng::Rng)>,
        dropped: &[usize],
    ) -> Tensor {
        let (w, h) = self.manifest.image_size();
        let c = &self.manifest.file.camera;
        Tensor {
            shape: vec![frame.images.len(), 3, h, w],
            data: Data::F32(crate::frames::normalize(
                &frame.images,
                w,
                h,
                c.mean,
                c.std,
                noise,
                dropped,
            )),
        }
    }

    /// Runs the f32 model on `images` (from [`F32Pipeline::images`]) and the sweep bytes.
    pub fn run(&self, images: Tensor, lidar: &[u8]) -> Result<F32Frame, String> {
        let outs = reference::run(&self.camera, &[("images".to_string(), images.clone())])
            .map_err(|e| e.to_string())?;
        let [depth, context] = &outs[..] else {
            return Err("the camera segment must have two outputs (depth, context)".into());
        };
        let (camera_bev, lidar_bev, stats) = self.sensors(depth, context, lidar)?;
        let probs = self.run_bev(&self.bev, &camera_bev, &lidar_bev)?;
        Ok(F32Frame {
            images,
            camera_bev,
            lidar_bev,
            probs,
            stats,
        })
    }

    /// The BEV segment `graph` (this pipeline's, or its prepared form) on the two BEV maps.
    fn run_bev(
        &self,
        graph: &Graph,
        camera_bev: &Tensor,
        lidar_bev: &Tensor,
    ) -> Result<Tensor, String> {
        let outs =
            reference::run(graph, &bev_inputs(camera_bev, lidar_bev)).map_err(|e| e.to_string())?;
        outs.into_iter()
            .next()
            .ok_or_else(|| "the BEV segment has no output".to_string())
    }

    /// Between the segments: BEVFusion's LSS pooling of the camera outputs and the PointPillars
    /// stage on the sweep bytes, as the BEV segment's inputs `(camera_bev, lidar_bev)`.
    pub fn sensors(
        &self,
        depth: &Tensor,
        context: &Tensor,
        lidar: &[u8],
    ) -> Result<(Tensor, Tensor, PillarStats), String> {
        let (ds, cs) = (&depth.shape, &context.shape);
        if ds.len() != 4 || cs.len() != 4 || ds[0] != cs[0] || ds[2..] != cs[2..] {
            return Err(format!("camera outputs {ds:?} and {cs:?} do not line up"));
        }
        let ch = cs[1];
        // The pooling reads NHWC, as the core does.
        let depth_v = to_model_layout(depth.as_f32().ok_or("depth is not f32")?, ds);
        let context_v = to_model_layout(context.as_f32().ok_or("context is not f32")?, cs);
        let bev = lss::bev_pool(&self.frustum, &self.cameras, &depth_v, &context_v, ch)
            .map_err(|e| e.to_string())?;
        let ([nx, ny, nz], _) = lss::sizes(&self.frustum).map_err(|e| e.to_string())?;
        let camera_bev = from_model_layout(&bev, &[1, nx, ny, nz * ch]);
        let capacity =
            self.manifest.file.lidar.capacity * xalign_core::kernels::pillars::POINT_BYTES;
        let (canvas, stats) = reference::pillars::pillars_f32(
            &self.pillars,
            &self.pfn,
            &lidar[..lidar.len().min(capacity)],
        );
        let (px, py) = (
            xalign_core::kernels::pillars::PillarAxis::cells(
                &self.pillars.x,
                xalign_core::error::GridAxis::X,
            )
            .map_err(|e| e.to_string())?,
            xalign_core::kernels::pillars::PillarAxis::cells(
                &self.pillars.y,
                xalign_core::error::GridAxis::Y,
            )
            .map_err(|e| e.to_string())?,
        );
        let lidar_bev = from_model_layout(&canvas, &[1, px, py, self.pfn.channels]);
        Ok((camera_bev, lidar_bev, stats))
    }
}

fn bev_inputs(camera_bev: &Tensor, lidar_bev: &Tensor) -> Vec<(String, Tensor)> {
    vec![
        ("camera_bev".to_string(), camera_bev.clone()),
        ("lidar_bev".to_string(), lidar_bev.clone()),
    ]
}

/// Compiles the manifest's model, calibrated on `frames` (min/max over them); `progress` is
/// called after each frame's f32 pass.
pub fn compile_manifest(
    pipeline: &F32Pipeline,
    frames: &[RecordedFrame],
    rule: RangeRule,
    mut progress: impl FnMut(usize),
) -> Result<super::compile::Compiled, CompileError> {
    if frames.is_empty() {
        return Err(CompileError::Failed(
            "compile needs at least one calibration frame".into(),
        ));
    }
    // One f32 pass per frame, on the prepared (folded) segments, whose every value is
    // calibrated as it is computed: the camera segment, the view transform and pillars between
    // the segments, then the BEV segment. Each segment is prepared on the first frame's shapes.
    let mut cam: Option<Prepared> = None;
    let mut bev: Option<Prepared> = None;
    let mut cam_ranges = HashMap::new();
    let mut bev_ranges = HashMap::new();
    for (k, f) in frames.iter().enumerate() {
        let cam_in = vec![("images".to_string(), pipeline.images(f, None, &[]))];
        let cam_p = match cam {
            Some(ref p) => p,
            None => cam.insert(prepare(&pipeline.camera, &cam_in)?),
        };
        let values = reference::run_all(&cam_p.graph, &cam_in)?;
        let out = |i: usize| {
            cam_p
                .graph
                .outputs
                .get(i)
                .and_then(|o| values.get(&o.name))
                .ok_or_else(|| {
                    CompileError::Failed(
                        "the camera segment must have two outputs (depth, context)".into(),
                    )
                })
        };
        let (camera_bev, lidar_bev, _) = pipeline.sensors(out(0)?, out(1)?, &f.lidar)?;
        add_ranges(&mut cam_ranges, values, &cam_in, rule);
        let bev_in = bev_inputs(&camera_bev, &lidar_bev);
        let bev_p = match bev {
            Some(ref p) => p,
            None => bev.insert(prepare(&pipeline.bev, &bev_in)?),
        };
        let values = reference::run_all(&bev_p.graph, &bev_in)?;
        add_ranges(&mut bev_ranges, values, &bev_in, rule);
        progress(k + 1);
    }
    let (Some(cam), Some(bev)) = (cam, bev) else {
        return Err(CompileError::Failed(
            "compile needs at least one calibration frame".into(),
        ));
    };
    let range = |name: &str| bev_ranges.get(name).copied().unwrap_or((0.0, 0.0));

    // Camera encoder.
    let (mut spec, cam_low) = lower_into(ModelSpec::default(), &cam, cam_ranges, &HashMap::new())?;
    let [depth, context] = cam_low.outputs[..] else {
        return Err(CompileError::Failed(
            "the camera segment must output (depth, context)".into(),
        ));
    };
    // The depth softmax writes u8 (TFLite's uint8 softmax) for voxel pooling.
    let softmax_made_it = spec
        .nodes
        .iter()
        .any(|n| n.output == depth && n.op == xalign_core::model::Op::Softmax);
    if !softmax_made_it {
        return Err(CompileError::Failed(
            "the camera segment's first output must be a Softmax over the depth bins".into(),
        ));
    }
    spec.tensors[depth].dtype = DType::U8;
    spec.tensors[depth].quant = QuantSpec::PerTensor(1.0 / 256.0, 0);

    // View transform.
    let mut frustum = pipeline.frustum;
    let dd = &spec.tensors[depth].dims;
    if dd.len() != 4 || (dd[1], dd[2]) != (frustum.feature_h, frustum.feature_w) {
        return Err(CompileError::Failed(format!(
            "camera features are {:?} (NHWC), the manifest says {}x{}",
            dd, frustum.feature_h, frustum.feature_w
        )));
    }
    frustum.feature_h = dd[1];
    let geometry = OwnedGeometry::build(frustum, &pipeline.cameras)
        .map_err(|e| CompileError::Failed(e.to_string()))?;
    let (lo, hi) = range("camera_bev");
    let camera_bev = super::sensors::add_voxel_pool(
        &mut spec,
        &geometry,
        depth,
        context,
        "camera_bev",
        int8_params(lo, hi),
    )?;

    // LiDAR pillars.
    let (lo, hi) = range("lidar_bev");
    let canvas_q = int8_params(lo.min(0.0), hi);
    let net = OwnedPillarNet::quantize(&pipeline.pillars, &pipeline.pfn, canvas_q.0, canvas_q.1)
        .map_err(|e| CompileError::Failed(e.to_string()))?;
    let io = super::sensors::add_pillars(
        &mut spec,
        &pipeline.pillars,
        &net,
        pipeline.manifest.file.lidar.capacity,
        "lidar_bev",
    )?;
    spec.inputs.push(io.points);
    spec.inputs.push(io.used_bytes);

    // BEV segment.
    let bound: HashMap<String, usize> = [
        ("camera_bev".to_string(), camera_bev),
        ("lidar_bev".to_string(), io.canvas),
    ]
    .into();
    let (mut spec, bev_low) = lower_into(spec, &bev, bev_ranges, &bound)?;
    let [probs] = bev_low.outputs[..] else {
        return Err(CompileError::Failed(
            "the BEV segment must have one output".into(),
        ));
    };
    spec.outputs = vec![probs, io.stats];
    let dims = spec.tensors[probs].dims.clone();
    if dims.len() != 4
        || dims[1] != dims[2]
        || dims[3] != pipeline.manifest.file.model.classes.len()
    {
        return Err(CompileError::Failed(format!(
            "the output is {dims:?} (NHWC); expected square, one channel per class"
        )));
    }
    let meta = ModelMeta {
        name: pipeline.manifest.file.model.name.clone(),
        classes: pipeline.manifest.file.model.classes.clone(),
        image_width: pipeline.manifest.file.camera.image_width,
        image_height: pipeline.manifest.file.camera.image_height,
        mean: pipeline.manifest.file.camera.mean,
        std: pipeline.manifest.file.camera.std,
        rig: pipeline.manifest.rig.clone(),
        lidar_capacity: pipeline.manifest.file.lidar.capacity,
        output_cells: dims[1],
        output_grid: {
            let x = pipeline.manifest.file.view_transform.x;
            [x[0], x[1], (x[1] - x[0]) / dims[1] as f64]
        },
    };
    let json = serde_json::to_vec(&meta).map_err(|e| CompileError::Failed(e.to_string()))?;
    spec.add(TensorSpec {
        name: META_TENSOR.to_string(),
        dtype: DType::U8,
        dims: vec![json.len()],
        quant: QuantSpec::None,
        data: Some(json),
    });
    let mut ranges = cam_low.ranges;
    ranges.extend(bev_low.ranges);
    let (bytes, plan) = spec.write()?;
    super::compile::check_written(&bytes)?;
    // The class probabilities and the pillar statistics, both in the model's layout as the
    // runner reads them.
    let output_shapes = vec![None; spec.outputs.len()];
    Ok(super::compile::Compiled {
        bytes,
        spec,
        plan,
        ranges,
        output_shapes,
    })
}

/// Reads `xalign.meta` from a parsed model.
pub fn read_meta(model: &xalign_core::model::Model<'_>) -> Result<ModelMeta, String> {
    for i in 0..model.header().tensor_count {
        if model.tensor_name(i) == META_TENSOR {
            let bytes = model
                .constant_data(i)
                .ok_or_else(|| format!("{META_TENSOR} is not a constant"))?;
            return serde_json::from_slice(bytes).map_err(|e| format!("{META_TENSOR}: {e}"));
        }
    }
    Err(format!(
        "the model has no {META_TENSOR} (compile it from a manifest)"
    ))
}
