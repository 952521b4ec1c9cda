//! The main job's commands over recorded frames: `xalign run` (BEV PNG + JSON line per frame,
//! bad frames reported and skipped), `xalign eval` (BEVFusion's IoU protocol, int8 next to f32,
//! a camera-noise sweep and camera dropout) and `xalign demo` (synthesize, run the shipped model,
//! report mIoU and latency).

use crate::frames::{self, RecordedFrame};
use crate::outputs::{self, Existing, OutputDir, OutputError};
use crate::runner::RunnerError;
use crate::runner::{bev_picture, gt_model_order, load_model, FrameResult, Int8Runner, IouMeter};
use crate::synth::rig::CAMERA_NAMES;
use crate::synth::rng::Rng;
use crate::xam::builder::ArenaAllocError;
use crate::xam::manifest::{F32Pipeline, Manifest};
use serde_json::json;
use std::path::{Path, PathBuf};
use xalign_core::model::Model;

/// Why `run`, `eval` or `profile` could not start (a frame's own failure is reported in its
/// line or the skipped list instead, and the batch goes on).
#[derive(Debug)]
pub enum AppError {
    /// The model file, its metadata or its arena.
    Runner(RunnerError),
    /// The arena could not be allocated.
    Arena(ArenaAllocError),
    /// The output folder.
    Output(OutputError),
    /// The manifest or the f32 pipeline it names (`eval --manifest`).
    Manifest(String),
    /// A frame `profile` needs could not be read.
    Frame(crate::frames::FrameError),
    /// `eval` found no frame it could score: `skipped` say why each was left out.
    NothingToEvaluate { skipped: Vec<(String, String)> },
}

impl std::fmt::Display for AppError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            AppError::Runner(e) => write!(f, "{e}"),
            AppError::Arena(e) => write!(f, "{e}"),
            AppError::Output(e) => write!(f, "{e}"),
            AppError::Manifest(e) => write!(f, "{e}"),
            AppError::Frame(e) => write!(f, "{e}"),
            AppError::NothingToEvaluate { skipped } => {
                write!(f, "no frame with ground truth could be evaluated")?;
                for (frame, why) in skipped {
                    write!(f, "\n  skipped {frame}: {why}")?;
                }
                Ok(())
            }
        }
    }
}

impl std::error::Error for AppError {}

impl From<RunnerError> for AppError {
    fn from(e: RunnerError) -> Self {
        AppError::Runner(e)
    }
}

impl From<xalign_core::model::ModelError> for AppError {
    fn from(e: xalign_core::model::ModelError) -> Self {
        AppError::Runner(RunnerError::Core(e))
    }
}

impl From<ArenaAllocError> for AppError {
    fn from(e: ArenaAllocError) -> Self {
        AppError::Arena(e)
    }
}

impl From<OutputError> for AppError {
    fn from(e: OutputError) -> Self {
        AppError::Output(e)
    }
}

impl From<AppError> for String {
    fn from(e: AppError) -> Self {
        e.to_string()
    }
}

/// The model `xalign demo` runs, built into the binary so the demo needs no files.
pub const DEMO_MODEL: &[u8] = include_bytes!("../../weights/all/model.xam");
pub const DEMO_MODEL_NAME: &str =
    "weights/all/model.xam (X-Align-Tiny, X-Align_all: self-attention fuser)";

/// What `run` did.
#[derive(Debug, Clone, Default)]
pub struct RunSummary {
    pub ok: usize,
    /// Ran, with warnings (partial LiDAR record, NaN points, points past capacity).
    pub degraded: Vec<(String, Vec<String>)>,
    /// Could not run, or its outputs could not be written: `(frame, reason)`.
    pub failed: Vec<(String, String)>,
    /// Skipped because a resumed run had already finished them.
    pub resumed: usize,
    /// Invoke times (ms) of the frames that ran.
    pub invoke_ms: Vec<f64>,
    pub iou: Option<IouMeter>,
}

impl RunSummary {
    pub fn all_good(&self) -> bool {
        self.degraded.is_empty() && self.failed.is_empty()
    }
}

pub fn median(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        (s[n / 2 - 1] + s[n / 2]) / 2.0
    }
}

fn warnings(r: &FrameResult) -> Vec<String> {
    let l = &r.lidar;
    let mut w = Vec::new();
    if l.trailing_bytes > 0 {
        w.push(format!(
            "lidar.bin ends in a partial record ({} bytes ignored)",
            l.trailing_bytes
        ));
    }
    if l.non_finite > 0 {
        w.push(format!(
            "{} LiDAR points with NaN or infinite values dropped",
            l.non_finite
        ));
    }
    if l.points > 0 && l.kept == 0 {
        w.push(format!(
            "none of the sweep's {} LiDAR points fell inside the model's grid: the LiDAR branch \
             saw an empty sweep",
            l.points
        ));
    }
    if l.over_capacity > 0 {
        w.push(format!(
            "{} LiDAR points past the model's capacity dropped",
            l.over_capacity
        ));
    }
    w
}

fn class_summary(meta: &crate::xam::manifest::ModelMeta, probs: &[f32]) -> serde_json::Value {
    let k = meta.classes.len();
    let cell_area = meta.output_grid[2] * meta.output_grid[2];
    let mut out = serde_json::Map::new();
    for (c, name) in meta.classes.iter().enumerate() {
        let vals = probs.iter().skip(c).step_by(k);
        let (mut sum, mut max, mut on) = (0.0f64, 0.0f32, 0usize);
        for &p in vals {
            sum += p as f64;
            max = max.max(p);
            on += (p >= 0.5) as usize;
        }
        let n = (probs.len() / k).max(1);
        out.insert(
            name.clone(),
            json!({"mean": (sum / n as f64 * 1e4).round() / 1e4, "max": max, "area_m2": on as f64 * cell_area}),
        );
    }
    out.into()
}

/// `xalign run`: every frame under `frames` through the model; `OUT/<name>.png` and one line
/// of `OUT/results.jsonl` per frame (names and writes as in [`crate::outputs`]). Bad frames, and
/// frames whose outputs cannot be written, are reported on `log` and counted as failed; the
/// batch goes on. `existing` says what to do with an `OUT` that already holds a run.
pub fn run(
    model_path: &Path,
    frame_paths: &[PathBuf],
    out: &Path,
    existing: Existing,
    log: &mut dyn FnMut(&str),
    progress: &dyn Fn(),
) -> Result<RunSummary, AppError> {
    let (model_bytes, arena_len) = load_model(model_path)?;
    let model = Model::parse(model_bytes.as_slice())?;
    let mut arena = crate::xam::builder::AlignedBytes::try_zeroed(arena_len)?;
    let mut runner = Int8Runner::new(model, arena.as_mut_slice())?;
    let mut outdir = OutputDir::open(out, existing)?;
    let size = (runner.meta.image_width, runner.meta.image_height);
    let cells = runner.meta.output_cells;
    let classes = runner.meta.classes.len();
    let mut summary = RunSummary::default();
    let mut meter = IouMeter::new(classes);
    let dirs = frames::list(frame_paths);
    for (dir, name) in dirs.iter().zip(outputs::names(&dirs)) {
        if outdir.is_done(dir) {
            summary.resumed += 1;
            progress();
            continue;
        }
        let loaded = frames::load_bounded(dir, Some(size), runner.lidar_bytes())
            .map_err(|e| e.to_string())
            .and_then(|f| {
                runner.check_frame(&f).map_err(|e| e.to_string())?;
                Ok(f)
            });
        let result = loaded.and_then(|f| {
            runner
                .run(&f, None, &[])
                .map(|r| (f, r))
                .map_err(|e| e.to_string())
        });
        let written = result.and_then(|(frame, r)| {
            let mut warn = warnings(&r);
            let gt = frame.gt_bev.as_ref().and_then(|g| gt_model_order(g, cells));
            if frame.gt_bev.is_some() && gt.is_none() {
                warn.push(format!(
                    "gt_bev.png is not on the model's {cells}x{cells} grid: not scored"
                ));
            }
            let (w, h, rgb) = bev_picture(&r.probs, classes, cells, gt.as_deref());
            let png = crate::synth::encode_png(w, h, 3, &rgb).map_err(|e| e.to_string())?;
            let png_path = outdir.png_path(&name);
            outputs::write_atomic(&png_path, &png)
                .map_err(|e| format!("writing {}: {e}", png_path.display()))?;
            Ok((frame, r, warn, gt))
        });
        // The frame's line first; the summary and the IoU count the frame only once its line
        // is written (a lost line makes the frame a failure, whatever it was).
        let line = match &written {
            Err(reason) => {
                json!({"frame": name, "path": outputs::frame_key(dir), "status": "error", "error": reason})
            }
            Ok((_, r, warn, gt)) => {
                let frame_iou = gt.as_ref().map(|g| {
                    let mut one = IouMeter::new(classes);
                    one.add(&r.probs, g);
                    one.miou() * 100.0
                });
                json!({
                    "frame": name,
                    "path": outputs::frame_key(dir),
                    "status": if warn.is_empty() { "ok" } else { "degraded" },
                    "warnings": warn,
                    "timing_ms": {"prepare": r.prepare_ms, "invoke": r.invoke_ms},
                    "lidar": r.lidar,
                    "classes": class_summary(&runner.meta, &r.probs),
                    "miou": frame_iou,
                })
            }
        };
        let lined = outdir
            .line(&line)
            .map_err(|e| format!("writing {}: {e}", outdir.results_path().display()));
        match written.and_then(|frame| lined.map(|()| frame)) {
            Err(reason) => {
                log(&format!("frame {name}: {reason}"));
                summary.failed.push((name.clone(), reason));
            }
            Ok((_, r, warn, gt)) => {
                for w in &warn {
                    log(&format!("frame {name}: {w}"));
                }
                if let Some(g) = &gt {
                    meter.add(&r.probs, g);
                }
                summary.invoke_ms.push(r.invoke_ms);
                if warn.is_empty() {
                    summary.ok += 1;
                } else {
                    summary.degraded.push((name.clone(), warn));
                }
            }
        }
        progress();
    }
    if meter.frames > 0 {
        summary.iou = Some(meter);
    }
    Ok(summary)
}

/// One row of the eval table.
#[derive(Debug, Clone)]
pub struct EvalRow {
    pub label: String,
    pub sigma: f32,
    pub dropped: Vec<usize>,
    pub int8: IouMeter,
    pub f32: Option<IouMeter>,
}

/// `xalign eval` options.
pub struct EvalOptions {
    pub sigmas: Vec<f32>,
    /// Camera sets to drop, each its own row.
    pub dropouts: Vec<Vec<usize>>,
    /// Run the f32 pipeline too (needs the manifest).
    pub manifest: Option<PathBuf>,
    /// Run f32 only on the clean row (the noise / dropout rows int8 only): the f32 reference
    /// engine is slow.
    pub f32_clean_only: bool,
    pub seed: u64,
}

pub struct EvalReport {
    pub rows: Vec<EvalRow>,
    pub classes: Vec<String>,
    pub frames: usize,
    pub skipped: Vec<(String, String)>,
    pub invoke_ms: Vec<f64>,
    pub model: String,
}

pub fn eval(
    model_path: &Path,
    frame_paths: &[PathBuf],
    opt: &EvalOptions,
    progress: &dyn Fn(usize, usize),
) -> Result<EvalReport, AppError> {
    let (model_bytes, arena_len) = load_model(model_path)?;
    let model = Model::parse(model_bytes.as_slice())?;
    let mut arena = crate::xam::builder::AlignedBytes::try_zeroed(arena_len)?;
    let mut runner = Int8Runner::new(model, arena.as_mut_slice())?;
    let pipeline = match &opt.manifest {
        Some(m) => Some(
            Manifest::load(m)
                .and_then(F32Pipeline::new)
                .map_err(AppError::Manifest)?,
        ),
        None => None,
    };
    let classes = runner.meta.classes.clone();
    let cells = runner.meta.output_cells;
    let mut rows: Vec<EvalRow> = Vec::new();
    let mut push = |label: String, sigma: f32, dropped: Vec<usize>, f32_on: bool| {
        rows.push(EvalRow {
            label,
            sigma,
            dropped,
            int8: IouMeter::new(classes.len()),
            f32: f32_on.then(|| IouMeter::new(classes.len())),
        })
    };
    for &s in &opt.sigmas {
        let clean = s == 0.0;
        push(
            format!("noise σ={s}"),
            s,
            vec![],
            pipeline.is_some() && (clean || !opt.f32_clean_only),
        );
    }
    for d in &opt.dropouts {
        let names: Vec<&str> = d
            .iter()
            .map(|&k| CAMERA_NAMES.get(k).copied().unwrap_or("?"))
            .collect();
        let label = if d.len() == 6 {
            "all cameras dropped".to_string()
        } else {
            format!("dropped {}", names.join("+"))
        };
        push(
            label,
            0.0,
            d.clone(),
            pipeline.is_some() && !opt.f32_clean_only,
        );
    }
    let dirs = frames::list(frame_paths);
    let size = (runner.meta.image_width, runner.meta.image_height);
    let mut skipped = Vec::new();
    let mut invoke_ms = Vec::new();
    let mut used = 0;
    for (k, dir) in dirs.iter().enumerate() {
        let name = dir.display().to_string();
        let frame: RecordedFrame = match frames::load_bounded(dir, Some(size), runner.lidar_bytes())
        {
            Ok(f) if f.gt_bev.is_some() => f,
            Ok(_) => {
                skipped.push((name, "no gt_bev.png".into()));
                continue;
            }
            Err(e) => {
                skipped.push((name, e.to_string()));
                continue;
            }
        };
        if let Err(e) = runner.check_frame(&frame) {
            skipped.push((name, e.to_string()));
            continue;
        }
        let Some(gt) = gt_model_order(frame.gt_bev.as_deref().unwrap_or(&[]), cells) else {
            skipped.push((
                name,
                format!("gt_bev.png is not on the model's {cells}x{cells} grid"),
            ));
            continue;
        };
        // Every row of the frame first, then into the meters: a frame that fails in one row
        // (an invoke error, the f32 engine's memory limit) is skipped whole, by name.
        let mut scored: Vec<(Vec<f32>, Option<Vec<f32>>)> = Vec::with_capacity(rows.len());
        let mut failure = None;
        for (r, row) in rows.iter().enumerate() {
            // The same noise for int8 and f32, different per frame and row.
            let stream = (opt.seed ^ (k as u64) << 8) ^ r as u64;
            let mut rng = Rng::for_frame(stream, 1);
            let noise = (row.sigma > 0.0).then_some(row.sigma);
            let res = match runner.run(&frame, noise.map(|s| (s, &mut rng)), &row.dropped) {
                Ok(res) => res,
                Err(e) => {
                    failure = Some(format!("{}: int8: {e}", row.label));
                    break;
                }
            };
            if r == 0 {
                invoke_ms.push(res.invoke_ms);
            }
            let mut f32_probs = None;
            if let (Some(_), Some(p)) = (row.f32.as_ref(), pipeline.as_ref()) {
                let mut rng = Rng::for_frame(stream, 2);
                let images = p.images(&frame, noise.map(|s| (s, &mut rng)), &row.dropped);
                let out = match p.run(images, &frame.lidar) {
                    Ok(out) => out,
                    Err(e) => {
                        failure = Some(format!("{}: f32: {e}", row.label));
                        break;
                    }
                };
                // [1, classes, cells, cells] → (ix, iy, class), the int8 output's order.
                let Some(probs) = out.probs.as_f32() else {
                    failure = Some(format!("{}: f32: probabilities are not f32", row.label));
                    break;
                };
                f32_probs = Some(crate::xam::compile::to_model_layout(
                    probs,
                    &out.probs.shape,
                ));
            }
            scored.push((res.probs, f32_probs));
        }
        if let Some(why) = failure {
            skipped.push((name, why));
            continue;
        }
        for (row, (int8, f32_probs)) in rows.iter_mut().zip(&scored) {
            row.int8.add(int8, &gt);
            if let (Some(meter), Some(p)) = (row.f32.as_mut(), f32_probs) {
                meter.add(p, &gt);
            }
        }
        used += 1;
        progress(k + 1, dirs.len());
    }
    if used == 0 {
        return Err(AppError::NothingToEvaluate { skipped });
    }
    Ok(EvalReport {
        rows,
        classes,
        frames: used,
        skipped,
        invoke_ms,
        model: runner.meta.name.clone(),
    })
}

impl EvalReport {
    pub fn table(&self) -> String {
        let mut s = format!(
            "{} on {} frames (BEVFusion protocol: best IoU over thresholds 0.35..0.65 per class)\n",
            self.model, self.frames
        );
        let short: Vec<String> = self
            .classes
            .iter()
            .map(|c| c.chars().take(9).collect())
            .collect();
        s += &format!("{:<26} {:>6} {:>6}", "setting", "int8", "f32");
        for c in &short {
            s += &format!(" {c:>9}");
        }
        s += "\n";
        for row in &self.rows {
            let f = row
                .f32
                .as_ref()
                .map_or("-".to_string(), |m| format!("{:.1}", m.miou() * 100.0));
            s += &format!(
                "{:<26} {:>6.1} {:>6}",
                row.label,
                row.int8.miou() * 100.0,
                f
            );
            for v in row.int8.per_class() {
                s += &format!(" {:>9.1}", v * 100.0);
            }
            s += "\n";
        }
        s += &format!(
            "(per-class columns: int8)\nmedian invoke {:.1} ms per frame\n",
            median(&self.invoke_ms)
        );
        for (f, why) in &self.skipped {
            s += &format!("skipped {f}: {why}\n");
        }
        s
    }

    pub fn json(&self) -> serde_json::Value {
        let per = |m: &IouMeter| -> serde_json::Value {
            self.classes
                .iter()
                .zip(m.per_class())
                .map(|(c, v)| (c.clone(), json!(v * 100.0)))
                .collect::<serde_json::Map<_, _>>()
                .into()
        };
        let clean = self
            .rows
            .iter()
            .find(|r| r.sigma == 0.0 && r.dropped.is_empty());
        let row_json = |r: &EvalRow| {
            json!({
                "label": r.label, "sigma": r.sigma,
                "dropped": r.dropped.iter().map(|&k| CAMERA_NAMES.get(k).copied().unwrap_or("?")).collect::<Vec<_>>(),
                "miou_int8": r.int8.miou() * 100.0,
                "miou_f32": r.f32.as_ref().map(|m| m.miou() * 100.0),
                "per_class_int8": per(&r.int8),
                "per_class_f32": r.f32.as_ref().map(per),
            })
        };
        json!({
            "model": self.model,
            "frames": self.frames,
            "miou_int8": clean.map(|r| r.int8.miou() * 100.0),
            "miou_f32": clean.and_then(|r| r.f32.as_ref()).map(|m| m.miou() * 100.0),
            "per_class_int8": clean.map(|r| per(&r.int8)),
            "per_class_f32": clean.and_then(|r| r.f32.as_ref()).map(per),
            "noise": self.rows.iter().filter(|r| r.dropped.is_empty()).map(row_json).collect::<Vec<_>>(),
            "dropout": self.rows.iter().filter(|r| !r.dropped.is_empty()).map(row_json).collect::<Vec<_>>(),
            "median_invoke_ms": median(&self.invoke_ms),
            "skipped": self.skipped.iter().map(|(f, w)| json!({"frame": f, "reason": w})).collect::<Vec<_>>(),
        })
    }
}

/// `xalign profile`: the median time of every node over `frames`, by op and by node, with MACs;
/// with `manifest`, also the f32 reference pipeline's time per ONNX op type on the same frames.
pub fn profile(
    model_path: &Path,
    frame_paths: &[PathBuf],
    manifest: Option<&Path>,
) -> Result<String, AppError> {
    let mut r = profile_int8(model_path, frame_paths)?;
    if let Some(m) = manifest {
        r += &profile_f32(m, frame_paths)?;
    }
    Ok(r)
}

/// The f32 pipeline of `manifest` on `frames`, per ONNX op type (median over frames of each
/// type's summed time), and the time outside the ONNX segments (LSS pooling, pillars, layout).
fn profile_f32(manifest: &Path, frame_paths: &[PathBuf]) -> Result<String, AppError> {
    use std::fmt::Write as _;
    let m = Manifest::load(manifest).map_err(AppError::Manifest)?;
    let size = m.image_size();
    let pipeline = F32Pipeline::new(m).map_err(AppError::Manifest)?;
    let mut per_op: Vec<(String, Vec<f64>, usize)> = Vec::new();
    let (mut totals, mut outside) = (Vec::new(), Vec::new());
    for dir in frames::list(frame_paths) {
        let f = frames::load(&dir, Some(size)).map_err(AppError::Frame)?;
        let started = std::time::Instant::now();
        let (out, times) = crate::reference::with_op_times(|| {
            let images = pipeline.images(&f, None, &[]);
            pipeline.run(images, &f.lidar)
        });
        out.map_err(AppError::Manifest)?;
        let total = started.elapsed().as_secs_f64() * 1e3;
        let in_ops: f64 = times.iter().map(|t| t.1).sum();
        totals.push(total);
        outside.push(total - in_ops);
        let mut frame: Vec<(String, f64, usize)> = Vec::new();
        for (op, ms) in times {
            match frame.iter_mut().find(|e| e.0 == op) {
                Some(e) => {
                    e.1 += ms;
                    e.2 += 1;
                }
                None => frame.push((op, ms, 1)),
            }
        }
        for (op, ms, n) in frame {
            match per_op.iter_mut().find(|e| e.0 == op) {
                Some(e) => e.1.push(ms),
                None => per_op.push((op, vec![ms], n)),
            }
        }
    }
    let mut rows: Vec<(String, f64, usize)> = per_op
        .into_iter()
        .map(|(op, v, n)| (op, median(&v), n))
        .collect();
    rows.sort_by(|a, b| b.1.total_cmp(&a.1));
    let total = median(&totals);
    let mut r = format!(
        "f32 reference pipeline ({} thread(s)), median over {} frames: {total:.1} ms per frame\n",
        crate::reference::threads(),
        totals.len()
    );
    let _ = writeln!(r, "  {:<20} {:>9} {:>6} {:>6}", "op", "ms", "%", "nodes");
    for (op, ms, n) in &rows {
        let _ = writeln!(
            r,
            "  {op:<20} {ms:>9.2} {:>5.1}% {n:>6}",
            100.0 * ms / total
        );
    }
    let rest = median(&outside);
    let _ = writeln!(
        r,
        "  {:<20} {rest:>9.2} {:>5.1}%",
        "(LSS, pillars, rest)",
        100.0 * rest / total
    );
    Ok(r)
}

fn profile_int8(model_path: &Path, frame_paths: &[PathBuf]) -> Result<String, AppError> {
    use std::fmt::Write as _;
    let (model_bytes, arena_len) = load_model(model_path)?;
    let model = Model::parse(model_bytes.as_slice())?;
    let nodes = model.header().node_count;
    let info: Vec<(&'static str, u64, String)> = (0..nodes)
        .map(|n| {
            let node = model.node(n).ok();
            let op = node
                .and_then(|x| xalign_core::model::Op::from_code(x.op))
                .map_or("?", |o| o.name());
            let name = node.map_or(String::new(), |x| {
                model
                    .tensor_name(model.node_tensor(&x, x.inputs))
                    .to_string()
            });
            (op, crate::xam::inspect::macs(&model, n), name)
        })
        .collect();
    let mut arena = crate::xam::builder::AlignedBytes::try_zeroed(arena_len)?;
    let mut runner = Int8Runner::new(model, arena.as_mut_slice())?;
    let size = (runner.meta.image_width, runner.meta.image_height);
    let mut per_node: Vec<Vec<f64>> = vec![Vec::new(); nodes];
    for dir in frames::list(frame_paths) {
        let f = frames::load_bounded(&dir, Some(size), runner.lidar_bytes())
            .map_err(AppError::Frame)?;
        for (k, t) in runner.profile(&f)?.into_iter().enumerate() {
            per_node[k].push(t);
        }
    }
    let med: Vec<f64> = per_node.iter().map(|v| median(v)).collect();
    let total: f64 = med.iter().sum();
    let mut by_op: Vec<(&str, f64, u64)> = Vec::new();
    for (k, (op, macs, _)) in info.iter().enumerate() {
        match by_op.iter_mut().find(|e| e.0 == *op) {
            Some(e) => {
                e.1 += med[k];
                e.2 += macs;
            }
            None => by_op.push((op, med[k], *macs)),
        }
    }
    by_op.sort_by(|a, b| b.1.total_cmp(&a.1));
    let mut r = format!(
        "{} nodes, median over {} frames: {total:.1} ms per invoke\n",
        nodes,
        per_node[0].len()
    );
    let _ = writeln!(
        r,
        "  {:<18} {:>9} {:>6} {:>10} {:>9}",
        "op", "ms", "%", "MMAC", "GMAC/s"
    );
    for (op, ms, macs) in &by_op {
        let rate = if *ms > 0.0 {
            *macs as f64 / (ms * 1e6)
        } else {
            0.0
        };
        let _ = writeln!(
            r,
            "  {op:<18} {ms:>9.2} {:>5.1}% {:>10.1} {rate:>9.2}",
            100.0 * ms / total,
            *macs as f64 / 1e6
        );
    }
    let mut order: Vec<usize> = (0..nodes).collect();
    order.sort_by(|&a, &b| med[b].total_cmp(&med[a]));
    let _ = writeln!(r, "slowest nodes:");
    for &k in order.iter().take(20) {
        let (op, macs, name) = &info[k];
        let rate = if med[k] > 0.0 {
            *macs as f64 / (med[k] * 1e6)
        } else {
            0.0
        };
        let _ = writeln!(
            r,
            "  {k:>4} {op:<16} {:>8.2} ms {:>9.1} MMAC {rate:>7.2} GMAC/s  {name}",
            med[k],
            *macs as f64 / 1e6
        );
    }
    Ok(r)
}
