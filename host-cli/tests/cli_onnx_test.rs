//! `xalign onnx-test` as a user runs it: one line per case, the totals line, the exit status,
//! `--save`, `--exclude` and `--strict`, on a real PyTorch export and on files made here.

use prost::Message;
use std::path::{Path, PathBuf};
use std::process::Command;
use xalign_cli::onnx::{load, proto};
use xalign_cli::tensor::Tensor;

fn golden(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/golden/onnx/cases")
        .join(name)
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("xalign-cli-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn copy_case(from: &Path, to: &Path) {
    std::fs::create_dir_all(to.join("test_data_set_0")).unwrap();
    std::fs::copy(from.join("model.onnx"), to.join("model.onnx")).unwrap();
    for e in std::fs::read_dir(from.join("test_data_set_0")).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join("test_data_set_0").join(e.file_name())).unwrap();
    }
}

fn xalign(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_xalign"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
    )
}

fn read(p: &Path) -> Tensor {
    load::tensor_from_bytes(&std::fs::read(p).unwrap())
        .unwrap()
        .1
}

/// A one-node model `y = Op(x)` with x: f32[2].
fn one_node_model(op: &str) -> Vec<u8> {
    use proto::type_proto::{Tensor as TT, Value};
    let vi = |name: &str| proto::ValueInfoProto {
        name: Some(name.into()),
        r#type: Some(proto::TypeProto {
            value: Some(Value::TensorType(TT {
                elem_type: Some(1),
                shape: Some(proto::TensorShapeProto {
                    dim: vec![proto::tensor_shape_proto::Dimension {
                        value: Some(proto::tensor_shape_proto::dimension::Value::DimValue(2)),
                        ..Default::default()
                    }],
                }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    };
    proto::ModelProto {
        ir_version: Some(9),
        opset_import: vec![proto::OperatorSetIdProto {
            domain: Some(String::new()),
            version: Some(19),
        }],
        graph: Some(proto::GraphProto {
            name: Some("g".into()),
            node: vec![proto::NodeProto {
                op_type: Some(op.into()),
                name: Some("the_node".into()),
                input: vec!["x".into()],
                output: vec!["y".into()],
                ..Default::default()
            }],
            input: vec![vi("x")],
            output: vec![vi("y")],
            ..Default::default()
        }),
        ..Default::default()
    }
    .encode_to_vec()
}

fn write_case(dir: &Path, op: &str, x: [f32; 2], y: [f32; 2]) {
    std::fs::create_dir_all(dir.join("test_data_set_0")).unwrap();
    std::fs::write(dir.join("model.onnx"), one_node_model(op)).unwrap();
    let t = |v: [f32; 2]| Tensor::f32(vec![2], v.to_vec());
    std::fs::write(
        dir.join("test_data_set_0/input_0.pb"),
        load::tensor_to_bytes("x", &t(x)),
    )
    .unwrap();
    std::fs::write(
        dir.join("test_data_set_0/output_0.pb"),
        load::tensor_to_bytes("y", &t(y)),
    )
    .unwrap();
}

#[test]
fn a_real_export_passes_and_save_writes_what_it_compared() {
    let save = scratch("save");
    let case = golden("xalign_pose_dcn_fuser");
    let (code, out) = xalign(&[
        "onnx-test",
        "--save",
        save.to_str().unwrap(),
        case.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{out}");
    assert!(
        out.lines()
            .next()
            .unwrap()
            .starts_with("PASS xalign_pose_dcn_fuser"),
        "{out}"
    );
    assert_eq!(out.lines().last(), Some("1 passed, 0 failed, 0 skipped"));
    let ours = read(&save.join("xalign_pose_dcn_fuser/test_data_set_0/output_0.pb"));
    let want = read(&case.join("test_data_set_0/output_0.pb"));
    let e = xalign_cli::onnx_test::compare(&ours, &want).unwrap();
    assert!(e.max_rel_to_peak < 1e-5, "{e:?}");
}

#[test]
fn a_wrong_expected_output_fails_with_exit_status_1() {
    let root = scratch("wrong");
    let case = root.join("tampered");
    copy_case(&golden("xalign_pose_dcn_fuser"), &case);
    let p = case.join("test_data_set_0/output_0.pb");
    let mut t = read(&p);
    if let xalign_cli::tensor::Data::F32(v) = &mut t.data {
        v[17] += 0.01;
    }
    std::fs::write(&p, load::tensor_to_bytes("out", &t)).unwrap();
    let (code, out) = xalign(&["onnx-test", case.to_str().unwrap()]);
    assert_eq!(code, 1, "{out}");
    assert!(
        out.starts_with("FAIL tampered: data set 0, output 0: element 17"),
        "{out}"
    );
    assert_eq!(out.lines().last(), Some("0 passed, 1 failed, 0 skipped"));
}

#[test]
fn unsupported_ops_skip_unless_strict_and_exclusions_must_stay_true() {
    let root = scratch("unsupported");
    write_case(&root.join("case_foo"), "FooBar", [1.0, -2.0], [0.0, 0.0]);
    write_case(&root.join("case_relu"), "Relu", [1.0, -2.0], [1.0, 0.0]);
    let r = root.to_str().unwrap();
    let (code, out) = xalign(&["onnx-test", r]);
    assert_eq!(code, 0, "{out}");
    assert!(
        out.contains("UNSUPPORTED case_foo: node 'the_node': unsupported op FooBar"),
        "{out}"
    );
    assert!(out.contains("PASS case_relu"), "{out}");
    assert_eq!(out.lines().last(), Some("1 passed, 0 failed, 1 skipped"));

    let (code, out) = xalign(&["onnx-test", "--strict", r]);
    assert_eq!(code, 1, "{out}");

    let list = root.join("exclusions.txt");
    std::fs::write(&list, "# why\ncase_foo  FooBar is not an ONNX op\n").unwrap();
    let (code, out) = xalign(&[
        "onnx-test",
        "--strict",
        "--exclude",
        list.to_str().unwrap(),
        r,
    ]);
    assert_eq!(code, 0, "{out}");
    assert!(
        out.contains("EXCLUDED case_foo: FooBar is not an ONNX op"),
        "{out}"
    );

    std::fs::write(&list, "case_relu  stale\n").unwrap();
    let (code, out) = xalign(&[
        "onnx-test",
        "--strict",
        "--exclude",
        list.to_str().unwrap(),
        r,
    ]);
    assert_eq!(code, 1, "{out}");
    assert!(
        out.contains("FAIL case_relu: passes but is excluded"),
        "{out}"
    );
}

#[test]
fn a_missing_folder_is_an_error_not_a_pass() {
    let (code, _) = xalign(&["onnx-test", "/nonexistent/xalign"]);
    assert_ne!(code, 0);
}
