//! The `.xam` model: PyTorch exports compile, parse and run in the core interpreter from one
//! arena; the interpreter equals the kernels called directly on the same plans; int8 against
//! PyTorch f32 on held-out inputs; the memory plan is valid and at its lower bound; byte flips
//! and truncations never panic (with and without a repaired CRC, so validation is reached); the
//! arena of the committed models may not grow.

mod common;

use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use std::path::PathBuf;
use xalign_cli::int8::sqnr_db;
use xalign_cli::onnx::{load, load_file};
use xalign_cli::tensor::Tensor;
use xalign_cli::xam::builder::{AlignedBytes, ModelSpec, QuantSpec};
use xalign_cli::xam::compile::{compile, run_f32, to_model_layout};
use xalign_cli::xam::samples::load_samples;
use xalign_core::kernels::concat::{self, ConcatPlan};
use xalign_core::kernels::conv::{self, Conv2dParams, Conv2dPlan};
use xalign_core::kernels::deform::{self, DeformParams, DeformPlan};
use xalign_core::kernels::elementwise::{self, AddParams, BinaryOp, BinaryPlan};
use xalign_core::kernels::fully_connected::{self, MatMulPlan};
use xalign_core::kernels::l2_norm::{self, L2NormPlan};
use xalign_core::kernels::layer_norm::{self, LayerNormPlan};
use xalign_core::kernels::lut::{self, LutPlan};
use xalign_core::kernels::pad::{self, PadPlan};
use xalign_core::kernels::pool::{self, PoolKind, PoolParams, PoolPlan};
use xalign_core::kernels::resize::{self, ResizeMethod, ResizePlan};
use xalign_core::kernels::slice::{self, SlicePlan};
use xalign_core::kernels::softmax::{self, SoftmaxPlan};
use xalign_core::kernels::transpose_conv::{self, TransposeConvParams, TransposeConvPlan};
use xalign_core::model::format::crc32;
use xalign_core::model::{DType, Interpreter, Model, ModelError, Op};
use xalign_core::tensor::{QuantParams, Requant};
use xalign_core::{Padding, Shape4};

const CASES: [&str; 10] = [
    "small_bev",
    "small_head",
    "small_tokens",
    "small_depth",
    "small_split",
    "small_stem",
    "small_convnext",
    "small_normalize",
    "small_deform",
    "small_pad",
];

fn dir(case: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("golden/xam")
        .join(case)
}

fn sets(case: &str, ks: &[usize]) -> Vec<PathBuf> {
    ks.iter()
        .map(|k| dir(case).join(format!("test_data_set_{k}")))
        .collect()
}

/// Each case compiled once per test binary (calibration runs the f64 reference engine, which
/// is slow in debug builds).
fn compiled(case: &str) -> (xalign_cli::xam::compile::Compiled, xalign_cli::onnx::Graph) {
    use std::collections::HashMap;
    use std::sync::{Mutex, OnceLock};
    type Entry = (xalign_cli::xam::compile::Compiled, xalign_cli::onnx::Graph);
    static CACHE: OnceLock<Mutex<HashMap<String, Entry>>> = OnceLock::new();
    let cache = CACHE.get_or_init(|| Mutex::new(HashMap::new()));
    if let Some(e) = cache.lock().unwrap().get(case) {
        return e.clone();
    }
    let g = load_file(&dir(case).join("model.onnx")).unwrap();
    let calib = load_samples(&g, &sets(case, &[0, 1, 2, 3])).unwrap();
    let e = (compile(&g, &calib).unwrap(), g);
    cache.lock().unwrap().insert(case.to_string(), e.clone());
    e
}

fn expected_output(case: &str, k: usize, j: usize) -> Tensor {
    let b = std::fs::read(dir(case).join(format!("test_data_set_{k}/output_{j}.pb"))).unwrap();
    load::tensor_from_bytes(&b).unwrap().1
}

#[test]
fn int8_models_track_pytorch_on_held_out_inputs() {
    for (case, floor) in [
        ("small_bev", 40.0),
        ("small_head", 40.0),
        ("small_tokens", 33.0),
        ("small_depth", 33.0),
        // Split, chunk and slices (both exporters), and a stem whose GELU / SiLU / hard-swish
        // are elementwise chains lowered to one table each (both exporters).
        ("small_split", 35.0),
        ("small_split_legacy", 35.0),
        ("small_stem", 29.0),
        ("small_stem_legacy", 29.0),
        // Channels-last LayerNorm and Linear (timm's LayerNorm2d, a ConvNeXt block) and
        // per-channel affine ops as depthwise 1×1 convs (both exporters).
        ("small_convnext", 31.0),
        ("small_convnext_legacy", 31.0),
        // F.normalize (ReduceL2 / Clip / Expand / Div) onto the L2-norm op, over a map's
        // channels and over tokens' features (both exporters).
        ("small_normalize", 31.0),
        ("small_normalize_legacy", 31.0),
        // Modulated deformable convs (mmcv's chunk / cat offsets, a sigmoid mask; a stride-2
        // one without a mask): i16 offset convs, a u8 sigmoid table, op 19 (both exporters).
        ("small_deform", 30.0),
        ("small_deform_legacy", 30.0),
        // F.pad: asymmetric spatial, on channels, a non-zero fill (both exporters).
        ("small_pad", 38.0),
        ("small_pad_legacy", 31.0),
    ] {
        let (c, g) = compiled(case);
        for k in [4, 5] {
            let input = load_samples(&g, &sets(case, &[k])).unwrap().remove(0);
            let (got, _) = xalign_cli::xam::compile::run_f32_layouts(
                &c.bytes,
                &[input[0].1.clone()],
                &c.output_shapes,
            )
            .unwrap();
            for (j, got) in got.iter().enumerate() {
                let want = expected_output(case, k, j);
                assert_eq!(got.shape, want.shape, "{case}");
                let db = sqnr_db(want.as_f32().unwrap(), got.as_f32().unwrap());
                println!("{case} set {k} output {j}: int8 vs PyTorch f32 SQNR {db:.1} dB");
                assert!(db >= floor, "{case} set {k} output {j}: {db:.1} dB");
            }
        }
    }
}

#[test]
fn arena_is_at_the_lower_bound_and_may_not_grow() {
    // TFLite Micro's arena-growth test: the committed models' arenas, as planned today.
    let limits: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir("").join("arena.json")).unwrap()).unwrap();
    for case in CASES {
        let (c, _) = compiled(case);
        let limit = limits[case].as_u64().unwrap() as usize;
        assert!(
            c.plan.arena_bytes <= limit,
            "{case}: arena grew from {limit} to {} bytes",
            c.plan.arena_bytes
        );
        // Greedy-by-size placement reaches the liveness bound on chains; where a map fans out
        // into slices that stay live across branches (small_split) it leaves holes.
        let slack = if case == "small_split" { 1.10 } else { 1.05 };
        assert!(
            c.plan.arena_bytes as f64 <= slack * c.plan.lower_bound.0 as f64,
            "{case}: arena {} bytes, bound {}",
            c.plan.arena_bytes,
            c.plan.lower_bound.0
        );
        let bytes = AlignedBytes::new(&c.bytes);
        let m = Model::parse(bytes.as_slice()).unwrap();
        assert_eq!(m.arena_bytes(), c.plan.arena_bytes);
        assert_eq!(
            xalign_cli::xam::inspect::lower_bound(&m).0,
            c.plan.lower_bound.0
        );
    }
}

/// Runs the spec's nodes with the kernels called directly, each tensor in its own buffer.
fn run_direct(spec: &ModelSpec, input: &[i8]) -> Vec<Vec<i8>> {
    let mut vals: Vec<Option<Vec<u8>>> = spec.tensors.iter().map(|t| t.data.clone()).collect();
    vals[spec.inputs[0]] = Some(input.iter().map(|&v| v as u8).collect());
    let q = |id: usize| match spec.tensors[id].quant {
        QuantSpec::PerTensor(s, z) => (s, z),
        _ => (1.0, 0),
    };
    let s4 = |id: usize| {
        let d = &spec.tensors[id].dims;
        let mut p = [1usize; 4];
        p[4 - d.len()..].copy_from_slice(d);
        Shape4::new(p[0], p[1], p[2], p[3])
    };
    let i8s =
        |v: &Option<Vec<u8>>| -> Vec<i8> { v.as_ref().unwrap().iter().map(|&b| b as i8).collect() };
    let i32s = |v: &Option<Vec<u8>>| -> Vec<i32> {
        v.as_ref()
            .unwrap()
            .chunks_exact(4)
            .map(|c| i32::from_le_bytes(c.try_into().unwrap()))
            .collect()
    };
    for n in &spec.nodes {
        let o = n.output;
        let (so, zo) = q(o);
        let mut out = vec![0i8; spec.tensors[o].bytes()];
        let x = i8s(&vals[n.inputs[0]]);
        let p = &n.params;
        match n.op {
            Op::Conv2d | Op::FullyConnected => {
                let w = i8s(&vals[n.inputs[1]]);
                let (b, m, s) = (
                    i32s(&vals[n.inputs[2]]),
                    i32s(&vals[n.inputs[3]]),
                    i32s(&vals[n.inputs[4]]),
                );
                let act = if n.op == Op::Conv2d {
                    (p[9], p[10])
                } else {
                    (p[0], p[1])
                };
                let rq = Requant {
                    multipliers: &m,
                    shifts: &s,
                    output_zero_point: zo,
                    act_min: act.0,
                    act_max: act.1,
                };
                let mut scratch = vec![0u8; n.scratch];
                if n.op == Op::Conv2d {
                    let u = |k: usize| p[k] as usize;
                    let cp = Conv2dParams {
                        stride_h: u(0),
                        stride_w: u(1),
                        dilation_h: u(2),
                        dilation_w: u(3),
                        padding: Padding {
                            top: u(4),
                            bottom: u(5),
                            left: u(6),
                            right: u(7),
                        },
                        groups: u(8),
                    };
                    let (xs, ws, zx) = (s4(n.inputs[0]), s4(n.inputs[1]), q(n.inputs[0]).1);
                    if spec.tensors[o].dtype == DType::I16 {
                        // The deformable conv's offsets: the reference kernel, i16 out.
                        let plan = Conv2dPlan::new_i16(cp, xs, zx, ws, &w, Some(&b), rq).unwrap();
                        let mut y = vec![0i16; plan.output.elements().unwrap()];
                        conv::reference::eval_i16(&plan, &x, &mut y).unwrap();
                        vals[o] = Some(y.iter().flat_map(|v| v.to_le_bytes()).collect());
                        continue;
                    }
                    let plan = Conv2dPlan::new(cp, xs, zx, ws, &w, Some(&b), rq).unwrap();
                    conv::eval(&plan, &x, &mut out, &mut scratch).unwrap();
                } else {
                    let d = &spec.tensors[n.inputs[1]].dims;
                    let plan = MatMulPlan::fully_connected(
                        x.len() / d[1],
                        d[1],
                        d[0],
                        q(n.inputs[0]).1,
                        &w,
                        0,
                        Some(&b),
                        rq,
                    )
                    .unwrap();
                    fully_connected::eval(&plan, &x, &mut out, &mut scratch).unwrap();
                }
            }
            Op::Add => {
                let b = i8s(&vals[n.inputs[1]]);
                let (sa, za) = q(n.inputs[0]);
                let (sb, zb) = q(n.inputs[1]);
                let op = BinaryOp::Add(AddParams::from_scales(sa, za, sb, zb, so, zo).unwrap());
                let plan =
                    BinaryPlan::new(op, s4(n.inputs[0]), s4(n.inputs[1]), p[0], p[1]).unwrap();
                elementwise::eval(&plan, &x, &b, &mut out).unwrap();
            }
            Op::MaxPool | Op::AveragePool => {
                let u = |k: usize| p[k] as usize;
                let pp = PoolParams {
                    kind: if n.op == Op::MaxPool {
                        PoolKind::Max
                    } else {
                        PoolKind::Average
                    },
                    filter_h: u(0),
                    filter_w: u(1),
                    stride_h: u(2),
                    stride_w: u(3),
                    padding: Padding {
                        top: u(4),
                        bottom: u(5),
                        left: u(6),
                        right: u(7),
                    },
                };
                let plan = PoolPlan::new(pp, s4(n.inputs[0]), p[8], p[9]).unwrap();
                pool::eval(&plan, &x, &mut out).unwrap();
            }
            Op::Resize => {
                let os = s4(o);
                let m = if p[0] == 1 {
                    ResizeMethod::Bilinear
                } else {
                    ResizeMethod::Nearest
                };
                let plan =
                    ResizePlan::new(s4(n.inputs[0]), os.h, os.w, m, p[1] == 1, p[2] == 1).unwrap();
                resize::eval(&plan, &x, &mut out).unwrap();
            }
            Op::Concat => {
                let parts: Vec<(Shape4, QuantParams)> = n
                    .inputs
                    .iter()
                    .map(|&i| {
                        let (s, z) = q(i);
                        (
                            s4(i),
                            QuantParams {
                                scale: s,
                                zero_point: z,
                            },
                        )
                    })
                    .collect();
                let axis = [
                    concat::Axis::N,
                    concat::Axis::H,
                    concat::Axis::W,
                    concat::Axis::C,
                ][p[0] as usize];
                let plan = ConcatPlan::new(
                    axis,
                    &parts,
                    QuantParams {
                        scale: so,
                        zero_point: zo,
                    },
                )
                .unwrap();
                let data: Vec<Vec<i8>> = n.inputs.iter().map(|&i| i8s(&vals[i])).collect();
                let refs: Vec<&[i8]> = data.iter().map(|v| v.as_slice()).collect();
                concat::eval(&plan, &refs, &mut out).unwrap();
            }
            Op::Lut => {
                // A u8 table (the deformable conv's mask) holds the same bytes as its int8 form.
                let mut plan = LutPlan { table: [0; 256] };
                for (d, s) in plan.table.iter_mut().zip(i8s(&vals[n.inputs[1]])) {
                    *d = s;
                }
                lut::eval(&plan, &x, &mut out).unwrap();
            }
            Op::DeformConv2d => {
                let w = i8s(&vals[n.inputs[2]]);
                let (b, m, s) = (
                    i32s(&vals[n.inputs[3]]),
                    i32s(&vals[n.inputs[4]]),
                    i32s(&vals[n.inputs[5]]),
                );
                let offsets: Vec<i16> = vals[n.inputs[1]]
                    .as_ref()
                    .unwrap()
                    .chunks_exact(2)
                    .map(|c| i16::from_le_bytes([c[0], c[1]]))
                    .collect();
                let mask: Option<Vec<u8>> = n.inputs.get(6).map(|&k| vals[k].clone().unwrap());
                let u = |k: usize| p[k] as usize;
                let dp = DeformParams {
                    stride_h: u(0),
                    stride_w: u(1),
                    dilation_h: u(2),
                    dilation_w: u(3),
                    padding: Padding {
                        top: u(4),
                        bottom: u(5),
                        left: u(6),
                        right: u(7),
                    },
                    groups: u(8),
                    offset_groups: u(9),
                };
                let plan = DeformPlan::new(
                    dp,
                    s4(n.inputs[0]),
                    q(n.inputs[0]).1,
                    s4(n.inputs[2]),
                    &w,
                    Some(&b),
                    q(n.inputs[1]).0,
                    mask.is_some(),
                    Requant {
                        multipliers: &m,
                        shifts: &s,
                        output_zero_point: zo,
                        act_min: p[10],
                        act_max: p[11],
                    },
                )
                .unwrap();
                deform::reference::eval(&plan, &x, &offsets, mask.as_deref(), &mut out).unwrap();
            }
            Op::Softmax => {
                let d = *spec.tensors[n.inputs[0]].dims.last().unwrap();
                let plan = SoftmaxPlan::new(
                    x.len() / d,
                    d,
                    q(n.inputs[0]).0,
                    f32::from_bits(p[0] as u32),
                )
                .unwrap();
                softmax::eval(&plan, &x, &mut out).unwrap();
            }
            Op::TransposeConv2d => {
                let w = i8s(&vals[n.inputs[1]]);
                let (b, m, s) = (
                    i32s(&vals[n.inputs[2]]),
                    i32s(&vals[n.inputs[3]]),
                    i32s(&vals[n.inputs[4]]),
                );
                let rq = Requant {
                    multipliers: &m,
                    shifts: &s,
                    output_zero_point: zo,
                    act_min: p[10],
                    act_max: p[11],
                };
                let u = |k: usize| p[k] as usize;
                let tp = TransposeConvParams {
                    stride_h: u(0),
                    stride_w: u(1),
                    dilation_h: u(2),
                    dilation_w: u(3),
                    padding: Padding {
                        top: u(4),
                        bottom: u(5),
                        left: u(6),
                        right: u(7),
                    },
                    output_padding_h: u(8),
                    output_padding_w: u(9),
                };
                let plan = TransposeConvPlan::new(
                    tp,
                    s4(n.inputs[0]),
                    q(n.inputs[0]).1,
                    s4(n.inputs[1]),
                    &w,
                    Some(&b),
                    rq,
                )
                .unwrap();
                let mut scratch = vec![0u8; n.scratch];
                transpose_conv::eval(&plan, &x, &mut out, &mut scratch).unwrap();
            }
            Op::LayerNorm => {
                let g = i32s(&vals[n.inputs[1]]);
                let b: Vec<i64> = vals[n.inputs[2]]
                    .as_ref()
                    .unwrap()
                    .chunks_exact(8)
                    .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
                    .collect();
                let c = g.len();
                let (sx, zx) = q(n.inputs[0]);
                let plan = LayerNormPlan::new(
                    x.len() / c,
                    c,
                    QuantParams {
                        scale: sx,
                        zero_point: zx,
                    },
                    f32::from_bits(p[1] as u32),
                    &g,
                    &b,
                    p[0] as u32,
                    zo,
                )
                .unwrap();
                layer_norm::eval(&plan, &x, &mut out).unwrap();
            }
            Op::Slice => {
                let begin = [0, 1, 2, 3].map(|k| p[k] as usize);
                let plan = SlicePlan::new(s4(n.inputs[0]), begin, s4(o)).unwrap();
                slice::reference::eval(&plan, &x, &mut out).unwrap();
            }
            Op::Pad => {
                let before = [0, 1, 2, 3].map(|k| p[k] as usize);
                let plan = PadPlan::new(s4(n.inputs[0]), before, s4(o), p[4] as i8).unwrap();
                pad::reference::eval(&plan, &x, &mut out).unwrap();
            }
            Op::L2Norm => {
                let s = s4(n.inputs[0]);
                let d = [s.n, s.h, s.w, s.c];
                let a = p[0] as usize;
                let plan = L2NormPlan::new(
                    d[..a].iter().product(),
                    d[a],
                    d[a + 1..].iter().product(),
                    q(n.inputs[0]).1,
                )
                .unwrap();
                l2_norm::reference::eval(&plan, &x, &mut out).unwrap();
            }
            Op::Mul
            | Op::GridSample
            | Op::VoxelPool
            | Op::Pillars
            | Op::Attention
            | Op::ChannelAttention => {
                unreachable!("not in the small test models")
            }
        }
        vals[o] = Some(out.iter().map(|&v| v as u8).collect());
    }
    spec.outputs.iter().map(|&o| i8s(&vals[o])).collect()
}

#[test]
fn interpreter_equals_the_kernels_called_directly() {
    for case in CASES {
        let (c, g) = compiled(case);
        let bytes = AlignedBytes::new(&c.bytes);
        let m = Model::parse(bytes.as_slice()).unwrap();
        let mut arena = AlignedBytes::zeroed(m.arena_bytes());
        // Poison the arena: the plan must not read anything it did not write.
        arena.as_mut_slice().fill(0xA5);
        let mut it = Interpreter::new(m, arena.as_mut_slice()).unwrap();
        for k in [4, 5] {
            let input = load_samples(&g, &sets(case, &[k])).unwrap().remove(0);
            let t = &input[0].1;
            let (s, z) = it.input_info(0).unwrap().per_tensor().unwrap();
            let q: Vec<i8> = to_model_layout(t.as_f32().unwrap(), &t.shape)
                .iter()
                .map(|&v| ((v / s).round() as i32 + z).clamp(-128, 127) as i8)
                .collect();
            for (d, &v) in it.input_mut(0).unwrap().iter_mut().zip(&q) {
                *d = v as u8;
            }
            it.invoke().unwrap();
            let want = run_direct(&c.spec, &q);
            for (j, want) in want.iter().enumerate() {
                let got: Vec<i8> = it.output(j).unwrap().iter().map(|&b| b as i8).collect();
                assert_eq!(&got, want, "{case} set {k} output {j}");
            }
        }
    }
}

#[test]
fn interpreter_errors_are_typed() {
    let (c, _) = compiled("small_bev");
    let bytes = AlignedBytes::new(&c.bytes);
    let m = Model::parse(bytes.as_slice()).unwrap();
    let mut small = AlignedBytes::zeroed(m.arena_bytes() - 16);
    assert_eq!(
        Interpreter::new(m, small.as_mut_slice()).unwrap_err(),
        ModelError::ArenaTooSmall {
            needed: m.arena_bytes(),
            actual: m.arena_bytes() - 16
        }
    );
    let mut big = AlignedBytes::zeroed(m.arena_bytes() + 16);
    assert_eq!(
        Interpreter::new(m, &mut big.as_mut_slice()[1..]).unwrap_err(),
        ModelError::ArenaMisaligned
    );
    // The model bytes off a 16-byte boundary.
    let mut shifted = vec![0u8; 1];
    shifted.extend_from_slice(&c.bytes);
    let off = AlignedBytes::new(&shifted);
    assert_eq!(
        Model::parse(&off.as_slice()[1..]).unwrap_err(),
        ModelError::Misaligned
    );
    let mut bad = c.bytes.clone();
    bad[0] = b'Y';
    assert_eq!(
        Model::parse(AlignedBytes::new(&bad).as_slice()).unwrap_err(),
        ModelError::BadMagic
    );
    let mut bad = c.bytes.clone();
    bad[4] = 2;
    assert_eq!(
        Model::parse(AlignedBytes::new(&bad).as_slice()).unwrap_err(),
        ModelError::UnsupportedVersion {
            major: 2,
            // The writer marks a file with the lowest minor version that holds its ops.
            minor: c.spec.minor_version()
        }
    );
    // A file without a 1.2 op is written as 1.1, which a 1.1 reader accepts.
    assert_eq!(c.spec.minor_version(), 1);
    assert_eq!(u16::from_le_bytes([c.bytes[6], c.bytes[7]]), 1);
    let (split, _) = compiled("small_split");
    assert_eq!(u16::from_le_bytes([split.bytes[6], split.bytes[7]]), 2);
    // A minor version above the reader's.
    let mut bad = c.bytes.clone();
    bad[6] = xalign_core::model::format::VERSION_MINOR as u8 + 1;
    assert_eq!(
        Model::parse(AlignedBytes::new(&bad).as_slice()).unwrap_err(),
        ModelError::UnsupportedVersion {
            major: 1,
            minor: xalign_core::model::format::VERSION_MINOR + 1
        }
    );
    let mut bad = c.bytes.clone();
    let last = bad.len() - 20;
    bad[last] ^= 1;
    assert!(matches!(
        Model::parse(AlignedBytes::new(&bad).as_slice()).unwrap_err(),
        ModelError::Checksum { .. }
    ));
    assert!(matches!(
        Model::parse(AlignedBytes::new(&c.bytes[..c.bytes.len() - 1]).as_slice()).unwrap_err(),
        ModelError::Truncated { .. }
    ));
    let bytes = AlignedBytes::new(&c.bytes);
    let m = Model::parse(bytes.as_slice()).unwrap();
    let mut arena = AlignedBytes::zeroed(m.arena_bytes());
    let it = Interpreter::new(m, arena.as_mut_slice()).unwrap();
    assert_eq!(
        it.output(1).unwrap_err(),
        ModelError::NoSuchTensor { index: 1 }
    );
}

fn repair_crc(b: &mut [u8]) {
    if b.len() >= 16 {
        let len = (u32::from_le_bytes([b[8], b[9], b[10], b[11]]) as usize).min(b.len());
        if len >= 16 {
            let c = crc32(&b[16..len]);
            b[12..16].copy_from_slice(&c.to_le_bytes());
        }
    }
}

/// Parse, and when the mutant parses, run it: never a panic, never an invoke error.
fn survive(bytes: &[u8]) -> Result<(), TestCaseError> {
    let owned = AlignedBytes::new(bytes);
    if let Ok(m) = Model::parse(owned.as_slice()) {
        let mut arena = AlignedBytes::zeroed(m.arena_bytes());
        let mut it = Interpreter::new(m, arena.as_mut_slice()).unwrap();
        prop_assert!(it.invoke().is_ok(), "a model that parses must run");
    }
    Ok(())
}

#[test]
fn mutated_models_never_panic() {
    // Models that hold every op kind between them (~13 500 mutants).
    for case in [
        "small_bev",
        "small_depth",
        "small_tokens",
        "small_split",
        "small_convnext",
        "small_normalize",
    ] {
        let (c, _) = compiled(case);
        let base = c.bytes.clone();
        let mut runner = TestRunner::new_with_rng(
            Config {
                cases: 1500,
                failure_persistence: None,
                ..Config::default()
            },
            TestRng::from_seed(RngAlgorithm::ChaCha, &[7; 32]),
        );
        let n = base.len();
        let strategy = (
            proptest::collection::vec((0..n, any::<u8>()), 1..6),
            0..=n,
            any::<bool>(),
            any::<bool>(),
        );
        runner
            .run(&strategy, |(flips, cut, truncate, fix_crc)| {
                let mut b = base.clone();
                for &(at, v) in &flips {
                    b[at] = v;
                }
                if truncate {
                    b.truncate(cut);
                }
                if fix_crc {
                    repair_crc(&mut b);
                }
                survive(&b)
            })
            .unwrap();
        // Every single-field corruption of the tensor and node tables with a valid CRC.
        for at in 96..n.min(96 + 64 * 30) {
            {
                let mut b = base.clone();
                b[at] = if at % 2 == 0 { 0 } else { 0xff };
                repair_crc(&mut b);
                survive(&b).unwrap();
            }
        }
    }
}

#[test]
fn bevfusion_head_runs_int8_from_one_xam() {
    // The BEVFusion segmentation head as PyTorch exports it (grid sample onto the output grid,
    // two 3×3 conv + ReLU, 1×1 conv to six classes), through `onnx-test --int8`'s path.
    let case = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("golden/onnx/cases/bevfusion_segmentation_head");
    let r = xalign_cli::xam::onnx_int8::run_case(&case, None, 35.0);
    println!("bevfusion head: {:.1} dB, {:.2} LSB", r.sqnr_db, r.max_lsb);
    assert_eq!(
        r.status,
        xalign_cli::xam::onnx_int8::Int8Status::Pass,
        "{r:?}"
    );
    // Corrupted grid-sample taps (with a repaired CRC) are refused at parse, never read out of
    // bounds.
    let g = load_file(&case.join("model.onnx")).unwrap();
    let calib = load_samples(&g, &[case.join("test_data_set_0")]).unwrap();
    let c = compile(&g, &calib).unwrap();
    let taps = c
        .spec
        .tensors
        .iter()
        .position(|t| t.name.ends_with("/taps"))
        .unwrap();
    let bytes = AlignedBytes::new(&c.bytes);
    let m = Model::parse(bytes.as_slice()).unwrap();
    let consts = m.header().sections[5].0;
    let info = m.tensor(taps).unwrap();
    let mut bad = c.bytes.clone();
    // Tap 7, corner 2: an index far past the 128×128 plane.
    let at = consts + info.offset + 7 * 24 + 2 * 4;
    bad[at..at + 4].copy_from_slice(&(128u32 * 128 + 5).to_le_bytes());
    repair_crc(&mut bad);
    assert!(matches!(
        Model::parse(AlignedBytes::new(&bad).as_slice()).unwrap_err(),
        ModelError::Kernel {
            error: xalign_core::Error::CorruptGeometryTable { index: 7 },
            ..
        }
    ));
    let mut runner = TestRunner::new_with_rng(
        Config {
            cases: 300,
            failure_persistence: None,
            ..Config::default()
        },
        TestRng::from_seed(RngAlgorithm::ChaCha, &[9; 32]),
    );
    let span = consts + info.offset..consts + info.offset + info.bytes;
    runner
        .run(&(span, any::<u8>()), |(at, v)| {
            let mut b = c.bytes.clone();
            b[at] = v;
            repair_crc(&mut b);
            survive(&b)
        })
        .unwrap();
}

#[test]
fn voxel_pooling_runs_from_a_model_and_equals_the_kernel() {
    use xalign_cli::int8::bev_pool::{nuscenes_rig, pool_i8, OwnedGeometry};
    use xalign_cli::xam::builder::TensorSpec;
    use xalign_core::kernels::voxel_pool::{DepthQuant, VoxelPoolParams};
    use xalign_core::model::DType;
    // BEVFusion's nuScenes rig at a quarter of the feature size.
    let (mut params, cams) = nuscenes_rig();
    params.feature_h = 8;
    params.feature_w = 22;
    params.depth.step = 2.0;
    let g = OwnedGeometry::build(params, &cams).unwrap();
    let shape = g.frustum.shape();
    let (cams_n, d, ch) = (cams.len(), shape.depth_bins, 10);
    let mut spec = ModelSpec::default();
    let depth = spec.add(TensorSpec {
        name: "depth".into(),
        dtype: DType::U8,
        dims: vec![cams_n, 8, 22, d],
        quant: QuantSpec::PerTensor(1.0 / 256.0, 0),
        data: None,
    });
    let context = spec.add(TensorSpec {
        name: "context".into(),
        dtype: DType::I8,
        dims: vec![cams_n, 8, 22, ch],
        quant: QuantSpec::PerTensor(0.05, -3),
        data: None,
    });
    let bev = xalign_cli::xam::sensors::add_voxel_pool(
        &mut spec,
        &g,
        depth,
        context,
        "camera_bev",
        (0.02, 0),
    )
    .unwrap();
    spec.inputs = vec![depth, context];
    spec.outputs = vec![bev];
    let (bytes, plan) = spec.write().unwrap();
    assert!(plan.arena_bytes as f64 <= 1.05 * plan.lower_bound.0 as f64);
    let owned = AlignedBytes::new(&bytes);
    let m = Model::parse(owned.as_slice()).unwrap();
    let mut arena = AlignedBytes::zeroed(m.arena_bytes());
    let mut it = Interpreter::new(m, arena.as_mut_slice()).unwrap();
    let mut rng = common::Rng(21);
    let dq: Vec<u8> = (0..shape.pixels * d)
        .map(|_| (rng.uniform() * 40.0) as u8)
        .collect();
    let cq: Vec<i8> = (0..shape.pixels * ch)
        .map(|_| (rng.uniform() * 255.0 - 128.0) as i8)
        .collect();
    it.input_mut(0).unwrap().copy_from_slice(&dq);
    it.input_mut(1).unwrap().copy_from_slice(&bytemuck_i8(&cq));
    it.invoke().unwrap();
    let want = pool_i8(
        &g,
        VoxelPoolParams {
            channels: ch,
            depth: DepthQuant {
                scale: 1.0 / 256.0,
                zero_point: 0,
            },
            context: QuantParams {
                scale: 0.05,
                zero_point: -3,
            },
            output: QuantParams {
                scale: 0.02,
                zero_point: 0,
            },
        },
        &dq,
        &cq,
    )
    .unwrap();
    assert_eq!(it.output(0).unwrap(), &bytemuck_i8(&want)[..]);
    // A corrupted entry (valid CRC) is refused at parse.
    let entries = spec
        .tensors
        .iter()
        .position(|t| t.name == "camera_bev/entries")
        .unwrap();
    let consts = m.header().sections[5].0;
    let at = consts + m.tensor(entries).unwrap().offset + 4 * 3;
    let mut bad = bytes.clone();
    bad[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
    repair_crc(&mut bad);
    assert!(matches!(
        Model::parse(AlignedBytes::new(&bad).as_slice()).unwrap_err(),
        ModelError::Kernel {
            error: xalign_core::Error::CorruptGeometryTable { index: 3 },
            ..
        }
    ));
}

fn bytemuck_i8(v: &[i8]) -> Vec<u8> {
    v.iter().map(|&x| x as u8).collect()
}

#[test]
fn lidar_pillars_run_from_a_model_with_their_statistics() {
    use xalign_cli::int8::pillars::{pillars_i8, OwnedPillarNet};
    use xalign_cli::reference::pillars::PillarNetF32;
    use xalign_core::kernels::pillars::{PaddedPoints, PillarAxis, PillarParams};
    let axis = PillarAxis {
        min: -51.2,
        max: 51.2,
        step: 0.8,
    };
    let p = PillarParams {
        x: axis,
        y: axis,
        z_min: -5.0,
        z_max: 3.0,
        intensity_max: 255.0,
        max_pillars: 3000,
        max_points: 16,
        padding: PaddedPoints::ZeroFeatures,
    };
    let mut rng = common::Rng(5);
    let net = PillarNetF32 {
        channels: 12,
        weights: (0..12 * 9).map(|_| rng.normal() * 0.1).collect(),
        bias: (0..12).map(|_| rng.normal() * 0.1).collect(),
    };
    let qnet = OwnedPillarNet::quantize(&p, &net, 0.01, -128).unwrap();
    let capacity = 5000;
    let mut spec = ModelSpec::default();
    let io =
        xalign_cli::xam::sensors::add_pillars(&mut spec, &p, &qnet, capacity, "lidar_bev").unwrap();
    spec.inputs = vec![io.points, io.used_bytes];
    spec.outputs = vec![io.canvas, io.stats];
    let (bytes, _) = spec.write().unwrap();
    let owned = AlignedBytes::new(&bytes);
    let m = Model::parse(owned.as_slice()).unwrap();
    let mut arena = AlignedBytes::zeroed(m.arena_bytes());
    let mut it = Interpreter::new(m, arena.as_mut_slice()).unwrap();
    // A sweep of 4 000 points, some hostile, then a few garbage bytes.
    let mut sweep = Vec::new();
    for i in 0..4000 {
        let r = 1.0 + 60.0 * rng.uniform() as f32;
        let a = (rng.uniform() * std::f64::consts::TAU) as f32;
        let rec = match i % 97 {
            0 => [f32::NAN, 0.0, 0.0, 0.0, 0.0],
            1 => [1e9, 0.0, 0.0, 0.0, 0.0],
            _ => [
                r * a.cos(),
                r * a.sin(),
                -1.5 + rng.uniform() as f32,
                100.0,
                7.0,
            ],
        };
        sweep.extend(rec.iter().flat_map(|v| v.to_le_bytes()));
    }
    sweep.extend_from_slice(&[1, 2, 3]);
    for used in [sweep.len() as i32, 999_999_999, -5, 0] {
        let buf = it.input_mut(0).unwrap();
        buf.fill(0);
        buf[..sweep.len()].copy_from_slice(&sweep);
        it.input_mut(1)
            .unwrap()
            .copy_from_slice(&used.to_le_bytes());
        it.invoke().unwrap();
        let n = (used.max(0) as usize).min(capacity * 20);
        let mut padded = sweep.clone();
        padded.resize(capacity * 20, 0);
        let (want, st) = pillars_i8(p, &qnet, &padded[..n]).unwrap();
        let got: Vec<i8> = it.output(0).unwrap().iter().map(|&b| b as i8).collect();
        assert_eq!(got, want, "used {used}");
        let stats: Vec<i32> = it
            .output(1)
            .unwrap()
            .chunks_exact(4)
            .map(|c| i32::from_le_bytes(c.try_into().unwrap()))
            .collect();
        let expect = [
            st.points,
            st.trailing_bytes,
            st.non_finite,
            st.out_of_range,
            st.pillar_overflow,
            st.point_overflow,
            st.kept,
            st.pillars,
        ]
        .map(|v| v as i32);
        assert_eq!(stats, expect, "used {used}");
    }
}

#[test]
fn the_exported_multi_head_attention_runs_on_the_core_attention_op() {
    // PyTorch's nn.MultiheadAttention as the dynamo exporter spells it (one in-projection split
    // into heads by Reshape / Transpose / Gather): the compiler finds the attention by where the
    // elements go, not by op sequence, and cuts Q, K, V into their own int8 projections.
    let d =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("golden/onnx/cases/xalign_attention_fuser");
    let g = load_file(&d.join("model.onnx")).unwrap();
    let set = |k: usize| d.join(format!("test_data_set_{k}"));
    let calib = load_samples(&g, &[set(0)]).unwrap();
    let c = compile(&g, &calib).unwrap();
    let ops: Vec<Op> = c.spec.nodes.iter().map(|n| n.op).collect();
    assert_eq!(
        ops.iter().filter(|&&o| o == Op::Attention).count(),
        1,
        "{ops:?}"
    );
    // Q, K and V are three fully connected layers reading the same tokens.
    let att = c.spec.nodes.iter().find(|n| n.op == Op::Attention).unwrap();
    let producers: Vec<&xalign_cli::xam::builder::NodeSpec> = att.inputs[..3]
        .iter()
        .map(|&t| c.spec.nodes.iter().find(|n| n.output == t).unwrap())
        .collect();
    assert!(producers
        .iter()
        .all(|p| p.op == Op::FullyConnected && p.inputs[0] == producers[0].inputs[0]));
    let input = load_samples(&g, &[set(0)]).unwrap().remove(0);
    let tensors: Vec<Tensor> = input.iter().map(|(_, t)| t.clone()).collect();
    let got = run_f32(&c.bytes, &tensors).unwrap();
    let want = load::tensor_from_bytes(&std::fs::read(set(0).join("output_0.pb")).unwrap())
        .unwrap()
        .1;
    let db = sqnr_db(want.as_f32().unwrap(), got[0].as_f32().unwrap());
    println!("attention fuser int8 vs PyTorch f32: {db:.1} dB");
    assert!(db >= 30.0, "{db:.1} dB");
    // The interpreter equals the attention kernel called directly on the model's Q, K, V.
    let bytes = AlignedBytes::new(&c.bytes);
    let m = Model::parse(bytes.as_slice()).unwrap();
    let mut arena = AlignedBytes::zeroed(m.arena_bytes());
    let mut it = Interpreter::new(m, arena.as_mut_slice()).unwrap();
    for (i, t) in tensors.iter().enumerate() {
        let (s, z) = it.input_info(i).unwrap().per_tensor().unwrap();
        let x = to_model_layout(t.as_f32().unwrap(), &t.shape);
        for (dst, v) in it.input_mut(i).unwrap().iter_mut().zip(&x) {
            *dst = ((v / s).round() as i32 + z).clamp(-128, 127) as i8 as u8;
        }
    }
    let at = c
        .spec
        .nodes
        .iter()
        .position(|n| n.op == Op::Attention)
        .unwrap();
    let mut seen: Vec<Vec<u8>> = Vec::new();
    let mut result = Vec::new();
    it.invoke_with(|n, out| {
        if n < at {
            seen.push(out.to_vec());
        }
        if n == at {
            result = out.to_vec();
        }
    })
    .unwrap();
    let tensor_of = |t: usize| {
        let k = c.spec.nodes.iter().position(|n| n.output == t).unwrap();
        seen[k].iter().map(|&b| b as i8).collect::<Vec<i8>>()
    };
    let (q, k, v) = (
        tensor_of(att.inputs[0]),
        tensor_of(att.inputs[1]),
        tensor_of(att.inputs[2]),
    );
    let quant = |t: usize| match c.spec.tensors[t].quant {
        QuantSpec::PerTensor(scale, zero_point) => QuantParams { scale, zero_point },
        _ => unreachable!(),
    };
    let const_i32 = |t: usize| {
        i32::from_le_bytes(
            c.spec.tensors[t].data.as_ref().unwrap()[..4]
                .try_into()
                .unwrap(),
        )
    };
    let (mult, shift) = ([const_i32(att.inputs[3])], [const_i32(att.inputs[4])]);
    let width = *c.spec.tensors[att.output].dims.last().unwrap();
    let heads = att.params[0] as usize;
    let qo = quant(att.output);
    let plan = xalign_core::kernels::attention::AttentionPlan::new(
        q.len() / width,
        heads,
        width / heads,
        quant(att.inputs[0]),
        quant(att.inputs[1]),
        quant(att.inputs[2]),
        f32::from_bits(att.params[1] as u32),
        Requant {
            multipliers: &mult,
            shifts: &shift,
            output_zero_point: qo.zero_point,
            act_min: -128,
            act_max: 127,
        },
    )
    .unwrap();
    let mut out = vec![0i8; q.len()];
    let mut scratch = vec![0u8; plan.scratch_bytes];
    xalign_core::kernels::attention::reference::eval(&plan, &q, &k, &v, &mut out, &mut scratch)
        .unwrap();
    assert_eq!(result, out.iter().map(|&b| b as u8).collect::<Vec<u8>>());
}

#[test]
fn elementwise_chains_become_the_tables_of_their_closed_forms() {
    // small_stem's exporters write GELU as Div/Erf/Add/Mul/Mul (or its tanh form with Pow),
    // SiLU as Mul(x, Sigmoid(x)) and `0.5·hardswish(x) + hardswish(x)` as three nodes; each
    // chain is one table, evaluated by the reference engine's ops. It must be the table of the
    // closed form between the same quantizations.
    use xalign_core::kernels::lut::LutFunction;
    let hard_swish = |x: f64| 1.5 * LutFunction::HardSwish.apply(x);
    let forms: [(&str, &dyn Fn(f64) -> f64); 4] = [
        ("gelu", &|x| LutFunction::Gelu.apply(x)),
        ("gelu_1", &|x| LutFunction::GeluTanh.apply(x)),
        ("silu", &|x| LutFunction::Silu.apply(x)),
        ("y", &hard_swish),
    ];
    let (c, _) = compiled("small_stem");
    let quant = |id: usize| match c.spec.tensors[id].quant {
        QuantSpec::PerTensor(s, z) => QuantParams {
            scale: s,
            zero_point: z,
        },
        _ => panic!("per-tensor activations"),
    };
    for (name, f) in forms {
        let node = c
            .spec
            .nodes
            .iter()
            .find(|n| c.spec.tensors[n.output].name == name)
            .unwrap_or_else(|| panic!("no node makes '{name}'"));
        assert_eq!(node.op, Op::Lut, "{name}");
        let x = LutPlan::inputs(quant(node.inputs[0])).unwrap();
        let want = LutPlan::from_reals(&x.map(f), quant(node.output)).unwrap();
        let got = c.spec.tensors[node.inputs[1]].data.as_ref().unwrap();
        let got: Vec<i8> = got.iter().map(|&b| b as i8).collect();
        assert_eq!(got, want.table, "{name}");
    }
    // The input normalisation, four activations and four convs: no chain was left as separate
    // int8 ops.
    let ops: Vec<Op> = c.spec.nodes.iter().map(|n| n.op).collect();
    assert_eq!(ops.iter().filter(|&&o| o == Op::Lut).count(), 5, "{ops:?}");
    assert_eq!(ops.len(), 9, "{ops:?}");
}

/// A graph `x [1, 4, 6, 6] → Transpose(0, 2, 3, 1) → OP → y`, for the layout checks.
fn channels_last_graph(
    op: &str,
    attrs: Vec<(String, xalign_cli::onnx::Attr)>,
) -> xalign_cli::onnx::Graph {
    use xalign_cli::onnx::{Attr, Graph, Node, ValueInfo};
    let node = |name: &str, op: &str, i: &str, o: &str, attrs: Vec<(String, Attr)>| Node {
        name: name.into(),
        op: op.into(),
        domain: String::new(),
        inputs: vec![i.into()],
        outputs: vec![o.into()],
        attrs,
    };
    let value = |n: &str| ValueInfo {
        name: n.into(),
        dtype: Some(xalign_cli::tensor::DType::F32),
        shape: None,
    };
    Graph {
        name: "channels_last".into(),
        opset: 19,
        inputs: vec![value("x")],
        outputs: vec![value("y")],
        initializers: Default::default(),
        nodes: vec![
            node(
                "to_nhwc",
                "Transpose",
                "x",
                "t",
                vec![("perm".into(), Attr::Ints(vec![0, 2, 3, 1]))],
            ),
            node("reader", op, "t", "y", attrs),
        ],
    }
}

#[test]
fn channels_last_values_are_read_only_by_ops_over_their_last_axis() {
    use xalign_cli::onnx::Attr;
    use xalign_cli::xam::compile::CompileError;
    let x: Vec<f32> = (0..144)
        .map(|k| ((k * 7 % 23) as f32 - 11.0) / 5.0)
        .collect();
    let sample = vec![("x".to_string(), Tensor::f32(vec![1, 4, 6, 6], x))];
    // A max pool would take the permuted value's axes as NCHW (pooling over W and C): refused,
    // naming the node.
    let pool = channels_last_graph(
        "MaxPool",
        vec![("kernel_shape".into(), Attr::Ints(vec![2, 2]))],
    );
    match compile(&pool, std::slice::from_ref(&sample)) {
        Err(e @ CompileError::Unsupported(_)) => {
            let why = e.to_string();
            assert!(
                why.contains("reader") && why.contains("channels-last"),
                "{why}"
            )
        }
        other => panic!(
            "expected a refusal, got {:?}",
            other.map(|c| c.spec.nodes.len())
        ),
    }
    // A pointwise op keeps the layout: one table over the map's bytes, output dims NHWC.
    let c = compile(
        &channels_last_graph("Sigmoid", vec![]),
        std::slice::from_ref(&sample),
    )
    .unwrap();
    assert_eq!(c.spec.nodes.len(), 1);
    assert_eq!(c.spec.nodes[0].op, Op::Lut);
    assert_eq!(c.spec.tensors[c.spec.outputs[0]].dims, vec![1, 6, 6, 4]);
    // And the int8 result is the sigmoid of the permuted input.
    assert_eq!(c.output_shapes, vec![Some(vec![1, 6, 6, 4])]);
    let (got, _) = xalign_cli::xam::compile::run_f32_layouts(
        &c.bytes,
        &[sample[0].1.clone()],
        &c.output_shapes,
    )
    .unwrap();
    assert_eq!(got[0].shape, vec![1, 6, 6, 4]);
    let xs = sample[0].1.as_f32().unwrap();
    for (k, &g) in got[0].as_f32().unwrap().iter().enumerate() {
        let (h, w, ch) = (k / 24, k / 4 % 6, k % 4);
        let want = 1.0 / (1.0 + (-xs[(ch * 6 + h) * 6 + w]).exp());
        assert!((g - want).abs() < 0.02, "{k}: {g} vs {want}");
    }
}

#[test]
fn l2_norm_nodes_are_validated_at_parse() {
    // small_normalize holds two l2_norm nodes (format 1.2). An axis word outside 0..=3 is
    // refused at parse with the node and the fault.
    use xalign_core::model::error::Fault;
    let (c, _) = compiled("small_normalize");
    assert_eq!(u16::from_le_bytes([c.bytes[6], c.bytes[7]]), 2);
    let bytes = AlignedBytes::new(&c.bytes);
    let m = Model::parse(bytes.as_slice()).unwrap();
    let n = (0..m.header().node_count)
        .find(|&n| m.node(n).unwrap().op == Op::L2Norm as u16)
        .unwrap();
    let node = m.node(n).unwrap();
    let at = m.header().sections[4].0 + node.params_offset;
    for axis in [4u32, u32::MAX] {
        let mut bad = c.bytes.clone();
        bad[at..at + 4].copy_from_slice(&axis.to_le_bytes());
        repair_crc(&mut bad);
        assert_eq!(
            Model::parse(AlignedBytes::new(&bad).as_slice()).unwrap_err(),
            ModelError::Node {
                node: n as u16,
                fault: Fault::Params
            },
            "axis {axis}"
        );
    }
    // Every axis in range parses (the kernel normalizes along any of them).
    for axis in 0u32..4 {
        let mut ok = c.bytes.clone();
        ok[at..at + 4].copy_from_slice(&axis.to_le_bytes());
        repair_crc(&mut ok);
        Model::parse(AlignedBytes::new(&ok).as_slice()).unwrap();
    }
}

/// A batch-dynamic export (the batch a symbolic dim, PyTorch's `dynamic_shapes`) compiles for
/// the batch of its calibration samples: the attention fuser exported with a dynamic batch,
/// given batch-1 samples, is one int8 graph within 30 dB of the f32 engine on a held-out one.
#[test]
fn batch_dynamic_export_compiles_at_batch_one() {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("golden/onnx/cases/xalign_attention_fuser_dynamic_batch");
    let g = load_file(&d.join("model.onnx")).unwrap();
    let mut rng = common::Rng(5);
    let mut frame = || -> Vec<(String, Tensor)> {
        g.inputs
            .iter()
            .map(|v| (v.name.clone(), rng.tensor(&[1, 32, 16, 16])))
            .collect()
    };
    let calibration: Vec<_> = (0..4).map(|_| frame()).collect();
    let held_out = frame();
    let c = compile(&g, &calibration).unwrap();
    assert!(c.spec.nodes.iter().any(|n| n.op == Op::Attention));
    let want = xalign_cli::reference::run(&g, &held_out).unwrap().remove(0);
    let inputs: Vec<Tensor> = held_out.iter().map(|(_, t)| t.clone()).collect();
    let got = run_f32(&c.bytes, &inputs).unwrap().remove(0);
    assert_eq!(got.shape, want.shape);
    let db = sqnr_db(want.as_f32().unwrap(), got.as_f32().unwrap());
    println!("dynamic-batch attention fuser at batch 1: {db:.1} dB");
    assert!(db >= 30.0, "{db:.1} dB");
}

/// The MSE range rule never has more int8 round-trip error than min/max on the values it was
/// chosen on (min/max is one of its candidates), clips a long tail where that pays, includes
/// zero, and ignores non-finite values.
#[test]
fn mse_range_rule_minimizes_the_round_trip_error() {
    use xalign_cli::int8::int8_params;
    use xalign_cli::xam::compile::{value_range, RangeRule};
    let error = |v: &[f32], (lo, hi): (f32, f32)| -> f64 {
        let (s, z) = int8_params(lo, hi);
        v.iter()
            .filter(|x| x.is_finite())
            .map(|&x| {
                let q = ((x / s).round() as i32 + z).clamp(-128, 127);
                (x as f64 - (s * (q - z) as f32) as f64).powi(2)
            })
            .sum()
    };
    let mut rng = common::Rng(3);
    let uniform: Vec<f32> = (0..10_000).map(|k| k as f32 / 5_000.0 - 1.0).collect();
    let gauss: Vec<f32> = (0..100_000).map(|_| rng.normal()).collect();
    // A long, sparse tail (LSS's camera BEV): |x|^3 of Gaussians.
    let tail: Vec<f32> = gauss.iter().map(|x| x * x * x).collect();
    for (name, v) in [("uniform", &uniform), ("gauss", &gauss), ("tail", &tail)] {
        let mm = value_range(v, RangeRule::MinMax).unwrap();
        let mse = value_range(v, RangeRule::Mse).unwrap();
        let (em, es) = (error(v, mm), error(v, mse));
        println!("{name}: min/max {mm:?} error {em:.4}, mse {mse:?} error {es:.4}");
        // The histogram scores bin centres: within 2 % of the exact error.
        assert!(es <= em * 1.02, "{name}: {es} > {em}");
        assert!(mse.0 <= 0.0 && mse.1 >= 0.0);
    }
    let tmm = value_range(&tail, RangeRule::MinMax).unwrap();
    let tmse = value_range(&tail, RangeRule::Mse).unwrap();
    assert!(
        tmse.1 < 0.9 * tmm.1,
        "the tail is clipped: {tmse:?} vs {tmm:?}"
    );
    assert!(error(&tail, tmse) < 0.9 * error(&tail, tmm));
    let pos: Vec<f32> = (1..1000).map(|k| k as f32).collect();
    assert_eq!(value_range(&pos, RangeRule::Mse).unwrap().0, 0.0);
    assert_eq!(value_range(&[0.0; 8], RangeRule::Mse), Some((0.0, 0.0)));
    assert_eq!(value_range(&[f32::NAN], RangeRule::Mse), None);
    assert!(value_range(&[1.0, f32::INFINITY, -2.0], RangeRule::Mse).is_some());
}
