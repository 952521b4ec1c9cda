//! `xalign`: the host command line. Today it describes the int8 core and runs a built-in
//! pipeline on generated data, checking the fast path against the reference as it goes; the
//! reference-model issue turns the default into a BEV segmentation demo.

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
}

#[derive(Subcommand)]
enum Command {
    /// Run the built-in int8 pipeline on generated data (the default).
    Demo {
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
    /// Compile an ONNX model to an int8 `.xam` file, calibrated on sample inputs.
    Compile {
        /// The ONNX model.
        input: PathBuf,
        /// Calibration samples: `.pb` tensors, or folders of `input_K.pb` (one sample each).
        #[arg(long, required = true, num_args = 1..)]
        calib: Vec<PathBuf>,
        /// Where to write the model.
        #[arg(short, long)]
        output: PathBuf,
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
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command.unwrap_or(Command::Demo {
        size: 64,
        repeat: 5,
        seed: 1,
    }) {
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
        Command::Compile {
            input,
            calib,
            output,
        } => run_compile(&input, &calib, &output),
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
            ..
        } => match onnx_test::collect_cases(&paths) {
            Ok(cases) => {
                let (_, failed, _) = xalign_cli::xam::onnx_int8::run_all(
                    &cases,
                    save.as_deref(),
                    min_sqnr,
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
        Command::Demo { size, repeat, seed } => {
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

fn run_compile(input: &std::path::Path, calib: &[PathBuf], output: &std::path::Path) -> ExitCode {
    let result = (|| -> Result<String, String> {
        let graph = xalign_cli::onnx::load_file(input).map_err(|e| e.to_string())?;
        let samples = xalign_cli::xam::samples::load_samples(&graph, calib)?;
        let bar = indicatif::ProgressBar::new(samples.len() as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template("calibrating {bar:40} {pos}/{len} samples")
                .map_err(|e| e.to_string())?,
        );
        let compiled = xalign_cli::xam::compile::compile_with_progress(&graph, &samples, |k| {
            bar.set_position(k as u64)
        })
        .map_err(|e| e.to_string())?;
        bar.finish_and_clear();
        std::fs::write(output, &compiled.bytes)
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
