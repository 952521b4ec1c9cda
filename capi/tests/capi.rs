//! The C ABI from Rust: the same calls a C integrator makes, on a compiled PyTorch export, and
//! every error path (null pointers, misalignment, short arena with the size reported, bad
//! indices, corrupt model).

use std::path::PathBuf;
use xalign_capi::*;
use xalign_cli::onnx::load_file;
use xalign_cli::xam::builder::AlignedBytes;
use xalign_cli::xam::compile::compile;
use xalign_cli::xam::samples::load_samples;
use xalign_core::model::{Interpreter, Model};

fn model() -> Vec<u8> {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/golden/xam/small_bev");
    let g = load_file(&d.join("model.onnx")).unwrap();
    let sets: Vec<PathBuf> = (0..4)
        .map(|k| d.join(format!("test_data_set_{k}")))
        .collect();
    compile(&g, &load_samples(&g, &sets).unwrap())
        .unwrap()
        .bytes
}

#[test]
fn c_abi_runs_a_model_like_the_rust_api() {
    let bytes = model();
    let m = AlignedBytes::new(&bytes);
    let (mp, ml) = (m.as_slice().as_ptr(), m.as_slice().len());
    // SAFETY (whole test): every pointer passed is valid for the lengths given.
    let needed = unsafe { xalign_arena_needed(mp, ml) };
    let model_arena = Model::parse(m.as_slice()).unwrap().arena_bytes();
    assert_eq!(needed, model_arena + XALIGN_HANDLE_BYTES);
    // No attention node: no table bytes; and no model, no size.
    let parsed = Model::parse(m.as_slice()).unwrap();
    assert_eq!(unsafe { xalign_arena_with_tables(mp, ml) }, needed);
    assert_eq!(Interpreter::table_bytes(&parsed), 0);
    assert_eq!(unsafe { xalign_arena_with_tables(std::ptr::null(), 0) }, 0);
    // Too small: the status and the size needed.
    let mut small = AlignedBytes::zeroed(needed - 16);
    let mut h = std::ptr::null_mut();
    let mut want = 0usize;
    let s = unsafe {
        xalign_init(
            mp,
            ml,
            small.as_mut_slice().as_mut_ptr(),
            needed - 16,
            &mut h,
            &mut want,
        )
    };
    assert_eq!((s, want), (XalignStatus::ArenaTooSmall, needed));
    let mut arena = AlignedBytes::zeroed(needed + 16);
    // Misaligned arena.
    let a = arena.as_mut_slice();
    let s = unsafe {
        xalign_init(
            mp,
            ml,
            a.as_mut_ptr().add(1),
            needed,
            &mut h,
            std::ptr::null_mut(),
        )
    };
    assert_eq!(s, XalignStatus::Misaligned);
    let s = unsafe { xalign_init(mp, ml, a.as_mut_ptr(), needed, &mut h, std::ptr::null_mut()) };
    assert_eq!(s, XalignStatus::Ok);
    let mut t = XalignTensor {
        data: std::ptr::null_mut(),
        bytes: 0,
        dtype: 0,
        rank: 0,
        dims: [0; 4],
        scale: 0.0,
        zero_point: 0,
    };
    assert_eq!(unsafe { xalign_input(h, 0, &mut t) }, XalignStatus::Ok);
    assert_eq!((t.dtype, t.rank, t.dims), (1, 4, [1, 16, 16, 8]));
    let pattern: Vec<u8> = (0..t.bytes).map(|k| (k * 7) as u8).collect();
    unsafe { std::ptr::copy_nonoverlapping(pattern.as_ptr(), t.data, t.bytes) };
    assert_eq!(
        unsafe { xalign_input(h, 1, &mut t) },
        XalignStatus::NoSuchTensor
    );
    assert_eq!(unsafe { xalign_invoke(h) }, XalignStatus::Ok);
    assert_eq!(unsafe { xalign_output(h, 0, &mut t) }, XalignStatus::Ok);
    let got = unsafe { std::slice::from_raw_parts(t.data, t.bytes) }.to_vec();
    // The same through the Rust API.
    let mut arena2 = AlignedBytes::zeroed(model_arena);
    let mut it =
        Interpreter::new(Model::parse(m.as_slice()).unwrap(), arena2.as_mut_slice()).unwrap();
    it.input_mut(0).unwrap().copy_from_slice(&pattern);
    it.invoke().unwrap();
    assert_eq!(it.output(0).unwrap(), &got[..]);
    // Null pointers and a corrupt model.
    assert_eq!(
        unsafe { xalign_invoke(std::ptr::null_mut()) },
        XalignStatus::NullPointer
    );
    assert_eq!(
        unsafe { xalign_output(h, 0, std::ptr::null_mut()) },
        XalignStatus::NullPointer
    );
    assert_eq!(
        unsafe {
            xalign_init(
                std::ptr::null(),
                0,
                a.as_mut_ptr(),
                needed,
                &mut h,
                std::ptr::null_mut(),
            )
        },
        XalignStatus::NullPointer
    );
    let mut bad = bytes.clone();
    bad[200] ^= 0x40;
    let b = AlignedBytes::new(&bad);
    let mut h2 = std::ptr::null_mut();
    let s = unsafe {
        xalign_init(
            b.as_slice().as_ptr(),
            bad.len(),
            a.as_mut_ptr(),
            needed,
            &mut h2,
            std::ptr::null_mut(),
        )
    };
    assert_eq!(s, XalignStatus::BadModel);
    assert_eq!(
        unsafe { xalign_arena_needed(b.as_slice().as_ptr(), bad.len()) },
        0
    );
    let msg = unsafe { std::ffi::CStr::from_ptr(xalign_status_message(5)) };
    assert_eq!(
        msg.to_str().unwrap(),
        "arena smaller than xalign_arena_needed"
    );
}

/// A PyTorch export compiled on its own data sets (the first four, or all there are).
fn compiled(dir: &str) -> Vec<u8> {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(dir);
    let g = load_file(&d.join("model.onnx")).unwrap();
    let sets: Vec<PathBuf> = (0..4)
        .map(|k| d.join(format!("test_data_set_{k}")))
        .filter(|p| p.is_dir())
        .collect();
    compile(&g, &load_samples(&g, &sets).unwrap())
        .unwrap()
        .bytes
}

/// Every input filled with a pattern through the C ABI, invoked, every output compared with the
/// Rust interpreter's on the same bytes.
fn c_abi_equals_rust(bytes: &[u8]) {
    let m = AlignedBytes::new(bytes);
    let (mp, ml) = (m.as_slice().as_ptr(), m.as_slice().len());
    // SAFETY (whole function): every pointer passed is valid for the lengths given.
    let needed = unsafe { xalign_arena_with_tables(mp, ml) };
    let mut arena = AlignedBytes::zeroed(needed);
    let mut h = std::ptr::null_mut();
    let s = unsafe {
        xalign_init(
            mp,
            ml,
            arena.as_mut_slice().as_mut_ptr(),
            needed,
            &mut h,
            std::ptr::null_mut(),
        )
    };
    assert_eq!(s, XalignStatus::Ok);
    let mut t = XalignTensor {
        data: std::ptr::null_mut(),
        bytes: 0,
        dtype: 0,
        rank: 0,
        dims: [0; 4],
        scale: 0.0,
        zero_point: 0,
    };
    let mut patterns = Vec::new();
    for i in 0.. {
        if unsafe { xalign_input(h, i, &mut t) } != XalignStatus::Ok {
            break;
        }
        let p: Vec<u8> = (0..t.bytes)
            .map(|k| (k * 7 + i as usize * 13) as u8)
            .collect();
        unsafe { std::ptr::copy_nonoverlapping(p.as_ptr(), t.data, t.bytes) };
        patterns.push(p);
    }
    assert_eq!(unsafe { xalign_invoke(h) }, XalignStatus::Ok);
    let parsed = Model::parse(m.as_slice()).unwrap();
    let outputs = parsed.header().output_count;
    let mut arena2 = AlignedBytes::zeroed(parsed.arena_bytes());
    let mut it = Interpreter::new(parsed, arena2.as_mut_slice()).unwrap();
    for (i, p) in patterns.iter().enumerate() {
        it.input_mut(i).unwrap().copy_from_slice(p);
    }
    it.invoke().unwrap();
    for o in 0..outputs {
        assert_eq!(
            unsafe { xalign_output(h, o as u32, &mut t) },
            XalignStatus::Ok
        );
        let got = unsafe { std::slice::from_raw_parts(t.data, t.bytes) };
        assert_eq!(it.output(o).unwrap(), got, "output {o}");
    }
}

#[test]
fn fuser_models_run_through_the_c_abi_as_in_rust() {
    // Op 19 with its i16 offset convs and u8 sigmoid table, and the three-input pose-DCN
    // fuser (an FC written as a map).
    for dir in [
        "tests/golden/xam/small_deform",
        "tests/golden/onnx/cases/xalign_pose_dcn_fuser",
        // Channel attention (op 20) and a constant add operand.
        "tests/golden/onnx/cases/xalign_sdta_fuser",
    ] {
        c_abi_equals_rust(&compiled(dir));
    }
}

#[test]
fn whole_models_run_through_the_c_abi_as_in_rust() {
    // The shipped X-Align_all model and the whole model with the SDTA fuser (op 20 inside the
    // BEV segment), on pattern inputs (images, sweep bytes, the byte count).
    for v in ["all", "sdta"] {
        let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(format!("../weights/{v}/model.xam"));
        c_abi_equals_rust(&std::fs::read(p).unwrap());
    }
}
