//! `xalign`: the host command line. With no arguments it runs the demo: the shipped int8 model on
//! freshly synthesized frames. The other commands make frames, compile, inspect, check, run and
//! evaluate models, and run the ONNX conformance suites.

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use xalign_cli::{onnx_test, pipeline};

#[derive(Parser)]
#[command(
    name = "xalign",
    version,
    about = "int8 inference for X-Align BEV map segmentation"
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    /// Threads of the f32 reference engine's GEMMs (calibration in `compile`, the f32 column
    /// of `eval`, `check`, `onnx-test`); 0 = one per core. Every count gives the same bytes.
    #[arg(long, global = true, default_value_t = 1)]
    threads: usize,
    /// Most MiB the f32 reference engine's live values may hold at once (a graph past it ends
    /// with an error naming the node).
    #[arg(long, global = true, default_value_t = xalign_cli::reference::DEFAULT_MEMORY_LIMIT >> 20)]
    max_memory: usize,
}

#[derive(Subcommand)]
enum Command {
    /// The main job on its built-in default (no arguments, no network, no Python): synthesize a
    /// few frames, run the shipped int8 X-Align-Tiny on them, write BEV PNGs, print mIoU and
    /// per-frame latency.
    Demo {
        /// Frames to synthesize.
        #[arg(long, default_value_t = 4)]
        frames: usize,
        /// Seed of the synthetic frames (held out from training: training used seed 1000).
        #[arg(long, default_value_t = 2026)]
        seed: u64,
        /// Where the PNGs and results.jsonl go.
        #[arg(long, default_value = "xalign-demo")]
        out: PathBuf,
    },
    /// Run the built-in kernel pipeline on generated data, SIMD against reference, bit for bit.
    Pipeline {
        /// BEV height and width of the generated feature map.
        #[arg(long, default_value_t = 64)]
        size: usize,
        /// Timed repetitions.
        #[arg(long, default_value_t = 5)]
        repeat: usize,
        /// Seed of the generated data.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// List the int8 kernels in the core and their conformance tier.
    Kernels,
    /// Compile an ONNX model or a whole-model manifest (TOML) to an int8 `.xam` file.
    Compile {
        /// The ONNX model, or the manifest (`.toml`) naming the ONNX segments.
        input: PathBuf,
        /// Calibration: for an ONNX model, `.pb` / `.npy` tensors or folders of `input_K.pb` (one sample
        /// each); for a manifest, recorded frames or folders of them.
        #[arg(long, required = true, num_args = 1..)]
        calib: Vec<PathBuf>,
        /// Where to write the model.
        #[arg(short, long)]
        output: PathBuf,
        /// Activation ranges from the P-th and (100 − P)-th percentiles of each value per sample
        /// (e.g. 99.99) instead of min/max: long tails saturate instead of costing resolution.
        #[arg(long, conflicts_with = "mse")]
        percentile: Option<f64>,
        /// Activation ranges by least int8 quantization error per value and sample (the MSE
        /// calibration of TensorRT and ONNX Runtime) instead of min/max.
        #[arg(long)]
        mse: bool,
    },
    /// Per-layer SQNR of an int8 `.xam` against its f32 ONNX model on given inputs, worst first.
    Check {
        /// The compiled model.
        file: PathBuf,
        /// The ONNX model it was compiled from.
        #[arg(long)]
        onnx: PathBuf,
        /// Inputs: `.pb` tensors, or folders of `input_K.pb` (one sample each).
        #[arg(required = true)]
        inputs: Vec<PathBuf>,
    },
    /// Print a `.xam` model's nodes, MACs, constants and arena against its lower bound.
    Inspect {
        /// The model.
        file: PathBuf,
    },
    /// List the ONNX ops the f32 reference engine runs, one per line.
    OnnxOps,
    /// Write a firmware case folder (model.xam, input.bin, expected.txt with the host's output
    /// checksums) for the QEMU images in firmware/.
    FirmwareCase {
        /// The compiled model.
        #[arg(long)]
        model: PathBuf,
        /// A recorded frame (for a whole-model .xam).
        #[arg(long, conflicts_with = "inputs")]
        frame: Option<PathBuf>,
        /// Input tensors (`.pb`, or a folder of `input_K.pb`) for a single-ONNX model.
        #[arg(long, num_args = 1..)]
        inputs: Vec<PathBuf>,
        /// The ONNX model (names the inputs of `--inputs`).
        #[arg(long)]
        onnx: Option<PathBuf>,
        /// The case folder.
        #[arg(long)]
        out: PathBuf,
    },
    /// Run a whole-model `.xam` on recorded frames: OUT/<frame>.png and OUT/results.jsonl.
    /// Bad frames are reported and skipped; the exit status is 1 if any frame failed or ran
    /// degraded (partial or NaN LiDAR points), 2 if nothing could run.
    Run {
        /// The compiled model.
        #[arg(long)]
        model: PathBuf,
        /// Frame folders, or folders of frame folders.
        #[arg(required = true)]
        frames: Vec<PathBuf>,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// OUT already holds a run: skip its finished frames (status ok or degraded, PNG
        /// present) and append the rest.
        #[arg(long, conflicts_with = "overwrite")]
        resume: bool,
        /// OUT already holds a run: remove its results.jsonl and the PNGs it names first.
        #[arg(long)]
        overwrite: bool,
    },
    /// Median time of every node of a whole-model `.xam` over frames, by op and by node, with
    /// MACs and achieved GMAC/s.
    Profile {
        /// The compiled model.
        #[arg(long)]
        model: PathBuf,
        /// Also time the f32 reference pipeline of this manifest on the same frames, per ONNX
        /// op type.
        #[arg(long)]
        manifest: Option<PathBuf>,
        /// Frame folders, or folders of frame folders.
        #[arg(required = true)]
        frames: Vec<PathBuf>,
    },
    /// BEVFusion's map-segmentation metric on frames with ground truth: int8 next to f32, a
    /// camera-noise sweep and camera dropout.
    Eval {
        /// The compiled model.
        #[arg(long)]
        model: PathBuf,
        /// The manifest it was compiled from (for the f32 column; omit for int8 only).
        #[arg(long)]
        manifest: Option<PathBuf>,
        /// Frame folders, or folders of frame folders.
        #[arg(required = true)]
        frames: Vec<PathBuf>,
        /// Noise levels on the normalized images (the paper's sweep).
        #[arg(long, value_delimiter = ',', default_value = "0,0.05,0.075,0.1")]
        noise: Vec<f32>,
        /// Camera dropout rows: CAM_FRONT dropped, and all cameras dropped.
        #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
        dropout: bool,
        /// f32 on every row, not only the clean one (slow: the f32 engine is a reference).
        #[arg(long)]
        f32_all_rows: bool,
        /// Write the numbers as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Fail unless the clean int8 mIoU (percent) reaches this.
        #[arg(long)]
        min_miou: Option<f64>,
        /// Fail unless |int8 − f32| mIoU (points) is at most this.
        #[arg(long)]
        max_gap: Option<f64>,
    },
    /// Synthesize recorded frames with ground truth (docs/frames.md): six cameras, a LiDAR
    /// sweep, calibration, pose, BEV and perspective labels.
    Synth {
        /// Output folder (frames go to OUT/frame_NNNNNN/).
        #[arg(long)]
        out: PathBuf,
        /// Number of frames.
        #[arg(long, default_value_t = 10)]
        frames: usize,
        /// Seed: the same seed and index give the same frame, byte for byte.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Index of the first frame.
        #[arg(long, default_value_t = 0)]
        first: usize,
        /// Camera image size, WIDTHxHEIGHT (nuScenes' 1600x900 scaled).
        #[arg(long, default_value = "176x96", value_parser = parse_size)]
        image_size: (usize, usize),
    },
    /// Run ONNX backend test cases (model.onnx + test_data_set_N/) on the f32 reference engine.
    OnnxTest {
        /// Case folders, or folders of case folders.
        #[arg(required = true)]
        paths: Vec<PathBuf>,
        /// Write our outputs as DIR/<case>/test_data_set_N/output_K.pb.
        #[arg(long, value_name = "DIR")]
        save: Option<PathBuf>,
        /// Exclusion list: one `case_name reason` per line.
        #[arg(long, value_name = "FILE")]
        exclude: Option<PathBuf>,
        /// Fail on unsupported cases that are not excluded and on excluded cases that pass.
        #[arg(long)]
        strict: bool,
        /// Quantize each case (calibrated on its own inputs), compile it to `.xam` and run it in
        /// the core interpreter; report SQNR and max error in output LSB.
        #[arg(long)]
        int8: bool,
        /// With `--int8`: the SQNR a case must reach to pass.
        #[arg(long, default_value_t = 30.0)]
        min_sqnr: f64,
        /// With `--int8`: calibrate by least quantization error (as `compile --mse`), not min/max.
        #[arg(long)]
        mse: bool,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    xalign_cli::reference::set_threads(cli.threads);
    xalign_cli::reference::set_memory_limit(cli.max_memory.saturating_mul(1 << 20));
    // Freed op outputs stay in the heap for the next op instead of being unmapped and faulted in
    // again (host-cli/src/heap.rs).
    xalign_cli::heap::retain_freed_blocks();
    // The core's AMX conv tile, where the CPU and OS have it (`XALIGN_NO_AMX=1`: off).
    xalign_cli::amx::request();
    match cli.command.unwrap_or(Command::Demo {
        frames: 4,
        seed: 2026,
        out: PathBuf::from("xalign-demo"),
    }) {
        Command::Demo { frames, seed, out } => run_demo(frames, seed, &out),
        Command::Kernels => {
            print_kernels();
            ExitCode::SUCCESS
        }
        Command::OnnxOps => {
            use std::io::Write;
            let mut out = std::io::stdout().lock();
            // A closed pipe (`| head`) ends the listing quietly.
            for op in xalign_cli::reference::ops::SUPPORTED_OPS {
                if writeln!(out, "{op}").is_err() {
                    break;
                }
            }
            ExitCode::SUCCESS
        }
        Command::Run {
            model,
            frames,
            out,
            resume,
            overwrite,
        } => {
            let existing = match (resume, overwrite) {
                (true, _) => xalign_cli::outputs::Existing::Resume,
                (_, true) => xalign_cli::outputs::Existing::Overwrite,
                _ => xalign_cli::outputs::Existing::Refuse,
            };
            run_frames(&model, &frames, &out, existing)
        }
        Command::Profile {
            model,
            frames,
            manifest,
        } => match xalign_cli::app::profile(&model, &frames, manifest.as_deref()) {
            Ok(r) => {
                print!("{r}");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("xalign: {e}");
                ExitCode::FAILURE
            }
        },
        Command::FirmwareCase {
            model,
            frame,
            inputs,
            onnx,
            out,
        } => match firmware_case(&model, frame.as_deref(), &inputs, onnx.as_deref(), &out) {
            Ok(lines) => {
                print!("{lines}");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("xalign: {e}");
                ExitCode::FAILURE
            }
        },
        Command::Eval {
            model,
            manifest,
            frames,
            noise,
            dropout,
            f32_all_rows,
            json,
            min_miou,
            max_gap,
        } => run_eval(
            &model,
            manifest,
            &frames,
            noise,
            dropout,
            f32_all_rows,
            json,
            min_miou,
            max_gap,
        ),
        Command::Synth {
            out,
            frames,
            seed,
            first,
            image_size,
        } => run_synth(&out, frames, seed, first, image_size),
        Command::Compile {
            input,
            calib,
            output,
            percentile,
            mse,
        } => match percentile {
            Some(p) if !(50.0..=100.0).contains(&p) => {
                eprintln!("xalign: --percentile {p} is not in 50..=100");
                ExitCode::FAILURE
            }
            p => run_compile(
                &input,
                &calib,
                &output,
                if mse {
                    Some(xalign_cli::xam::compile::RangeRule::Mse)
                } else {
                    p.map(xalign_cli::xam::compile::RangeRule::Percentile)
                },
            ),
        },
        Command::Inspect { file } => {
            match std::fs::read(&file)
                .map_err(|e| format!("{}: {e}", file.display()))
                .and_then(|b| xalign_cli::xam::inspect::report(&b))
            {
                Ok(r) => {
                    print!("{r}");
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("xalign: {e}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::OnnxTest {
            paths,
            save,
            int8: true,
            min_sqnr,
            mse,
            ..
        } => match onnx_test::collect_cases(&paths) {
            Ok(cases) => {
                let rule = if mse {
                    xalign_cli::xam::compile::RangeRule::Mse
                } else {
                    xalign_cli::xam::compile::RangeRule::MinMax
                };
                let (_, failed, _) = xalign_cli::xam::onnx_int8::run_all_with(
                    &cases,
                    save.as_deref(),
                    min_sqnr,
                    rule,
                    &mut std::io::stdout().lock(),
                );
                if failed == 0 {
                    ExitCode::SUCCESS
                } else {
                    ExitCode::FAILURE
                }
            }
            Err(e) => {
                eprintln!("xalign: {e}");
                ExitCode::FAILURE
            }
        },
        Command::OnnxTest {
            paths,
            save,
            exclude,
            strict,
            ..
        } => run_onnx_test(&paths, save.as_deref(), exclude.as_deref(), strict),
        Command::Check { file, onnx, inputs } => {
            let result = (|| -> Result<String, String> {
                let bytes = std::fs::read(&file).map_err(|e| format!("{}: {e}", file.display()))?;
                let graph = xalign_cli::onnx::load_file(&onnx).map_err(|e| e.to_string())?;
                let samples = xalign_cli::xam::samples::load_samples(&graph, &inputs)?;
                let layers = xalign_cli::xam::check::check(&bytes, &graph, &samples)?;
                Ok(xalign_cli::xam::check::report(&layers, samples.len()))
            })();
            match result {
                Ok(r) => {
                    print!("{r}");
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("xalign: {e}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Pipeline { size, repeat, seed } => {
            print_kernels();
            println!();
            match pipeline::run(size, repeat.max(1), seed) {
                Ok(report) => {
                    print!("{report}");
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("xalign: {e}");
                    ExitCode::FAILURE
                }
            }
        }
    }
}

fn firmware_case(
    model: &std::path::Path,
    frame: Option<&std::path::Path>,
    inputs: &[PathBuf],
    onnx: Option<&std::path::Path>,
    out: &std::path::Path,
) -> Result<String, String> {
    let bytes = std::fs::read(model).map_err(|e| format!("{}: {e}", model.display()))?;
    let input = match frame {
        Some(dir) => {
            let (owned, arena_len) = xalign_cli::runner::load_model(model)?;
            let m =
                xalign_core::model::Model::parse(owned.as_slice()).map_err(|e| e.to_string())?;
            let mut arena = xalign_cli::xam::builder::AlignedBytes::try_zeroed(arena_len)?;
            let mut runner = xalign_cli::runner::Int8Runner::new(m, arena.as_mut_slice())?;
            let f = xalign_cli::frames::load(
                dir,
                Some((runner.meta.image_width, runner.meta.image_height)),
            )
            .map_err(|e| e.to_string())?;
            runner.prepare(&f, None, &[])?;
            runner.input_bytes()?
        }
        None => {
            let onnx = onnx.ok_or("--inputs needs --onnx (for the input names)")?;
            let graph = xalign_cli::onnx::load_file(onnx).map_err(|e| e.to_string())?;
            let samples = xalign_cli::xam::samples::load_samples(&graph, inputs)?;
            let sample = samples.first().ok_or("no input sample")?;
            let tensors: Vec<_> = sample.iter().map(|(_, t)| t.clone()).collect();
            xalign_cli::firmware::quantize_inputs(&bytes, &tensors)?
        }
    };
    xalign_cli::firmware::write_case(out, &bytes, &input)
}

fn run_demo(frames: usize, seed: u64, out: &std::path::Path) -> ExitCode {
    let dir = std::env::temp_dir().join(format!("xalign-demo-{}", std::process::id()));
    let cfg = xalign_cli::synth::SynthConfig {
        frames,
        seed,
        image_width: 176,
        image_height: 96,
        first: 0,
    };
    println!(
        "xalign demo: the shipped int8 model {} on {frames} synthetic frames (seed {seed})",
        xalign_cli::app::DEMO_MODEL_NAME
    );
    if let Err(e) = xalign_cli::synth::generate(&dir, &cfg, &|| {}) {
        eprintln!("xalign: {e}");
        return ExitCode::FAILURE;
    }
    let model = dir.join("model.xam");
    if let Err(e) = std::fs::write(&model, xalign_cli::app::DEMO_MODEL) {
        eprintln!("xalign: {}: {e}", model.display());
        return ExitCode::FAILURE;
    }
    let mut lines = Vec::new();
    let result = xalign_cli::app::run(
        &model,
        std::slice::from_ref(&dir),
        out,
        // The demo's folder is its own: each demo replaces the last one's pictures.
        xalign_cli::outputs::Existing::Overwrite,
        &mut |m| lines.push(m.to_string()),
        &|| {},
    );
    let _ = std::fs::remove_dir_all(&dir);
    for l in &lines {
        println!("  {l}");
    }
    match result {
        Ok(s) => {
            for (k, ms) in s.invoke_ms.iter().enumerate() {
                println!("  frame {k}: {ms:.1} ms in the interpreter");
            }
            let miou = s.iou.as_ref().map_or(f64::NAN, |m| m.miou() * 100.0);
            println!(
                "mIoU {miou:.1} % over {} frames (BEVFusion protocol); median latency {:.1} ms per frame; PNGs (prediction | ground truth) and results.jsonl in {}",
                s.ok + s.degraded.len(),
                xalign_cli::app::median(&s.invoke_ms),
                out.display()
            );
            if let Some(m) = &s.iou {
                let names = xalign_cli::synth::scene::CLASS_NAMES;
                let per: Vec<String> = names
                    .iter()
                    .zip(m.per_class())
                    .map(|(n, v)| format!("{n} {:.1}", v * 100.0))
                    .collect();
                println!("  per class: {}", per.join(", "));
            }
            if s.all_good() {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            }
        }
        Err(e) => {
            eprintln!("xalign: {e}");
            ExitCode::FAILURE
        }
    }
}

fn parse_size(s: &str) -> Result<(usize, usize), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("`{s}` is not WIDTHxHEIGHT"))?;
    let parse = |v: &str| v.trim().parse::<usize>().map_err(|e| format!("`{v}`: {e}"));
    Ok((parse(w)?, parse(h)?))
}

fn run_synth(
    out: &std::path::Path,
    frames: usize,
    seed: u64,
    first: usize,
    size: (usize, usize),
) -> ExitCode {
    let cfg = xalign_cli::synth::SynthConfig {
        frames,
        seed,
        image_width: size.0,
        image_height: size.1,
        first,
    };
    let bar = indicatif::ProgressBar::new(frames as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("synth {bar:40} {pos}/{len} frames {elapsed}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let started = std::time::Instant::now();
    let result = xalign_cli::synth::generate(out, &cfg, &|| bar.inc(1));
    bar.finish_and_clear();
    match result {
        Ok(()) => {
            println!(
                "synth: {frames} frames (seed {seed}, {}x{}) in {} in {:.1} s",
                size.0,
                size.1,
                out.display(),
                started.elapsed().as_secs_f64()
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("xalign: {e}");
            ExitCode::FAILURE
        }
    }
}

fn bar(len: usize, what: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(&format!(
            "{what} {{bar:40}} {{pos}}/{{len}} {{elapsed}}"
        ))
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar
}

fn run_frames(
    model: &std::path::Path,
    frames: &[PathBuf],
    out: &std::path::Path,
    existing: xalign_cli::outputs::Existing,
) -> ExitCode {
    let total = xalign_cli::frames::list(frames).len();
    let bar = bar(total, "run");
    let started = std::time::Instant::now();
    let result = xalign_cli::app::run(
        model,
        frames,
        out,
        existing,
        &mut |m| bar.println(m),
        &|| bar.inc(1),
    );
    bar.finish_and_clear();
    match result {
        Ok(s) => {
            let miou = s.iou.as_ref().map_or(String::new(), |m| {
                format!(
                    ", mIoU {:.1} % over {} frames with ground truth",
                    m.miou() * 100.0,
                    m.frames
                )
            });
            let resumed = if s.resumed > 0 {
                format!(", {} already done", s.resumed)
            } else {
                String::new()
            };
            println!(
                "run: {} ok, {} degraded, {} failed{resumed} of {total} frames in {:.1} s; median invoke {:.1} ms{miou}; wrote {}",
                s.ok,
                s.degraded.len(),
                s.failed.len(),
                started.elapsed().as_secs_f64(),
                xalign_cli::app::median(&s.invoke_ms),
                out.display()
            );
            for (f, why) in &s.failed {
                println!("  failed {f}: {why}");
            }
            if s.ok + s.degraded.len() + s.resumed == 0 {
                ExitCode::from(2)
            } else if s.all_good() {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            }
        }
        Err(e) => {
            eprintln!("xalign: {e}");
            ExitCode::from(2)
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn run_eval(
    model: &std::path::Path,
    manifest: Option<PathBuf>,
    frames: &[PathBuf],
    noise: Vec<f32>,
    dropout: bool,
    f32_all_rows: bool,
    json: Option<PathBuf>,
    min_miou: Option<f64>,
    max_gap: Option<f64>,
) -> ExitCode {
    let mut sigmas = noise;
    if !sigmas.contains(&0.0) {
        sigmas.insert(0, 0.0);
    }
    let opt = xalign_cli::app::EvalOptions {
        sigmas,
        dropouts: if dropout {
            vec![vec![0], vec![0, 1, 2, 3, 4, 5]]
        } else {
            vec![]
        },
        manifest,
        f32_clean_only: !f32_all_rows,
        seed: 7,
    };
    let bar = bar(xalign_cli::frames::list(frames).len(), "eval");
    let result = xalign_cli::app::eval(model, frames, &opt, &|k, _| bar.set_position(k as u64));
    bar.finish_and_clear();
    let report = match result {
        Ok(r) => r,
        Err(e) => {
            eprintln!("xalign: {e}");
            return ExitCode::FAILURE;
        }
    };
    print!("{}", report.table());
    let j = report.json();
    if let Some(path) = json {
        let text = serde_json::to_string_pretty(&j).unwrap_or_default();
        if let Err(e) = xalign_cli::outputs::write_atomic(&path, (text + "\n").as_bytes()) {
            eprintln!("xalign: {}: {e}", path.display());
            return ExitCode::FAILURE;
        }
    }
    let int8 = j["miou_int8"].as_f64().unwrap_or(0.0);
    let mut ok = true;
    if let Some(m) = min_miou {
        if int8 < m {
            eprintln!("xalign: int8 mIoU {int8:.2} is below --min-miou {m}");
            ok = false;
        }
    }
    if let Some(g) = max_gap {
        match j["miou_f32"].as_f64() {
            Some(f) if (f - int8).abs() <= g => {}
            Some(f) => {
                eprintln!(
                    "xalign: |int8 − f32| = {:.2} points exceeds --max-gap {g}",
                    (f - int8).abs()
                );
                ok = false;
            }
            None => {
                eprintln!("xalign: --max-gap needs --manifest for the f32 column");
                ok = false;
            }
        }
    }
    if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}

fn run_compile_manifest(
    input: &std::path::Path,
    calib: &[PathBuf],
    output: &std::path::Path,
    rule: Option<xalign_cli::xam::compile::RangeRule>,
) -> Result<String, String> {
    use xalign_cli::xam::manifest::{compile_manifest, F32Pipeline, Manifest};
    let manifest = Manifest::load(input)?;
    // The command line's --percentile, else the manifest's [calibration].
    let rule = rule.unwrap_or(manifest.range_rule());
    let size = manifest.image_size();
    let pipeline = F32Pipeline::new(manifest)?;
    let dirs = xalign_cli::frames::list(calib);
    let mut frames = Vec::new();
    for d in &dirs {
        frames.push(
            xalign_cli::frames::load(d, Some(size))
                .map_err(|e| format!("calibration frame: {e}"))?,
        );
    }
    let bar = bar(frames.len(), "calibrating (f32 pipeline)");
    let compiled = compile_manifest(&pipeline, &frames, rule, |k| bar.set_position(k as u64))
        .map_err(|e| e.to_string())?;
    bar.finish_and_clear();
    xalign_cli::outputs::write_atomic(output, &compiled.bytes)
        .map_err(|e| format!("{}: {e}", output.display()))?;
    Ok(format!(
        "wrote {}: {} bytes, {} nodes, arena {} bytes (lower bound {}), calibrated on {} frames",
        output.display(),
        compiled.bytes.len(),
        compiled.spec.nodes.len(),
        compiled.plan.arena_bytes,
        compiled.plan.lower_bound.0,
        frames.len()
    ))
}

fn run_compile(
    input: &std::path::Path,
    calib: &[PathBuf],
    output: &std::path::Path,
    rule: Option<xalign_cli::xam::compile::RangeRule>,
) -> ExitCode {
    if input.extension().is_some_and(|e| e == "toml") {
        return match run_compile_manifest(input, calib, output, rule) {
            Ok(msg) => {
                println!("{msg}");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("xalign: {e}");
                ExitCode::FAILURE
            }
        };
    }
    let result = (|| -> Result<String, String> {
        let graph = xalign_cli::onnx::load_file(input).map_err(|e| e.to_string())?;
        let samples = xalign_cli::xam::samples::load_samples(&graph, calib)?;
        let bar = indicatif::ProgressBar::new(samples.len() as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template("calibrating {bar:40} {pos}/{len} samples")
                .map_err(|e| e.to_string())?,
        );
        let rule = rule.unwrap_or(xalign_cli::xam::compile::RangeRule::MinMax);
        let compiled = xalign_cli::xam::compile::compile_with(&graph, &samples, rule, |k| {
            bar.set_position(k as u64)
        })
        .map_err(|e| e.to_string())?;
        bar.finish_and_clear();
        xalign_cli::outputs::write_atomic(output, &compiled.bytes)
            .map_err(|e| format!("{}: {e}", output.display()))?;
        Ok(format!(
            "wrote {}: {} bytes, {} nodes, arena {} bytes (lower bound {})",
            output.display(),
            compiled.bytes.len(),
            compiled.spec.nodes.len(),
            compiled.plan.arena_bytes,
            compiled.plan.lower_bound.0
        ))
    })();
    match result {
        Ok(msg) => {
            println!("{msg}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("xalign: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run_onnx_test(
    paths: &[PathBuf],
    save: Option<&std::path::Path>,
    exclude: Option<&std::path::Path>,
    strict: bool,
) -> ExitCode {
    let exclusions = match exclude.map(onnx_test::read_exclusions).transpose() {
        Ok(e) => e.unwrap_or_default(),
        Err(e) => {
            eprintln!("xalign: {e}");
            return ExitCode::FAILURE;
        }
    };
    let cases = match onnx_test::collect_cases(paths) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("xalign: {e}");
            return ExitCode::FAILURE;
        }
    };
    let stdout = std::io::stdout();
    match onnx_test::run_all(&cases, save, &exclusions, strict, &mut stdout.lock()) {
        Ok(s) if s.failed == 0 => ExitCode::SUCCESS,
        Ok(_) => ExitCode::FAILURE,
        Err(e) => {
            eprintln!("xalign: {e}");
            ExitCode::FAILURE
        }
    }
}

fn print_kernels() {
    println!(
        "xalign {} — int8, no_std, no-heap inference core for X-Align BEV segmentation",
        env!("CARGO_PKG_VERSION")
    );
    println!(
        "fast path: {}",
        if xalign_core::FORCE_SCALAR {
            "reference (force-scalar)"
        } else {
            "wide SIMD"
        }
    );
    println!("int8 kernels (NHWC activations, OHWI per-channel weights; conv can write i16):");
    for (name, what) in [
        ("conv2d", "any kernel, stride, dilation, asymmetric padding, groups, depthwise ×M; bit-exact with TFLite"),
        ("transpose_conv2d", "stride, padding, output padding, dilation; bit-exact with TFLite"),
        ("fully_connected / matmul", "per-tensor or per-channel, batched activation × activation; bit-exact with TFLite"),
        ("add / mul", "4-D broadcasting, TFLite int8 requantization; bit-exact with TFLite"),
        ("max / average pool", "bit-exact with TFLite"),
        ("resize", "nearest and bilinear, half-pixel / align-corners; bit-exact with TFLite"),
        ("grid_sample", "bilinear / nearest over a plan-time grid, zero padding, align_corners 0/1"),
        ("concat", "any axis, per-input requantization tables"),
        ("lut", "sigmoid, tanh, GELU (erf and tanh), SiLU, hard-swish, clamps; u8 mask output"),
        ("deform_conv2d", "modulated DCNv2: i16 offsets at 1/1024 px, u8 mask, groups, offset groups"),
        ("softmax", "int8 rows bit-exact with TFLite; i32 attention scores to u16 probabilities"),
        ("attention", "multi-head, one query row at a time: scratch O(tokens + head dim)"),
        ("layer_norm", "integer mean, variance and rsqrt over channels, per-channel gamma/beta"),
        ("l2_norm", "integer L2 normalization along one axis, output at 1/127"),
        ("voxel_pool", "LSS camera→BEV pooling over a BEVFusion interval table built from calibration"),
        ("pillars", ".pcd.bin sweep → bounded pillars (drops counted) → int8 PointPillars net → BEV canvas"),
    ] {
        println!("  {name:<26} {what}");
    }
}
