//! What `xalign run` writes, and how: names that cannot escape the output folder or collide,
//! files that appear whole or not at all, and a rule for an output folder that already holds a
//! run.
//!
//! - **Names** come from the frame folder's canonical path (symlinks and `..` resolved), reduced
//!   to `[A-Za-z0-9._-]` with no leading dot, so a name is one plain file name inside `--out`.
//!   Frames whose names agree (the same folder name in two datasets) take their dataset's name
//!   in front (`dataset__frame`), and any that still agree a `-2`, `-3`… suffix in batch order.
//! - **Files** are written to a temporary name in the same folder, flushed to disk, then renamed
//!   over the final name, so a kill or a full disk leaves either the old file or the new one.
//!   A JSON line is formatted first and handed to the OS in one write.
//! - **An output folder that already holds `results.jsonl`** is refused unless the run is told
//!   to resume (frames whose line, found by the frame's canonical path, says `ok` or `degraded`
//!   and whose PNG is present are skipped; new lines are appended) or to overwrite (the old lines and the PNGs they name are removed
//!   first). Both remove the temporary files a killed run left behind.

use std::collections::{HashMap, HashSet};
use std::io::Write;
use std::path::{Path, PathBuf};

/// What to do with an output folder that already holds a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Existing {
    /// Refuse it ([`OutputError::NotEmpty`]).
    #[default]
    Refuse,
    /// Skip the frames already done, append the rest.
    Resume,
    /// Remove the old run's lines and PNGs, then run every frame.
    Overwrite,
}

/// Why the output folder cannot be used.
#[derive(Debug)]
pub enum OutputError {
    /// It already holds `results.jsonl` and neither resume nor overwrite was asked for.
    NotEmpty { dir: PathBuf },
    /// Creating, reading or clearing it failed.
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
}

impl std::fmt::Display for OutputError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            OutputError::NotEmpty { dir } => write!(
                f,
                "{} already holds a run (results.jsonl): pass --resume to finish it or --overwrite \
                 to replace it",
                dir.display()
            ),
            OutputError::Io { path, error } => write!(f, "{}: {error}", path.display()),
        }
    }
}

impl std::error::Error for OutputError {}

impl From<OutputError> for String {
    fn from(e: OutputError) -> Self {
        e.to_string()
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> OutputError + '_ {
    move |error| OutputError::Io {
        path: path.to_path_buf(),
        error,
    }
}

/// The results file's name inside the output folder.
pub const RESULTS: &str = "results.jsonl";

/// `name` reduced to a plain file name: `[A-Za-z0-9._-]`, others `_`; no leading dot; never
/// empty.
pub fn sanitize(name: &str) -> String {
    let mut s: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.starts_with('.') {
        s.replace_range(0..1, "_");
    }
    if s.is_empty() {
        s.push_str("frame");
    }
    s
}

/// The last two components of `dir` (dataset, frame), from its canonical path where it has one.
fn name_parts(dir: &Path) -> (String, String) {
    let path = std::fs::canonicalize(dir).unwrap_or_else(|_| dir.to_path_buf());
    let mut normal = path
        .components()
        .filter_map(|c| match c {
            std::path::Component::Normal(s) => Some(s.to_string_lossy().into_owned()),
            _ => None,
        })
        .collect::<Vec<_>>();
    let frame = normal.pop().unwrap_or_default();
    let dataset = normal.pop().unwrap_or_default();
    (sanitize(&dataset), sanitize(&frame))
}

/// The frame's identity across runs, written as the `path` of its JSON line: its canonical
/// path, or the path as given where it has none (a dangling link).
pub fn frame_key(dir: &Path) -> String {
    std::fs::canonicalize(dir)
        .unwrap_or_else(|_| dir.to_path_buf())
        .to_string_lossy()
        .into_owned()
}

/// One output name per frame folder, in order: unique, each a plain file name (module doc).
pub fn names(dirs: &[PathBuf]) -> Vec<String> {
    let parts: Vec<(String, String)> = dirs.iter().map(|d| name_parts(d)).collect();
    let mut count: HashMap<&str, usize> = HashMap::new();
    for (_, f) in &parts {
        *count.entry(f.as_str()).or_default() += 1;
    }
    let mut taken = HashSet::new();
    let mut out = Vec::with_capacity(dirs.len());
    for (d, f) in &parts {
        let base = if count[f.as_str()] > 1 {
            format!("{d}__{f}")
        } else {
            f.clone()
        };
        let mut name = base.clone();
        let mut k = 1;
        while !taken.insert(name.clone()) {
            k += 1;
            name = format!("{base}-{k}");
        }
        out.push(name);
    }
    out
}

/// Writes `bytes` to `path` whole or not at all: a temporary file beside it, flushed to disk,
/// renamed over `path`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let file_name = path
        .file_name()
        .ok_or_else(|| std::io::Error::other("no file name"))?;
    let tmp = path.with_file_name(format!(
        ".{}.tmp-{}",
        file_name.to_string_lossy(),
        std::process::id()
    ));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Whether `name` is one of [`write_atomic`]'s temporary files (`.NAME.tmp-PID`).
fn is_temporary(name: &str) -> bool {
    name.starts_with('.')
        && name
            .rsplit_once(".tmp-")
            .is_some_and(|(_, pid)| !pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit()))
}

/// Removes the temporary files a killed run left in `dir`.
fn remove_temporaries(dir: &Path) -> Result<(), OutputError> {
    for entry in std::fs::read_dir(dir).map_err(io(dir))?.flatten() {
        if is_temporary(&entry.file_name().to_string_lossy()) {
            let p = entry.path();
            std::fs::remove_file(&p).map_err(io(&p))?;
        }
    }
    Ok(())
}

/// The output folder of a run, opened under an [`Existing`] rule.
pub struct OutputDir {
    dir: PathBuf,
    results: std::fs::File,
    /// Frame paths (as [`frame_key`] gives them) whose line says `ok` or `degraded` and whose
    /// PNG exists (resume only).
    done: HashSet<String>,
}

impl OutputDir {
    pub fn open(dir: &Path, existing: Existing) -> Result<Self, OutputError> {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let results = dir.join(RESULTS);
        let old = match std::fs::read_to_string(&results) {
            Ok(t) => Some(t),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => return Err(io(&results)(e)),
        };
        let mut done = HashSet::new();
        match (&old, existing) {
            (None, _) => {}
            (Some(_), Existing::Refuse) => {
                return Err(OutputError::NotEmpty {
                    dir: dir.to_path_buf(),
                })
            }
            (Some(text), Existing::Resume) => {
                for v in text
                    .lines()
                    .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
                {
                    let (Some(name), Some(status), Some(path)) = (
                        v["frame"].as_str(),
                        v["status"].as_str(),
                        v["path"].as_str(),
                    ) else {
                        continue;
                    };
                    let png = dir.join(format!("{}.png", sanitize(name)));
                    if matches!(status, "ok" | "degraded") && png.is_file() {
                        done.insert(path.to_string());
                    }
                }
            }
            (Some(text), Existing::Overwrite) => {
                for v in text
                    .lines()
                    .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
                {
                    if let Some(name) = v["frame"].as_str() {
                        let png = dir.join(format!("{}.png", sanitize(name)));
                        match std::fs::remove_file(&png) {
                            Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                                return Err(io(&png)(e))
                            }
                            _ => {}
                        }
                    }
                }
                std::fs::remove_file(&results).map_err(io(&results))?;
            }
        }
        if existing != Existing::Refuse {
            remove_temporaries(dir)?;
        }
        let results = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&results)
            .map_err(io(&results))?;
        Ok(OutputDir {
            dir: dir.to_path_buf(),
            results,
            done,
        })
    }

    /// Whether a resumed run already finished the frame in `dir`.
    pub fn is_done(&self, dir: &Path) -> bool {
        self.done.contains(&frame_key(dir))
    }

    /// Where the frame named `name`'s picture goes.
    pub fn png_path(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.png"))
    }

    /// Appends one JSON line in one write.
    pub fn line(&mut self, value: &serde_json::Value) -> std::io::Result<()> {
        let mut text = value.to_string();
        text.push('\n');
        self.results.write_all(text.as_bytes())
    }

    /// The results file's path (for messages).
    pub fn results_path(&self) -> PathBuf {
        self.dir.join(RESULTS)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_plain_unique_file_names() {
        assert_eq!(sanitize(".."), "_.");
        assert_eq!(sanitize(""), "frame");
        assert_eq!(sanitize("a/b c"), "a_b_c");
        assert_eq!(sanitize(".hidden"), "_hidden");
        let dirs = [
            PathBuf::from("/nonexistent/a/frame_1"),
            PathBuf::from("/nonexistent/b/frame_1"),
            PathBuf::from("/nonexistent/a/frame_1"),
            PathBuf::from("/nonexistent/c/frame_2"),
        ];
        assert_eq!(
            names(&dirs),
            ["a__frame_1", "b__frame_1", "a__frame_1-2", "frame_2"]
        );
    }

    #[test]
    fn temporaries_are_recognized_by_their_form() {
        assert!(is_temporary(".frame_1.png.tmp-4242"));
        assert!(!is_temporary("frame_1.png"));
        assert!(!is_temporary(".frame_1.png.tmp-"));
        assert!(!is_temporary(".x.tmp-12a"));
    }

    #[test]
    fn an_atomic_write_replaces_whole_and_leaves_no_temporary() {
        let d = std::env::temp_dir().join(format!("xalign-atomic-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        let p = d.join("x.png");
        write_atomic(&p, b"old").unwrap();
        write_atomic(&p, b"new bytes").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"new bytes");
        assert_eq!(std::fs::read_dir(&d).unwrap().count(), 1);
        std::fs::remove_dir_all(&d).unwrap();
    }
}
