//! `xalign onnx-test`: runs directories in the ONNX backend test layout (`model.onnx` +
//! `test_data_set_N/input_K.pb`, `output_K.pb`) through the f32 reference engine and compares
//! with the ONNX runner's tolerances, `|ours − expected| ≤ atol + rtol·|expected|` with
//! rtol = 1e-3, atol = 1e-7 (numpy.testing.assert_allclose). NaN must meet NaN, ±inf must meet
//! the same inf, integers and booleans must be equal.

use crate::onnx::{load, Error};
use crate::reference;
use crate::tensor::Tensor;
use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};

pub const RTOL: f64 = 1e-3;
pub const ATOL: f64 = 1e-7;

#[derive(Clone, Debug, PartialEq)]
pub enum Status {
    Pass,
    Fail(String),
    Unsupported(String),
    /// Listed in the exclusion file, with its reason.
    Excluded(String),
}

#[derive(Clone, Debug, PartialEq)]
pub struct CaseResult {
    pub name: String,
    pub status: Status,
    /// Largest |ours − expected| over every float output element of every data set.
    pub max_abs: f64,
    /// Largest |ours − expected| / |expected| over elements with expected ≠ 0.
    pub max_rel: f64,
    /// Largest |ours − expected| of an output divided by that output's largest |expected|: the
    /// error relative to the signal, which near-zero elements cannot inflate.
    pub max_rel_to_peak: f64,
    pub data_sets: usize,
}

impl fmt::Display for CaseResult {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let errs = format!(
            "max abs {:.2e}, max rel {:.2e}, max abs/peak {:.2e}, {} data set{}",
            self.max_abs,
            self.max_rel,
            self.max_rel_to_peak,
            self.data_sets,
            if self.data_sets == 1 { "" } else { "s" }
        );
        match &self.status {
            Status::Pass => write!(f, "PASS {} ({errs})", self.name),
            Status::Fail(r) => write!(f, "FAIL {}: {r} ({errs})", self.name),
            Status::Unsupported(r) => write!(f, "UNSUPPORTED {}: {r}", self.name),
            Status::Excluded(r) => write!(f, "EXCLUDED {}: {r}", self.name),
        }
    }
}

/// Reads an exclusion list: `case_name  reason…` per line, `#` comments.
pub fn read_exclusions(path: &Path) -> Result<HashMap<String, String>, Error> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    Ok(text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| match l.split_once(char::is_whitespace) {
            Some((n, r)) => (n.to_string(), r.trim().to_string()),
            None => (l.to_string(), String::from("(no reason given)")),
        })
        .collect())
}

fn io(path: &Path, e: std::io::Error) -> Error {
    Error::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// The `test_data_set_N` folders of a case, in numeric order.
fn data_sets(dir: &Path) -> Result<Vec<PathBuf>, Error> {
    let mut sets: Vec<(usize, PathBuf)> = std::fs::read_dir(dir)
        .map_err(|e| io(dir, e))?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().to_string();
            let n = name.strip_prefix("test_data_set_")?.parse().ok()?;
            Some((n, e.path()))
        })
        .collect();
    sets.sort();
    Ok(sets.into_iter().map(|(_, p)| p).collect())
}

/// `prefix_K.pb` files of a data set, in numeric order.
fn numbered(dir: &Path, prefix: &str) -> Result<Vec<PathBuf>, Error> {
    let mut v: Vec<(usize, PathBuf)> = std::fs::read_dir(dir)
        .map_err(|e| io(dir, e))?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().to_string();
            let n = name
                .strip_prefix(prefix)?
                .strip_suffix(".pb")?
                .parse()
                .ok()?;
            Some((n, e.path()))
        })
        .collect();
    v.sort();
    Ok(v.into_iter().map(|(_, p)| p).collect())
}

fn read_tensor(path: &Path) -> Result<(String, Tensor), Error> {
    let bytes = std::fs::read(path).map_err(|e| io(path, e))?;
    load::tensor_from_bytes(&bytes)
}

/// Errors of one output against its expected values.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Errors {
    pub max_abs: f64,
    pub max_rel: f64,
    pub max_rel_to_peak: f64,
}

/// Compares one output; returns its errors or the reason it fails.
pub fn compare(ours: &Tensor, want: &Tensor) -> Result<Errors, String> {
    if ours.dtype() != want.dtype() {
        return Err(format!(
            "type {} where {} is expected",
            ours.dtype(),
            want.dtype()
        ));
    }
    if ours.shape != want.shape {
        return Err(format!(
            "shape {:?} where {:?} is expected",
            ours.shape, want.shape
        ));
    }
    if !ours.dtype().is_float() {
        return match (&ours.data, &want.data) {
            (a, b) if a == b => Ok(Errors::default()),
            (a, b) => {
                let (x, y) = (a.to_f64(), b.to_f64());
                let i = x.iter().zip(&y).position(|(p, q)| p != q).unwrap_or(0);
                Err(format!(
                    "element {i} is {} where {} is expected",
                    x[i], y[i]
                ))
            }
        };
    }
    let (a, b) = (ours.data.to_f64(), want.data.to_f64());
    let (mut max_abs, mut max_rel, mut peak) = (0.0f64, 0.0f64, 0.0f64);
    let mut first_bad = None;
    for (i, (&x, &y)) in a.iter().zip(&b).enumerate() {
        if y.is_nan() || x.is_nan() {
            if !(x.is_nan() && y.is_nan()) && first_bad.is_none() {
                first_bad = Some(i);
            }
            continue;
        }
        if y.is_infinite() || x.is_infinite() {
            if x != y && first_bad.is_none() {
                first_bad = Some(i);
            }
            continue;
        }
        let d = (x - y).abs();
        max_abs = max_abs.max(d);
        peak = peak.max(y.abs());
        if y != 0.0 {
            max_rel = max_rel.max(d / y.abs());
        }
        if d > ATOL + RTOL * y.abs() && first_bad.is_none() {
            first_bad = Some(i);
        }
    }
    match first_bad {
        None => Ok(Errors {
            max_abs,
            max_rel,
            max_rel_to_peak: if peak > 0.0 { max_abs / peak } else { max_abs },
        }),
        Some(i) => Err(format!(
            "element {i} is {} where {} is expected (max abs {max_abs:.2e}, max rel {max_rel:.2e})",
            a[i], b[i]
        )),
    }
}

/// Runs one case directory. `save` writes our outputs under `save/<case>/test_data_set_N/`.
pub fn run_case(dir: &Path, save: Option<&Path>) -> CaseResult {
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_else(|| dir.display().to_string());
    let mut result = CaseResult {
        name: name.clone(),
        status: Status::Pass,
        max_abs: 0.0,
        max_rel: 0.0,
        max_rel_to_peak: 0.0,
        data_sets: 0,
    };
    if let Err(e) = run_case_inner(dir, save, &name, &mut result) {
        result.status = if e.is_unsupported() {
            Status::Unsupported(e.to_string())
        } else {
            Status::Fail(e.to_string())
        };
    }
    result
}

fn run_case_inner(
    dir: &Path,
    save: Option<&Path>,
    name: &str,
    result: &mut CaseResult,
) -> Result<(), Error> {
    let graph = load::load_file(&dir.join("model.onnx"))?;
    let sets = data_sets(dir)?;
    if sets.is_empty() {
        return Err(Error::Model("no test_data_set_N folder".into()));
    }
    for (si, set) in sets.iter().enumerate() {
        let mut inputs = Vec::new();
        for (k, p) in numbered(set, "input_")?.iter().enumerate() {
            let (mut n, t) = read_tensor(p)?;
            if n.is_empty() || !graph.inputs.iter().any(|v| v.name == n) {
                n = graph
                    .inputs
                    .get(k)
                    .map(|v| v.name.clone())
                    .ok_or_else(|| Error::Input {
                        name: p.display().to_string(),
                        detail: "more input files than graph inputs".into(),
                    })?;
            }
            inputs.push((n, t));
        }
        let outs = reference::run(&graph, &inputs)?;
        let expected = numbered(set, "output_")?;
        if expected.len() != outs.len() {
            result.status = Status::Fail(format!(
                "{} expected outputs, the graph has {}",
                expected.len(),
                outs.len()
            ));
            return Ok(());
        }
        if let Some(root) = save {
            let d = root.join(name).join(format!("test_data_set_{si}"));
            std::fs::create_dir_all(&d).map_err(|e| io(&d, e))?;
            for (k, (t, o)) in outs.iter().zip(&graph.outputs).enumerate() {
                let p = d.join(format!("output_{k}.pb"));
                std::fs::write(&p, load::tensor_to_bytes(&o.name, t)).map_err(|e| io(&p, e))?;
            }
        }
        for (k, (ours, p)) in outs.iter().zip(&expected).enumerate() {
            let (_, want) = read_tensor(p)?;
            match compare(ours, &want) {
                Ok(e) => {
                    result.max_abs = result.max_abs.max(e.max_abs);
                    result.max_rel = result.max_rel.max(e.max_rel);
                    result.max_rel_to_peak = result.max_rel_to_peak.max(e.max_rel_to_peak);
                }
                Err(why) => {
                    if result.status == Status::Pass {
                        result.status = Status::Fail(format!("data set {si}, output {k}: {why}"));
                    }
                }
            }
        }
        result.data_sets += 1;
    }
    Ok(())
}

/// Expands each path: a case directory (has `model.onnx`) or a directory of case directories.
pub fn collect_cases(paths: &[PathBuf]) -> Result<Vec<PathBuf>, Error> {
    let mut cases = Vec::new();
    for p in paths {
        if p.join("model.onnx").is_file() {
            cases.push(p.clone());
            continue;
        }
        let mut sub: Vec<PathBuf> = std::fs::read_dir(p)
            .map_err(|e| io(p, e))?
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .filter(|d| d.join("model.onnx").is_file())
            .collect();
        if sub.is_empty() {
            return Err(Error::Io {
                path: p.display().to_string(),
                message: "neither a test case (model.onnx) nor a folder of test cases".into(),
            });
        }
        sub.sort();
        cases.extend(sub);
    }
    Ok(cases)
}

/// Totals of a run.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Summary {
    pub passed: usize,
    pub failed: usize,
    pub skipped: usize,
}

/// Runs every case, printing one line each and the totals line. With `strict`, an unsupported
/// case that is not excluded counts as a failure, and so does an excluded case that passes
/// (the exclusion is stale).
pub fn run_all(
    cases: &[PathBuf],
    save: Option<&Path>,
    exclusions: &HashMap<String, String>,
    strict: bool,
    out: &mut dyn std::io::Write,
) -> std::io::Result<Summary> {
    let mut s = Summary::default();
    for dir in cases {
        let mut r = run_case(dir, save);
        if let Some(reason) = exclusions.get(&r.name) {
            r.status = match r.status {
                Status::Pass if strict => Status::Fail(format!(
                    "passes but is excluded ({reason}): remove it from the list"
                )),
                Status::Pass => Status::Pass,
                _ => Status::Excluded(reason.clone()),
            };
        } else if strict {
            if let Status::Unsupported(why) = &r.status {
                r.status = Status::Fail(format!("unsupported and not excluded: {why}"));
            }
        }
        match r.status {
            Status::Pass => s.passed += 1,
            Status::Fail(_) => s.failed += 1,
            Status::Unsupported(_) | Status::Excluded(_) => s.skipped += 1,
        }
        writeln!(out, "{r}")?;
    }
    writeln!(
        out,
        "{} passed, {} failed, {} skipped",
        s.passed, s.failed, s.skipped
    )?;
    Ok(s)
}
