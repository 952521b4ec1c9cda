//! The host CLI against hostile or unlucky inputs around the core: a model whose metadata
//! disagrees with its graph, frame folders that are missing, dangling or looping, frames that
//! collide by name or name an escape, and non-regular files. Each case asserts the exact status
//! and message, and that the good frames of the same batch still get their PNG and JSON line.

mod common;

use common::results;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use xalign_cli::synth::{self, SynthConfig};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("xalign-hostile-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn shipped() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/concat/model.xam")
}

fn frames(root: &Path, n: usize, seed: u64) {
    let cfg = SynthConfig {
        frames: n,
        seed,
        image_width: 176,
        image_height: 96,
        first: 0,
    };
    synth::generate(root, &cfg, &|| {}).unwrap();
}

fn xalign(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_xalign"))
        .args(args)
        .output()
        .unwrap()
}

fn text(o: &Output) -> String {
    format!(
        "status {:?}\n{}\n{}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// The shipped model with its `xalign.meta` JSON edited by `edit`, rewritten in place (padded
/// with spaces to its length) and the file's CRC recomputed, so only the metadata is wrong.
fn with_meta(dir: &Path, edit: impl Fn(&mut serde_json::Value)) -> PathBuf {
    let mut bytes = std::fs::read(shipped()).unwrap();
    let start = bytes
        .windows(8)
        .position(|w| w == b"{\"name\":")
        .expect("the metadata JSON");
    let len = bytes[start..].iter().position(|&b| b == 0).unwrap();
    let mut meta: serde_json::Value = serde_json::from_slice(&bytes[start..start + len]).unwrap();
    edit(&mut meta);
    let mut new = serde_json::to_vec(&meta).unwrap();
    assert!(new.len() <= len, "the edited metadata must not grow");
    new.resize(len, b' ');
    bytes[start..start + len].copy_from_slice(&new);
    let crc = xalign_core::model::format::crc32(&bytes[16..]);
    bytes[12..16].copy_from_slice(&crc.to_le_bytes());
    std::fs::create_dir_all(dir).unwrap();
    let path = dir.join("edited.xam");
    std::fs::write(&path, bytes).unwrap();
    path
}

#[test]
fn metadata_that_disagrees_with_the_graph_is_a_typed_error_not_a_panic() {
    let root = tmp("meta");
    frames(&root.join("frames"), 1, 90);
    type Edit = fn(&mut serde_json::Value);
    let cases: [(&str, Edit); 5] = [
        ("lidar_capacity", |m| m["lidar_capacity"] = 90000.into()),
        ("output_cells/classes", |m| m["output_cells"] = 400.into()),
        ("output_cells/classes", |m| {
            m["classes"].as_array_mut().unwrap().pop();
        }),
        ("image_width/image_height", |m| {
            m["image_width"] = 352.into()
        }),
        ("mean/std", |m| m["std"][1] = 0.0.into()),
    ];
    for (field, edit) in cases {
        let model = with_meta(&root, edit);
        for cmd in ["run", "profile", "eval"] {
            let out = root.join("out");
            let o = match cmd {
                "run" => xalign(&[
                    "run".as_ref(),
                    "--model".as_ref(),
                    model.as_os_str(),
                    "--out".as_ref(),
                    out.as_os_str(),
                    root.join("frames").as_os_str(),
                ]),
                _ => xalign(&[
                    cmd.as_ref(),
                    "--model".as_ref(),
                    model.as_os_str(),
                    root.join("frames").as_os_str(),
                ]),
            };
            let t = text(&o);
            assert_ne!(o.status.code(), Some(101), "{cmd} {field}: panicked\n{t}");
            assert!(!o.status.success(), "{cmd} {field}\n{t}");
            assert!(
                t.contains(&format!(
                    "xalign.meta field {field} disagrees with the model"
                )),
                "{cmd} {field}\n{t}"
            );
        }
    }
    std::fs::remove_dir_all(&root).unwrap();
}

fn run(model: &Path, out: &Path, paths: &[&Path], extra: &[&str]) -> Output {
    let mut args: Vec<&std::ffi::OsStr> = vec![
        "run".as_ref(),
        "--model".as_ref(),
        model.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ];
    args.extend(extra.iter().map(|a| std::ffi::OsStr::new(*a)));
    args.extend(paths.iter().map(|p| p.as_os_str()));
    xalign(&args)
}

/// The names of the entries of `dir`, sorted.
fn names_in(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

fn line_for<'a>(lines: &'a [serde_json::Value], frame: &str) -> &'a serde_json::Value {
    lines
        .iter()
        .find(|l| l["frame"] == frame)
        .unwrap_or_else(|| panic!("no line for {frame}: {lines:?}"))
}

/// Every path named on the command line gets exactly one line: a folder without `calib.json`
/// or frames, a dangling symlink, a symlink loop and a FIFO among the sweep's files each fail by
/// name with their reason, and the good frames around them still get their PNG and line.
#[cfg(unix)]
#[test]
fn every_named_frame_is_accounted_for() {
    let root = tmp("account");
    frames(&root.join("ds"), 2, 91);
    let good = root.join("ds").join(synth::frame_dir_name(0));
    let empty = root.join("empty_folder");
    std::fs::create_dir_all(&empty).unwrap();
    let dangling = root.join("dangling");
    std::os::unix::fs::symlink(root.join("nowhere"), &dangling).unwrap();
    let (l1, l2) = (root.join("loop1"), root.join("loop2"));
    std::os::unix::fs::symlink(&l2, &l1).unwrap();
    std::os::unix::fs::symlink(&l1, &l2).unwrap();
    let fifo = root.join("fifo_frame");
    std::fs::create_dir_all(&fifo).unwrap();
    for f in std::fs::read_dir(&good).unwrap().flatten() {
        if f.file_name() != "lidar.bin" && f.path().is_file() {
            std::fs::copy(f.path(), fifo.join(f.file_name())).unwrap();
        }
    }
    let made = Command::new("mkfifo")
        .arg(fifo.join("lidar.bin"))
        .status()
        .unwrap();
    assert!(made.success());
    let out = root.join("out");
    let o = run(
        &shipped(),
        &out,
        &[&good, &empty, &dangling, &l1, &fifo, &root.join("ds")],
        &[],
    );
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    let lines = results(&out);
    // good, 4 bad, and the data set's two frames (good again under another name).
    assert_eq!(lines.len(), 7, "{t}");
    for (name, why) in [
        ("empty_folder", "calib.json: No such file"),
        ("dangling", "calib.json: No such file"),
        ("loop1", "Too many levels of symbolic links"),
        ("fifo_frame", "lidar.bin: not a regular file"),
    ] {
        let l = line_for(&lines, name);
        assert_eq!(l["status"], "error", "{name}");
        assert!(l["error"].as_str().unwrap().contains(why), "{name}: {l}");
        assert!(t.contains(&format!("failed {name}")), "{t}");
    }
    let ok: Vec<_> = lines.iter().filter(|l| l["status"] == "ok").collect();
    assert_eq!(ok.len(), 3, "{t}");
    for l in ok {
        let png = out.join(format!("{}.png", l["frame"].as_str().unwrap()));
        assert!(png.is_file(), "{}", png.display());
    }
    std::fs::remove_dir_all(&root).unwrap();
}

/// Output names stay inside `--out` and never collide: the same folder name in two data sets,
/// a path ending in `..`, and a folder whose name has a space and starts with a dot.
#[test]
fn output_names_cannot_escape_or_collide() {
    let root = tmp("names");
    frames(&root.join("a"), 1, 92);
    frames(&root.join("b"), 1, 93);
    let odd = root.join(".odd name");
    std::fs::rename(root.join("b").join(synth::frame_dir_name(0)), &odd).unwrap();
    frames(&root.join("b"), 1, 93);
    let f = synth::frame_dir_name(0);
    let dotdot = root.join("a").join(&f).join("..");
    let out = root.join("out");
    let o = run(
        &shipped(),
        &out,
        &[
            &root.join("a").join(&f),
            &root.join("b").join(&f),
            &odd,
            &dotdot,
        ],
        &[],
    );
    let t = text(&o);
    assert_eq!(o.status.code(), Some(0), "{t}");
    let pngs: Vec<String> = names_in(&out)
        .into_iter()
        .filter(|n| n.ends_with(".png"))
        .collect();
    // `a/frame/..` is the data set `a`: its one frame again, under its own name.
    assert_eq!(
        pngs,
        [
            "_odd_name.png".to_string(),
            format!("a__{f}-2.png"),
            format!("a__{f}.png"),
            format!("b__{f}.png"),
        ],
        "{t}"
    );
    // Nothing was written beside `--out`.
    assert_eq!(names_in(&root), [".odd name", "a", "b", "out"]);
    assert_eq!(results(&out).len(), 4);
    std::fs::remove_dir_all(&root).unwrap();
}

/// A second run into the same `--out` is refused unless told to resume or overwrite; resume
/// runs only what is missing, overwrite removes the old run's PNGs; no temporary file is left.
#[test]
fn a_rerun_resumes_overwrites_or_is_refused() {
    let root = tmp("rerun");
    frames(&root.join("ds"), 3, 94);
    let f = |k| root.join("ds").join(synth::frame_dir_name(k));
    let out = root.join("out");
    let first = run(&shipped(), &out, &[&f(0), &f(1)], &[]);
    assert_eq!(first.status.code(), Some(0), "{}", text(&first));
    let refused = run(&shipped(), &out, &[&root.join("ds")], &[]);
    let t = text(&refused);
    assert_eq!(refused.status.code(), Some(2), "{t}");
    assert!(
        t.contains("already holds a run") && t.contains("--resume"),
        "{t}"
    );
    assert_eq!(results(&out).len(), 2, "the refused run touched nothing");
    let resumed = run(&shipped(), &out, &[&root.join("ds")], &["--resume"]);
    let t = text(&resumed);
    assert_eq!(resumed.status.code(), Some(0), "{t}");
    assert!(t.contains("1 ok") && t.contains("2 already done"), "{t}");
    let lines = results(&out);
    assert_eq!(lines.len(), 3);
    let names: std::collections::BTreeSet<_> =
        lines.iter().map(|l| l["frame"].as_str().unwrap()).collect();
    assert_eq!(names.len(), 3, "{lines:?}");
    let over = run(&shipped(), &out, &[&f(2)], &["--overwrite"]);
    assert_eq!(over.status.code(), Some(0), "{}", text(&over));
    assert_eq!(
        names_in(&out),
        [
            format!("{}.png", synth::frame_dir_name(2)),
            "results.jsonl".into()
        ]
    );
    std::fs::remove_dir_all(&root).unwrap();
}

/// Files past what a frame can use: a `calib.json` over its bound is an error naming it; a
/// sweep longer than the model's input is read only up to the capacity and the rest is
/// reported as points past the capacity.
#[test]
fn oversized_files_are_bounded() {
    let root = tmp("sizes");
    frames(&root.join("ds"), 2, 95);
    let f = |k| root.join("ds").join(synth::frame_dir_name(k));
    let calib = f(0).join("calib.json");
    let mut c = std::fs::read(&calib).unwrap();
    c.extend(std::iter::repeat_n(b' ', 2 << 20));
    std::fs::write(&calib, c).unwrap();
    let lidar = f(1).join("lidar.bin");
    let sweep = std::fs::read(&lidar).unwrap();
    // The shipped models hold 40 000 points; make it 50 000 whole records.
    let mut long = Vec::new();
    while long.len() < 50_000 * 20 {
        long.extend_from_slice(&sweep);
    }
    long.truncate(50_000 * 20);
    std::fs::write(&lidar, long).unwrap();
    let out = root.join("out");
    let o = run(&shipped(), &out, &[&f(0), &f(1)], &[]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    let lines = results(&out);
    let l0 = line_for(&lines, &synth::frame_dir_name(0));
    assert!(
        l0["error"]
            .as_str()
            .unwrap()
            .contains("calib.json: larger than the 1048576 bytes"),
        "{l0}"
    );
    let l1 = line_for(&lines, &synth::frame_dir_name(1));
    assert_eq!(l1["status"], "degraded", "{l1}");
    assert_eq!(l1["lidar"]["over_capacity"], 10_000, "{l1}");
    std::fs::remove_dir_all(&root).unwrap();
}

/// A header that declares an arena past the host's limit is refused with a typed error before
/// anything is allocated, not an abort.
#[test]
fn an_oversized_arena_is_an_error_not_an_abort() {
    let root = tmp("arena");
    frames(&root.join("ds"), 1, 96);
    let mut bytes = std::fs::read(shipped()).unwrap();
    bytes[16..20].copy_from_slice(&0xC000_0000u32.to_le_bytes());
    let crc = xalign_core::model::format::crc32(&bytes[16..]);
    bytes[12..16].copy_from_slice(&crc.to_le_bytes());
    let model = root.join("big.xam");
    std::fs::write(&model, bytes).unwrap();
    let o = run(&model, &root.join("out"), &[&root.join("ds")], &[]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    assert!(
        t.contains("arena of 3221225") && t.contains("cannot be allocated"),
        "{t}"
    );
    std::fs::remove_dir_all(&root).unwrap();
}

/// `run` killed (SIGKILL) at random moments, again and again, each time resumed: every line of
/// `results.jsonl` stays whole JSON, every PNG a line names decodes whole, no temporary file is
/// left after the resume that completes, and in the end every frame has exactly one good line.
#[cfg(unix)]
#[test]
fn killed_runs_never_leave_a_torn_line_or_png() {
    let root = tmp("kill");
    let n = 6;
    frames(&root.join("ds"), n, 97);
    let out = root.join("out");
    let mut seed = 0x9e37_79b9_u64;
    for round in 0..10 {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_xalign"));
        cmd.args(["run", "--model"])
            .arg(shipped())
            .arg("--out")
            .arg(&out)
            .arg(root.join("ds"))
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null());
        if round > 0 {
            cmd.arg("--resume");
        }
        let mut child = cmd.spawn().unwrap();
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        std::thread::sleep(std::time::Duration::from_millis(30 + (seed >> 33) % 900));
        let _ = child.kill();
        let _ = child.wait();
        if let Ok(text) = std::fs::read_to_string(out.join("results.jsonl")) {
            for line in text.lines() {
                let v: serde_json::Value = serde_json::from_str(line)
                    .unwrap_or_else(|e| panic!("round {round}: torn line {line:?}: {e}"));
                if v["status"] == "ok" {
                    let png = out.join(format!("{}.png", v["frame"].as_str().unwrap()));
                    xalign_cli::frames::decode_png(&png)
                        .unwrap_or_else(|e| panic!("round {round}: {e}"));
                }
            }
        }
    }
    let last = run(&shipped(), &out, &[&root.join("ds")], &["--resume"]);
    assert_eq!(last.status.code(), Some(0), "{}", text(&last));
    let lines = results(&out);
    let mut done: Vec<&str> = lines
        .iter()
        .filter(|l| l["status"] == "ok")
        .map(|l| l["frame"].as_str().unwrap())
        .collect();
    done.sort();
    done.dedup();
    assert_eq!(done.len(), n, "{lines:?}");
    for entry in std::fs::read_dir(&out).unwrap().flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        assert!(!name.starts_with('.'), "left behind: {name}");
        if name.ends_with(".png") {
            xalign_cli::frames::decode_png(&entry.path()).unwrap();
        }
    }
    std::fs::remove_dir_all(&root).unwrap();
}

/// A sweep whose every point lies outside the model's grid runs, but is reported `degraded`
/// with the reason, not `ok` with nothing kept.
#[test]
fn a_sweep_that_keeps_nothing_is_degraded() {
    let root = tmp("farsweep");
    frames(&root.join("ds"), 1, 98);
    let f = root.join("ds").join(synth::frame_dir_name(0));
    let lidar = f.join("lidar.bin");
    let mut bytes = std::fs::read(&lidar).unwrap();
    for rec in bytes.chunks_exact_mut(20) {
        let x = f32::from_le_bytes(rec[0..4].try_into().unwrap());
        rec[0..4].copy_from_slice(&(x + 1000.0).to_le_bytes());
    }
    std::fs::write(&lidar, bytes).unwrap();
    let out = root.join("out");
    let o = run(&shipped(), &out, &[&f], &[]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    let lines = results(&out);
    assert_eq!(lines[0]["status"], "degraded", "{t}");
    assert_eq!(lines[0]["lidar"]["kept"], 0);
    assert!(
        lines[0]["warnings"][0]
            .as_str()
            .unwrap()
            .contains("fell inside the model's grid"),
        "{}",
        lines[0]
    );
    std::fs::remove_dir_all(&root).unwrap();
}

/// A camera PNG whose header claims 8000 × 8000 pixels (its data a single pixel's) is refused
/// by its header's size, before any pixel is decoded or a buffer for them allocated.
#[test]
fn a_camera_image_is_sized_from_its_header_before_decoding() {
    let root = tmp("pngsize");
    frames(&root.join("ds"), 1, 99);
    let f = root.join("ds").join(synth::frame_dir_name(0));
    let mut png = xalign_cli::synth::encode_png(1, 1, 3, &[1, 2, 3]).unwrap();
    // IHDR: length (4) "IHDR" (4) width (4) height (4) … CRC over type and data.
    assert_eq!(&png[12..16], b"IHDR");
    png[16..20].copy_from_slice(&8000u32.to_be_bytes());
    png[20..24].copy_from_slice(&8000u32.to_be_bytes());
    let crc = xalign_core::model::format::crc32(&png[12..29]);
    png[29..33].copy_from_slice(&crc.to_be_bytes());
    std::fs::write(f.join("CAM_FRONT.png"), png).unwrap();
    let out = root.join("out");
    let o = run(&shipped(), &out, &[&f], &[]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    let lines = results(&out);
    assert!(
        lines[0]["error"]
            .as_str()
            .unwrap()
            .contains("CAM_FRONT.png: image is 8000x8000, the model takes 176x96"),
        "{}",
        lines[0]
    );
    std::fs::remove_dir_all(&root).unwrap();
}

/// A frame whose PNG cannot be written (a folder stands at its name) fails alone, with the
/// write's reason; the frames after it in the batch still run and write.
#[test]
fn a_failed_write_fails_that_frame_not_the_batch() {
    let root = tmp("writefail");
    frames(&root.join("ds"), 3, 100);
    let out = root.join("out");
    std::fs::create_dir_all(out.join(format!("{}.png", synth::frame_dir_name(0)))).unwrap();
    std::fs::write(out.join("results.jsonl"), b"").unwrap();
    let o = run(&shipped(), &out, &[&root.join("ds")], &["--resume"]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    let lines = results(&out);
    assert_eq!(lines.len(), 3, "{t}");
    let bad = line_for(&lines, &synth::frame_dir_name(0));
    assert_eq!(bad["status"], "error");
    assert!(
        bad["error"].as_str().unwrap().starts_with("writing "),
        "{bad}"
    );
    for k in [1, 2] {
        let name = synth::frame_dir_name(k);
        assert_eq!(line_for(&lines, &name)["status"], "ok", "{t}");
        xalign_cli::frames::decode_png(&out.join(format!("{name}.png"))).unwrap();
    }
    std::fs::remove_dir_all(&root).unwrap();
}
