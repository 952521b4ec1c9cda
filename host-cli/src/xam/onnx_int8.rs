//! `xalign onnx-test --int8 PATH...`: each ONNX backend-test case quantized (calibrated on its
//! own test inputs), compiled to `.xam`, run in the core interpreter and compared with the
//! case's expected outputs: SQNR in dB and max error in output LSB next to PASS / FAIL
//! (PASS: SQNR ≥ the threshold on every output of every data set), UNSUPPORTED when the graph
//! has an op without an int8 kernel, and the median time of the interpreter's `invoke` over the
//! data sets (one thread, the build's kernels). A case folder may lower its own threshold with
//! an `int8_floor.txt` (a dB figure, then why: the peer's measured figure on a case whose
//! inputs make int8 lose more, e.g. white noise into a deformable conv's offsets); the threshold
//! is then the lower of the two. `--save DIR` writes the dequantized outputs as f32
//! TensorProto files in the ONNX layout, as in f32 mode.

use super::check::output_sqnr;
use super::compile::{compile_with, run_f32_layouts, CompileError, RangeRule};
use super::samples::load_samples;
use crate::onnx::load;
use crate::tensor::Tensor;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Result of one case.
#[derive(Debug, Clone, PartialEq)]
pub enum Int8Status {
    /// SQNR at or above the threshold everywhere.
    Pass,
    /// Below the threshold, or the run failed.
    Fail(String),
    /// An op without an int8 kernel.
    Unsupported(String),
}

/// One case's figures.
#[derive(Debug, Clone)]
pub struct Int8Result {
    /// Case name.
    pub name: String,
    /// Status.
    pub status: Int8Status,
    /// Lowest SQNR over outputs and data sets.
    pub sqnr_db: f64,
    /// Largest error in output LSB.
    pub max_lsb: f64,
    /// Median wall time of one `invoke` over the data sets, in ms (NaN if none ran).
    pub invoke_ms: f64,
}

/// A case's own floor (`int8_floor.txt`: a dB figure, then the reason), if it has one.
pub fn case_floor(dir: &Path) -> Result<Option<(f64, String)>, String> {
    let p = dir.join("int8_floor.txt");
    let text = match std::fs::read_to_string(&p) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(format!("{}: {e}", p.display())),
    };
    let text = text.trim();
    let (num, why) = text.split_once(char::is_whitespace).unwrap_or((text, ""));
    let db: f64 = num
        .parse()
        .ok()
        .filter(|v: &f64| v.is_finite())
        .ok_or_else(|| format!("{}: '{num}' is not a dB figure", p.display()))?;
    Ok(Some((db, why.trim().to_string())))
}

fn sets(dir: &Path) -> Vec<PathBuf> {
    // In numeric order (a lexicographic sort would put set 10 before set 2).
    (0..)
        .map(|k| dir.join(format!("test_data_set_{k}")))
        .take_while(|p| p.is_dir())
        .collect()
}

/// Runs one case, calibrated by min/max.
pub fn run_case(dir: &Path, save: Option<&Path>, min_sqnr: f64) -> Int8Result {
    run_case_with(dir, save, min_sqnr, RangeRule::MinMax)
}

/// Runs one case with the calibration `rule`.
pub fn run_case_with(
    dir: &Path,
    save: Option<&Path>,
    min_sqnr: f64,
    rule: RangeRule,
) -> Int8Result {
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    let mut r = Int8Result {
        name: name.clone(),
        status: Int8Status::Pass,
        sqnr_db: f64::INFINITY,
        max_lsb: 0.0,
        invoke_ms: f64::NAN,
    };
    if let Err(e) = run_inner(dir, save, &name, min_sqnr, rule, &mut r) {
        r.status = match e {
            e @ CompileError::Unsupported(_) => Int8Status::Unsupported(e.to_string()),
            e => Int8Status::Fail(e.to_string()),
        };
    }
    r
}

fn run_inner(
    dir: &Path,
    save: Option<&Path>,
    name: &str,
    min_sqnr: f64,
    rule: RangeRule,
    r: &mut Int8Result,
) -> Result<(), CompileError> {
    let min_sqnr = match case_floor(dir)? {
        Some((floor, _)) => floor.min(min_sqnr),
        None => min_sqnr,
    };
    let graph = load::load_file(&dir.join("model.onnx"))?;
    let set_dirs = sets(dir);
    let samples = load_samples(&graph, &set_dirs)?;
    let compiled = compile_with(&graph, &samples, rule, |_| {})?;
    let mut times = Vec::new();
    for (si, (set, sample)) in set_dirs.iter().zip(&samples).enumerate() {
        let inputs: Vec<Tensor> = sample.iter().map(|(_, t)| t.clone()).collect();
        let (outs, took) = run_f32_layouts(&compiled.bytes, &inputs, &compiled.output_shapes)?;
        times.push(took.as_secs_f64() * 1e3);
        times.sort_by(f64::total_cmp);
        r.invoke_ms = times[times.len() / 2];
        if let Some(root) = save {
            let d = root.join(name).join(format!("test_data_set_{si}"));
            std::fs::create_dir_all(&d).map_err(|e| format!("{}: {e}", d.display()))?;
            for (k, (t, o)) in outs.iter().zip(&graph.outputs).enumerate() {
                let p = d.join(format!("output_{k}.pb"));
                std::fs::write(&p, load::tensor_to_bytes(&o.name, t))
                    .map_err(|e| format!("{}: {e}", p.display()))?;
            }
        }
        for (k, ours) in outs.iter().enumerate() {
            let p = set.join(format!("output_{k}.pb"));
            let b = std::fs::read(&p).map_err(|e| format!("{}: {e}", p.display()))?;
            let (_, want) = load::tensor_from_bytes(&b)?;
            if want.shape != ours.shape {
                return Err(format!(
                    "output {k}: shape {:?}, expected {:?}",
                    ours.shape, want.shape
                )
                .into());
            }
            let db = output_sqnr(&want, ours).ok_or_else(|| "outputs must be f32".to_string())?;
            let id = compiled.spec.outputs[k];
            let scale = match compiled.spec.tensors[id].quant {
                super::builder::QuantSpec::PerTensor(s, _) => s as f64,
                _ => 1.0,
            };
            let lsb = want
                .as_f32()
                .unwrap_or(&[])
                .iter()
                .zip(ours.as_f32().unwrap_or(&[]))
                .fold(0.0f64, |a, (&w, &o)| {
                    a.max((w as f64 - o as f64).abs() / scale)
                });
            r.sqnr_db = r.sqnr_db.min(db);
            r.max_lsb = r.max_lsb.max(lsb);
            if db < min_sqnr && r.status == Int8Status::Pass {
                r.status = Int8Status::Fail(format!(
                    "data set {si}, output {k}: {db:.1} dB < {min_sqnr} dB"
                ));
            }
        }
    }
    Ok(())
}

/// Runs every case, prints one line each and a summary; returns (passed, failed, unsupported).
pub fn run_all(
    cases: &[PathBuf],
    save: Option<&Path>,
    min_sqnr: f64,
    out: &mut impl Write,
) -> (usize, usize, usize) {
    run_all_with(cases, save, min_sqnr, RangeRule::MinMax, out)
}

/// [`run_all`] with the calibration `rule`.
pub fn run_all_with(
    cases: &[PathBuf],
    save: Option<&Path>,
    min_sqnr: f64,
    rule: RangeRule,
    out: &mut impl Write,
) -> (usize, usize, usize) {
    let (mut p, mut f, mut u) = (0, 0, 0);
    for c in cases {
        let r = run_case_with(c, save, min_sqnr, rule);
        let mut figures = format!(
            "SQNR {:6.1} dB  max err {:7.2} LSB  invoke {:8.3} ms",
            r.sqnr_db, r.max_lsb, r.invoke_ms
        );
        if let Ok(Some((floor, _))) = case_floor(c) {
            if floor < min_sqnr {
                figures.push_str(&format!("  (case floor {floor} dB: int8_floor.txt)"));
            }
        }
        let _ = match &r.status {
            Int8Status::Pass => {
                p += 1;
                writeln!(out, "PASS         {:<40} {figures}", r.name)
            }
            Int8Status::Fail(why) => {
                f += 1;
                writeln!(out, "FAIL         {:<40} {figures}  {why}", r.name)
            }
            Int8Status::Unsupported(why) => {
                u += 1;
                writeln!(out, "UNSUPPORTED  {:<40} {why}", r.name)
            }
        };
    }
    let _ = writeln!(
        out,
        "{p} passed, {f} failed, {u} unsupported (int8, PASS at ≥ {min_sqnr} dB)"
    );
    (p, f, u)
}
