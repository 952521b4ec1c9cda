//! Replays every TFLite reference-kernel vector in `golden/tflite/cases/` through the reference
//! path, the `wide` path and the public entry: all must be bit-exact with TFLite.
//!
//! Quantization parameters are re-derived from the scales with our `quantize_multiplier` (as
//! TFLite's `Prepare` does), so the multiplier derivation is under test too.

use serde_json::Value;
use std::path::PathBuf;
use xalign_core::kernels::elementwise::{self, AddParams, BinaryOp, BinaryPlan, MulParams};
use xalign_core::kernels::pool::{self, PoolKind, PoolParams, PoolPlan};
use xalign_core::kernels::resize::{self, ResizeMethod, ResizePlan};
use xalign_core::kernels::softmax::{self, SoftmaxPlan};
use xalign_core::kernels::{conv, fully_connected, transpose_conv};
use xalign_core::tensor::{per_channel_multipliers, Requant};
use xalign_core::{Activation, Padding, Shape4};

struct T {
    shape: Vec<usize>,
    scales: Vec<f32>,
    zps: Vec<i32>,
    data: Vec<i64>,
}

impl T {
    fn from(v: &Value) -> T {
        let arr = |k: &str| v[k].as_array().unwrap().clone();
        T {
            shape: arr("shape")
                .iter()
                .map(|x| x.as_u64().unwrap() as usize)
                .collect(),
            scales: arr("scales")
                .iter()
                .map(|x| x.as_f64().unwrap() as f32)
                .collect(),
            zps: arr("zero_points")
                .iter()
                .map(|x| x.as_i64().unwrap() as i32)
                .collect(),
            data: arr("data").iter().map(|x| x.as_i64().unwrap()).collect(),
        }
    }
    fn i8(&self) -> Vec<i8> {
        self.data
            .iter()
            .map(|&x| i8::try_from(x).unwrap())
            .collect()
    }
    fn i32(&self) -> Vec<i32> {
        self.data
            .iter()
            .map(|&x| i32::try_from(x).unwrap())
            .collect()
    }
    fn shape4(&self) -> Shape4 {
        let s = &self.shape;
        match s.len() {
            4 => Shape4::new(s[0], s[1], s[2], s[3]),
            3 => Shape4::new(1, s[0], s[1], s[2]),
            2 => Shape4::new(s[0], 1, 1, s[1]),
            _ => panic!("rank {}", s.len()),
        }
    }
}

fn activation(opts: &Value) -> Activation {
    match opts["activation"].as_str().unwrap_or("NONE") {
        "NONE" => Activation::None,
        "RELU" => Activation::Relu,
        "RELU6" => Activation::Relu6,
        "RELU_N1_TO_1" => Activation::ReluN1To1,
        a => panic!("activation {a}"),
    }
}

fn pads(opts: &Value, ih: usize, iw: usize, kh: usize, kw: usize) -> Padding {
    let u = |k: &str| opts[k].as_u64().unwrap_or(1) as usize;
    if opts["padding"] == "VALID" {
        return Padding::default();
    }
    let (t, b) = Padding::tflite_same_1d(ih, kh, u("stride_h"), u("dilation_h"));
    let (l, r) = Padding::tflite_same_1d(iw, kw, u("stride_w"), u("dilation_w"));
    Padding {
        top: t,
        bottom: b,
        left: l,
        right: r,
    }
}

/// Runs one case set on every path; returns the three outputs.
fn run(op: &str, opts: &Value, t: &std::collections::HashMap<String, T>) -> Vec<Vec<i8>> {
    let out = &t["output"];
    let os = out.shape4();
    let n_out = out.data.len();
    let (lo, hi) = activation(opts)
        .int8_range(out.scales[0], out.zps[0])
        .unwrap();
    let u = |k: &str| opts[k].as_u64().unwrap_or(1) as usize;
    let mut results = Vec::new();
    match op {
        "CONV_2D" | "DEPTHWISE_CONV_2D" => {
            let (x, f) = (&t["input"], &t["filter"]);
            let is = x.shape4();
            let mut fs = f.shape4();
            let mut w = f.i8();
            if op == "DEPTHWISE_CONV_2D" {
                // [1, kh, kw, out] -> [out, kh, kw, 1]
                let (kh, kw, co) = (fs.h, fs.w, fs.c);
                let mut wt = vec![0i8; w.len()];
                for y in 0..kh {
                    for xx in 0..kw {
                        for c in 0..co {
                            wt[(c * kh + y) * kw + xx] = w[(y * kw + xx) * co + c];
                        }
                    }
                }
                w = wt;
                fs = Shape4::new(co, kh, kw, 1);
            }
            let bias = t["bias"].i32();
            let mut m = vec![0; fs.n];
            let mut s = vec![0; fs.n];
            per_channel_multipliers(x.scales[0], &f.scales, out.scales[0], &mut m, &mut s).unwrap();
            let rq = Requant {
                multipliers: &m,
                shifts: &s,
                output_zero_point: out.zps[0],
                act_min: lo,
                act_max: hi,
            };
            let params = conv::Conv2dParams {
                stride_h: u("stride_h"),
                stride_w: u("stride_w"),
                dilation_h: u("dilation_h"),
                dilation_w: u("dilation_w"),
                padding: pads(opts, is.h, is.w, fs.h, fs.w),
                groups: is.c / fs.c,
            };
            let plan =
                conv::Conv2dPlan::new(params, is, x.zps[0], fs, &w, Some(&bias), rq).unwrap();
            assert_eq!(plan.output, os);
            let xi = x.i8();
            let mut scratch = vec![0u8; plan.scratch_bytes];
            let mut o = vec![0i8; n_out];
            conv::reference::eval(&plan, &xi, &mut o).unwrap();
            results.push(o.clone());
            conv::simd::eval(&plan, &xi, &mut o, &mut scratch).unwrap();
            results.push(o.clone());
            conv::eval(&plan, &xi, &mut o, &mut scratch).unwrap();
            results.push(o);
        }
        "FULLY_CONNECTED" => {
            let (x, f) = (&t["input"], &t["filter"]);
            let (rows, depth) = (x.shape[0], x.shape[1]);
            let units = f.shape[0];
            let mut m = vec![0; f.scales.len()];
            let mut s = vec![0; f.scales.len()];
            per_channel_multipliers(x.scales[0], &f.scales, out.scales[0], &mut m, &mut s).unwrap();
            let rq = Requant {
                multipliers: &m,
                shifts: &s,
                output_zero_point: out.zps[0],
                act_min: lo,
                act_max: hi,
            };
            let bias = t.get("bias").map(|b| b.i32());
            let w = f.i8();
            let plan = fully_connected::MatMulPlan::fully_connected(
                rows,
                depth,
                units,
                x.zps[0],
                &w,
                f.zps[0],
                bias.as_deref(),
                rq,
            )
            .unwrap();
            let xi = x.i8();
            let mut scratch = vec![0u8; plan.scratch_bytes];
            let mut o = vec![0i8; n_out];
            fully_connected::reference::eval(&plan, &xi, &mut o).unwrap();
            results.push(o.clone());
            fully_connected::simd::eval_matmul(&plan, &xi, &w, &mut o, &mut scratch).unwrap();
            results.push(o.clone());
            fully_connected::eval(&plan, &xi, &mut o, &mut scratch).unwrap();
            results.push(o);
        }
        "TRANSPOSE_CONV" => {
            let (x, f) = (&t["input"], &t["filter"]);
            let (is, fs) = (x.shape4(), f.shape4());
            let (sh, sw) = (u("stride_h"), u("stride_w"));
            // TFLite: padding from a conv over the output; the output shape is given.
            let tf_pad = |out: usize, k: usize, s: usize| -> usize {
                let computed = if opts["padding"] == "SAME" {
                    out.div_ceil(s)
                } else {
                    (out + s - k) / s
                };
                (((computed - 1) * s + k) as isize - out as isize).max(0) as usize / 2
            };
            let split =
                |inp: usize, out: usize, k: usize, s: usize, before: usize| -> (usize, usize) {
                    let r = ((inp - 1) * s + k) as isize - before as isize - out as isize;
                    if r >= 0 {
                        (r as usize, 0)
                    } else {
                        (0, (-r) as usize)
                    }
                };
            let (pt, pl) = (tf_pad(os.h, fs.h, sh), tf_pad(os.w, fs.w, sw));
            let (pb, oph) = split(is.h, os.h, fs.h, sh, pt);
            let (pr, opw) = split(is.w, os.w, fs.w, sw, pl);
            let mut m = vec![0; fs.n];
            let mut s = vec![0; fs.n];
            per_channel_multipliers(x.scales[0], &f.scales, out.scales[0], &mut m, &mut s).unwrap();
            let rq = Requant {
                multipliers: &m,
                shifts: &s,
                output_zero_point: out.zps[0],
                act_min: lo,
                act_max: hi,
            };
            let bias = t.get("bias").map(|b| b.i32());
            let w = f.i8();
            let params = transpose_conv::TransposeConvParams {
                stride_h: sh,
                stride_w: sw,
                dilation_h: 1,
                dilation_w: 1,
                padding: Padding {
                    top: pt,
                    bottom: pb,
                    left: pl,
                    right: pr,
                },
                output_padding_h: oph,
                output_padding_w: opw,
            };
            let plan = transpose_conv::TransposeConvPlan::new(
                params,
                is,
                x.zps[0],
                fs,
                &w,
                bias.as_deref(),
                rq,
            )
            .unwrap();
            assert_eq!(plan.output, os);
            let xi = x.i8();
            let mut scratch = vec![0u8; plan.scratch_bytes];
            let mut o = vec![0i8; n_out];
            transpose_conv::reference::eval(&plan, &xi, &mut o).unwrap();
            results.push(o.clone());
            transpose_conv::simd::eval(&plan, &xi, &mut o, &mut scratch).unwrap();
            results.push(o.clone());
            transpose_conv::eval(&plan, &xi, &mut o, &mut scratch).unwrap();
            results.push(o);
        }
        "ADD" | "MUL" => {
            let (a, b) = (&t["input"], &t["input2"]);
            let bop = if op == "ADD" {
                BinaryOp::Add(
                    AddParams::from_scales(
                        a.scales[0],
                        a.zps[0],
                        b.scales[0],
                        b.zps[0],
                        out.scales[0],
                        out.zps[0],
                    )
                    .unwrap(),
                )
            } else {
                BinaryOp::Mul(
                    MulParams::from_scales(
                        a.scales[0],
                        a.zps[0],
                        b.scales[0],
                        b.zps[0],
                        out.scales[0],
                        out.zps[0],
                    )
                    .unwrap(),
                )
            };
            let plan = BinaryPlan::new(bop, a.shape4(), b.shape4(), lo, hi).unwrap();
            assert_eq!(plan.output, os);
            let (ai, bi) = (a.i8(), b.i8());
            let mut o = vec![0i8; n_out];
            elementwise::reference::eval(&plan, &ai, &bi, &mut o).unwrap();
            results.push(o.clone());
            elementwise::simd::eval(&plan, &ai, &bi, &mut o).unwrap();
            results.push(o.clone());
            elementwise::eval(&plan, &ai, &bi, &mut o).unwrap();
            results.push(o);
        }
        "MAX_POOL_2D" | "AVERAGE_POOL_2D" => {
            let x = &t["input"];
            let is = x.shape4();
            let (fh, fw) = (u("filter_h"), u("filter_w"));
            let mut o2 = opts.clone();
            o2["dilation_h"] = 1.into();
            o2["dilation_w"] = 1.into();
            let params = PoolParams {
                kind: if op == "MAX_POOL_2D" {
                    PoolKind::Max
                } else {
                    PoolKind::Average
                },
                filter_h: fh,
                filter_w: fw,
                stride_h: u("stride_h"),
                stride_w: u("stride_w"),
                padding: pads(&o2, is.h, is.w, fh, fw),
            };
            let plan = PoolPlan::new(params, is, lo, hi).unwrap();
            assert_eq!(plan.output, os);
            let xi = x.i8();
            let mut o = vec![0i8; n_out];
            pool::reference::eval(&plan, &xi, &mut o).unwrap();
            results.push(o.clone());
            pool::simd::eval(&plan, &xi, &mut o).unwrap();
            results.push(o.clone());
            pool::eval(&plan, &xi, &mut o).unwrap();
            results.push(o);
        }
        "RESIZE_BILINEAR" | "RESIZE_NEAREST_NEIGHBOR" => {
            let x = &t["input"];
            let method = if op == "RESIZE_BILINEAR" {
                ResizeMethod::Bilinear
            } else {
                ResizeMethod::Nearest
            };
            let plan = ResizePlan::new(
                x.shape4(),
                os.h,
                os.w,
                method,
                opts["align_corners"] == true,
                opts["half_pixel_centers"] == true,
            )
            .unwrap();
            let xi = x.i8();
            let mut o = vec![0i8; n_out];
            resize::reference::eval(&plan, &xi, &mut o).unwrap();
            results.push(o.clone());
            resize::simd::eval(&plan, &xi, &mut o).unwrap();
            results.push(o.clone());
            resize::eval(&plan, &xi, &mut o).unwrap();
            results.push(o);
        }
        "SOFTMAX" => {
            let x = &t["input"];
            let depth = *x.shape.last().unwrap();
            let rows = x.data.len() / depth;
            // TFLite's int8 softmax output format.
            assert_eq!((out.scales[0], out.zps[0]), (1.0 / 256.0, -128));
            let beta = opts["beta"].as_f64().unwrap() as f32;
            let plan = SoftmaxPlan::new(rows, depth, x.scales[0], beta).unwrap();
            let xi = x.i8();
            let mut o = vec![0i8; n_out];
            softmax::reference::eval(&plan, &xi, &mut o).unwrap();
            results.push(o.clone());
            softmax::simd::eval(&plan, &xi, &mut o).unwrap();
            results.push(o.clone());
            softmax::eval(&plan, &xi, &mut o).unwrap();
            results.push(o);
        }
        _ => panic!("no replay for {op}"),
    }
    results
}

// TFLite's vectors use its default double rounding; the single-rounding build is checked by the
// core's own fixed-point tests and by the simd == reference properties instead.
#[test]

fn tflite_reference_vectors_are_bit_exact() {
    if xalign_core::SINGLE_ROUNDING {
        eprintln!("skipped: the vectors were generated with TFLite's default double rounding");
        return;
    }
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("golden/tflite/cases");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    assert!(
        files.len() >= 43,
        "expected the committed vectors in {}",
        dir.display()
    );
    let mut failures = Vec::new();
    let mut checked = 0usize;
    for f in &files {
        let case: Value = serde_json::from_str(&std::fs::read_to_string(f).unwrap()).unwrap();
        let op = case["op"].as_str().unwrap();
        for (k, set) in case["sets"].as_array().unwrap().iter().enumerate() {
            let tensors = set
                .as_object()
                .unwrap()
                .iter()
                .map(|(k, v)| (k.clone(), T::from(v)))
                .collect();
            let want = T::from(&set["output"]).i8();
            for (path, got) in
                ["reference", "simd", "eval"]
                    .iter()
                    .zip(run(op, &case["options"], &tensors))
            {
                let bad = got.iter().zip(&want).filter(|(a, b)| a != b).count();
                checked += want.len();
                if bad > 0 {
                    failures.push(format!(
                        "{} set {k} {path}: {bad}/{} differ",
                        case["name"],
                        want.len()
                    ));
                }
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} mismatching runs:\n{}",
        failures.len(),
        failures.join("\n")
    );
    eprintln!("{} files, {checked} output values bit-exact", files.len());
}
