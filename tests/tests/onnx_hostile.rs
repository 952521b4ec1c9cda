//! Malformed ONNX files: every truncation point class and thousands of byte flips of a real
//! PyTorch export must give an error or a valid graph — never a panic, never an unbounded
//! allocation. Graphs that still load are run on the case's inputs, which must also fail
//! cleanly or succeed.

use std::path::Path;
use xalign_cli::onnx::load;
use xalign_cli::reference;
use xalign_cli::tensor::Tensor;

fn case() -> (Vec<u8>, Vec<Tensor>) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("golden/onnx/cases/xalign_pose_dcn_fuser");
    let model = std::fs::read(dir.join("model.onnx")).unwrap();
    let inputs = (0..3)
        .map(|k| {
            let b = std::fs::read(dir.join(format!("test_data_set_0/input_{k}.pb"))).unwrap();
            load::tensor_from_bytes(&b).unwrap().1
        })
        .collect();
    (model, inputs)
}

/// Loads and, if that works, runs; returns whether it loaded.
fn try_model(bytes: &[u8], inputs: &[Tensor]) -> bool {
    match load::load_bytes(bytes) {
        Err(e) => {
            assert!(!e.to_string().is_empty());
            false
        }
        Ok(g) => {
            let named: Vec<(String, Tensor)> = g
                .inputs
                .iter()
                .zip(inputs)
                .map(|(v, t)| (v.name.clone(), t.clone()))
                .collect();
            let _ = reference::run(&g, &named);
            true
        }
    }
}

#[test]
fn truncated_files_fail_cleanly() {
    let (model, inputs) = case();
    assert!(try_model(&model, &inputs), "the intact file loads");
    let mut loaded = 0;
    let mut lengths: Vec<usize> = (0..512.min(model.len())).collect();
    lengths.extend((512..model.len()).step_by(331));
    for &n in &lengths {
        if try_model(&model[..n], &inputs) {
            loaded += 1;
        }
    }
    // A protobuf cut between fields decodes; most cuts land inside one.
    assert!(
        loaded < lengths.len() / 2,
        "{loaded} of {} truncations loaded",
        lengths.len()
    );
}

#[test]
fn byte_flips_fail_cleanly() {
    let (model, inputs) = case();
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let mut rejected = 0;
    for _ in 0..700 {
        let mut m = model.clone();
        for _ in 0..1 + next() % 3 {
            let i = (next() % m.len() as u64) as usize;
            m[i] ^= 1 << (next() % 8);
        }
        if !try_model(&m, &inputs) {
            rejected += 1;
        }
    }
    // Flips inside weight data change numbers, not structure; the rest must be caught.
    assert!(rejected > 0, "no flip was rejected");
}

#[test]
fn garbage_is_not_onnx() {
    for bytes in [
        &b""[..],
        b"\x00",
        b"\xff\xff\xff\xff",
        b"not an onnx file at all",
    ] {
        assert!(load::load_bytes(bytes).is_err());
    }
}
