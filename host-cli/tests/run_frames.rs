//! `xalign run` over a folder with bad frames mixed in: every good frame gets its PNG and JSON
//! line, every bad one is reported by name with its reason, nothing else is lost, and the exit
//! status says that something failed. Uses the shipped model (`weights/concat/model.xam`).

mod common;

use common::results;
use std::path::{Path, PathBuf};
use std::process::Command;
use xalign_cli::synth::{self, SynthConfig};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("xalign-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn frame(root: &Path, k: usize) -> PathBuf {
    root.join(synth::frame_dir_name(k))
}

#[test]
fn bad_frames_are_reported_and_the_rest_still_run() {
    let root = tmp("frames");
    let cfg = SynthConfig {
        frames: 8,
        seed: 77,
        image_width: 176,
        image_height: 96,
        first: 0,
    };
    synth::generate(&root, &cfg, &|| {}).unwrap();
    // 1: a camera file is missing.
    std::fs::remove_file(frame(&root, 1).join("CAM_BACK.png")).unwrap();
    // 2: lidar.bin is truncated mid-record (runs, degraded).
    let lidar = frame(&root, 2).join("lidar.bin");
    let bytes = std::fs::read(&lidar).unwrap();
    std::fs::write(&lidar, &bytes[..bytes.len() - 7]).unwrap();
    // 3: NaN and infinite points (runs, degraded: dropped and counted).
    let lidar = frame(&root, 3).join("lidar.bin");
    let mut bytes = std::fs::read(&lidar).unwrap();
    for (k, v) in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY]
        .iter()
        .enumerate()
    {
        bytes[k * 20..k * 20 + 4].copy_from_slice(&v.to_le_bytes());
    }
    std::fs::write(&lidar, bytes).unwrap();
    // 4: a singular camera matrix.
    let calib = frame(&root, 4).join("calib.json");
    let mut c: serde_json::Value = serde_json::from_slice(&std::fs::read(&calib).unwrap()).unwrap();
    c["cameras"][2]["intrinsics"] =
        serde_json::json!([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]);
    std::fs::write(&calib, c.to_string()).unwrap();
    // 5: a camera image of the wrong size.
    synth::write_png(
        &frame(&root, 5).join("CAM_FRONT.png"),
        100,
        50,
        3,
        &vec![128; 100 * 50 * 3],
    )
    .unwrap();
    // 6: calib.json is not JSON.
    std::fs::write(frame(&root, 6).join("calib.json"), b"{ not json").unwrap();
    // 7: a PNG that is not a PNG.
    std::fs::write(
        frame(&root, 7).join("CAM_FRONT_LEFT.png"),
        b"\x89PNG garbage",
    )
    .unwrap();
    // And a folder that only looks like a frame.
    std::fs::create_dir_all(frame(&root, 8)).unwrap();

    let out = tmp("run-out");
    let status = Command::new(env!("CARGO_BIN_EXE_xalign"))
        .args(["run", "--model"])
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/concat/model.xam"))
        .arg(&root)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&status.stdout);
    assert_eq!(
        status.status.code(),
        Some(1),
        "{stdout}\n{}",
        String::from_utf8_lossy(&status.stderr)
    );
    let lines = results(&out);
    assert_eq!(lines.len(), 9, "{stdout}");
    let by_name = |k: usize| {
        lines
            .iter()
            .find(|l| l["frame"] == synth::frame_dir_name(k).as_str())
            .unwrap()
            .clone()
    };
    for k in [0usize, 2, 3] {
        let l = by_name(k);
        assert!(
            out.join(format!("{}.png", synth::frame_dir_name(k)))
                .is_file(),
            "frame {k}"
        );
        assert!(l["miou"].as_f64().is_some());
        assert!(l["lidar"]["kept"].as_i64().unwrap() > 1000);
    }
    assert_eq!(by_name(0)["status"], "ok");
    assert_eq!(by_name(2)["status"], "degraded");
    assert_eq!(by_name(2)["lidar"]["trailing_bytes"], 13);
    assert_eq!(by_name(3)["status"], "degraded");
    assert_eq!(by_name(3)["lidar"]["non_finite"], 3);
    let reasons = [
        (1, "CAM_BACK.png"),
        (4, "CAM_FRONT_LEFT is unusable"),
        (5, "image is 100x50, the model takes 176x96"),
        (6, "calib.json"),
        (7, "CAM_FRONT_LEFT.png: not a usable image"),
        (8, "calib.json"),
    ];
    for (k, why) in reasons {
        let l = by_name(k);
        assert_eq!(l["status"], "error", "frame {k}");
        assert!(
            l["error"].as_str().unwrap().contains(why),
            "frame {k}: {}",
            l["error"]
        );
        assert!(!out
            .join(format!("{}.png", synth::frame_dir_name(k)))
            .exists());
        assert!(
            stdout.contains(&format!("failed {}", synth::frame_dir_name(k))),
            "{stdout}"
        );
    }
    std::fs::remove_dir_all(&root).unwrap();
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn a_clean_run_exits_zero_and_a_model_that_is_not_one_exits_two() {
    let root = tmp("clean");
    let cfg = SynthConfig {
        frames: 2,
        seed: 78,
        image_width: 176,
        image_height: 96,
        first: 0,
    };
    synth::generate(&root, &cfg, &|| {}).unwrap();
    let out = tmp("clean-out");
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/concat/model.xam");
    let run = |model: &Path| {
        Command::new(env!("CARGO_BIN_EXE_xalign"))
            .args(["run", "--model"])
            .arg(model)
            .arg(&root)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap()
    };
    let ok = run(&model);
    assert_eq!(
        ok.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    assert_eq!(results(&out).len(), 2);
    // The per-node profile of the same model on the same frames; with the manifest, the f32
    // reference pipeline's time per ONNX op type too.
    let profile = |manifest: Option<PathBuf>| {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_xalign"));
        cmd.args(["profile", "--model"]).arg(&model).arg(&root);
        if let Some(m) = manifest {
            cmd.arg("--manifest").arg(m);
        }
        let prof = cmd.output().unwrap();
        assert!(
            prof.status.success(),
            "{}",
            String::from_utf8_lossy(&prof.stderr)
        );
        String::from_utf8_lossy(&prof.stdout).into_owned()
    };
    let text = profile(None);
    assert!(
        text.contains("ms per invoke") && text.contains("voxel_pool") && text.contains("pillars"),
        "{text}"
    );
    let text = profile(Some(model.with_file_name("manifest.toml")));
    let f32_part = text.split("f32 reference pipeline").nth(1).unwrap_or("");
    assert!(
        f32_part.contains("median over 2 frames")
            && f32_part.contains("Conv")
            && f32_part.contains("(LSS, pillars, rest)"),
        "{text}"
    );
    let junk = root.join("junk.xam");
    std::fs::write(&junk, b"XAM\x01 not really").unwrap();
    let bad = run(&junk);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("junk.xam"));
    std::fs::remove_dir_all(&root).unwrap();
    std::fs::remove_dir_all(&out).unwrap();
}
