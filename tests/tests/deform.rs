//! The int8 deformable convolution: fast path == reference bit for bit; against the f32
//! reference engine's DeformConv run on the dequantized inputs, max error ≤ 2 output LSB and
//! mean |error| ≤ 0.5 LSB; any i16 offset (the extremes included) reads zero, never out of
//! bounds; every plan error. Fixed seeds.

use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use xalign_cli::onnx::{Attr, Node};
use xalign_cli::reference::ops;
use xalign_cli::tensor::Tensor;
use xalign_core::kernels::deform::{self, DeformParams, DeformPlan, OffsetScale};
use xalign_core::tensor::Requant;
use xalign_core::{Error, Padding, Shape4};

#[derive(Debug, Clone)]
struct Case {
    params: DeformParams,
    input: Shape4,
    filter: Shape4,
    zp: i32,
    x: Vec<i8>,
    w: Vec<i8>,
    bias: Vec<i32>,
    offsets: Vec<i16>,
    offset_scale: f32,
    mask: Option<Vec<u8>>,
}

/// A random case: up to `max_c` input channels and `max_out` output channels per group.
fn case(max_c: usize, max_out: usize) -> impl Strategy<Value = Case> {
    (
        (
            1usize..=2,
            1usize..=2,
            1usize..=(max_c / 2).max(1),
            1usize..=max_out,
        ),
        (
            1usize..=3,
            1usize..=3,
            1usize..=2,
            1usize..=2,
            1usize..=2,
            1usize..=2,
        ),
        (
            [0usize..=2, 0usize..=2, 0usize..=2, 0usize..=2],
            1usize..=2,
            0usize..=5,
            0usize..=5,
        ),
        (any::<bool>(), -12i32..=-4, any::<i8>()),
    )
        .prop_flat_map(
            |((g, og, cper, cout), (kh, kw, sh, sw, dh, dw), (p, n, eh, ew), (masked, lg, zp))| {
                // Channels divisible by both group counts.
                let cin = cper * g * og;
                let cout = cout * g;
                let pad = Padding {
                    top: p[0],
                    bottom: p[1],
                    left: p[2],
                    right: p[3],
                };
                let h = ((kh - 1) * dh + 1 + eh).saturating_sub(p[0] + p[1]).max(1);
                let w = ((kw - 1) * dw + 1 + ew).saturating_sub(p[2] + p[3]).max(1);
                let params = DeformParams {
                    stride_h: sh,
                    stride_w: sw,
                    dilation_h: dh,
                    dilation_w: dw,
                    padding: pad,
                    groups: g,
                    offset_groups: og,
                };
                let oh = (h + p[0] + p[1] - ((kh - 1) * dh + 1)) / sh + 1;
                let ow = (w + p[2] + p[3] - ((kw - 1) * dw + 1)) / sw + 1;
                let taps = kh * kw;
                let input = Shape4::new(n, h, w, cin);
                let filter = Shape4::new(cout, kh, kw, cin / g);
                let n_off = n * oh * ow * 2 * og * taps;
                let n_mask = n * oh * ow * og * taps;
                (
                    Just((params, input, filter, zp as i32)),
                    prop::collection::vec(any::<i8>(), n * h * w * cin),
                    prop::collection::vec(any::<i8>(), cout * taps * (cin / g)),
                    prop::collection::vec(-50_000i32..50_000, cout),
                    // Offsets over the full i16 range or over a few pixels.
                    prop_oneof![
                        prop::collection::vec(any::<i16>(), n_off),
                        prop::collection::vec(-3000i16..3000, n_off)
                    ],
                    Just(2f32.powi(lg)),
                    if masked {
                        prop::collection::vec(any::<u8>(), n_mask)
                            .prop_map(Some)
                            .boxed()
                    } else {
                        Just(None).boxed()
                    },
                )
            },
        )
        .prop_map(
            |((params, input, filter, zp), x, w, bias, offsets, offset_scale, mask)| Case {
                params,
                input,
                filter,
                zp,
                x,
                w,
                bias,
                offsets,
                offset_scale,
                mask,
            },
        )
}

fn runner(cases: u32) -> TestRunner {
    TestRunner::new_with_rng(
        Config {
            cases,
            failure_persistence: None,
            ..Config::default()
        },
        TestRng::deterministic_rng(RngAlgorithm::ChaCha),
    )
}

#[test]
fn simd_equals_reference() {
    random_cases_equal_reference(160, 9);
}

/// The fast path at the plan's scratch and, where the plan has one, with the AMX tile's
/// optional scratch past it (from an odd address: the tile finds its own cache-line
/// boundary); `out` prefilled with 1s. With AMX on (`amx_tile_equals_reference`) the second
/// run is the AMX tile's.
fn fast_paths(
    plan: &DeformPlan<'_>,
    x: &[i8],
    offsets: &[i16],
    mask: Option<&[u8]>,
) -> Vec<Vec<i8>> {
    let o = plan.output;
    let n = o.n * o.h * o.w * o.c;
    let mut sizes = vec![(plan.scratch_bytes, 0)];
    if plan.amx_bytes > 0 {
        sizes.push((plan.scratch_bytes + plan.amx_bytes, 1));
    }
    sizes
        .into_iter()
        .map(|(bytes, skip)| {
            let mut out = vec![1i8; n];
            let mut scratch = vec![0x5Au8; bytes + skip];
            deform::simd::eval(plan, x, offsets, mask, &mut out, &mut scratch[skip..]).unwrap();
            out
        })
        .collect()
}

/// The AMX tile (where the CPU and OS have it: `xalign_cli::amx::request`; elsewhere these
/// run the other fast paths again) against the reference: the random cases, the wide channel
/// runs, and samples at both ends of their range (±4080: `hi` bytes −16 and 15). Sixteen-pixel
/// tiles over 30 pixels (one partial), batches of two, depths on and off 64-byte chunks
/// (576 = 9·64, 297), one, two, three and a partial block of output channels.
#[test]
fn amx_tile_equals_reference() {
    if xalign_cli::amx::request() {
        eprintln!("AMX on: the cases run on the AMX tile");
    } else {
        eprintln!("AMX not available here: the cases run on the build's other paths");
    }
    // Up to 40 output channels per group: the tile takes more than 16.
    random_cases_equal_reference(64, 40);
    wide_channel_cases();
    for (x, zp) in [(127i8, -128), (-128, 127)] {
        let (input, filter) = (Shape4::new(1, 4, 17, 64), Shape4::new(40, 3, 3, 64));
        let params = DeformParams {
            padding: Padding {
                top: 1,
                bottom: 1,
                left: 1,
                right: 1,
            },
            ..DeformParams::default()
        };
        let w: Vec<i8> = (0..filter.n * 9 * 64)
            .map(|i| (i * 37 % 256) as i8)
            .collect();
        let mult: Vec<i32> = (0..40).map(|c| (1 << 30) + c * 7_919).collect();
        let shift: Vec<i32> = (0..40).map(|c| -17 - c % 3).collect();
        let rq = Requant {
            multipliers: &mult,
            shifts: &shift,
            output_zero_point: 0,
            act_min: -128,
            act_max: 127,
        };
        let plan =
            DeformPlan::new(params, input, zp, filter, &w, None, 1.0 / 1024.0, false, rq).unwrap();
        let xs = vec![x; 4 * 17 * 64];
        let off = vec![0i16; plan.offsets_len()];
        let n = plan.output.n * plan.output.h * plan.output.w * 40;
        let mut a = vec![0i8; n];
        deform::reference::eval(&plan, &xs, &off, None, &mut a).unwrap();
        for b in fast_paths(&plan, &xs, &off, None) {
            assert_eq!(a, b, "samples ±4080, x {x}, zp {zp}");
        }
        assert!(a.iter().any(|&v| v != -128 && v != 127), "saturated");
    }
}

fn random_cases_equal_reference(cases: u32, max_out: usize) {
    runner(cases)
        .run(
            &(
                case(40, max_out),
                prop::collection::vec((1i32 << 30)..i32::MAX, 1),
                -31i32..=0,
                any::<i8>(),
            ),
            |(c, m, s, zo)| {
                // Per-tensor on odd output zero points, else per channel (the fast path's
                // eight-lane finish reads a multiplier and shift per lane); no bias on odd
                // input zero points.
                let cout = c.filter.n;
                let (m, s): (Vec<i32>, Vec<i32>) = if zo % 2 != 0 {
                    (m, vec![s])
                } else {
                    (0..cout as i32)
                        .map(|o| ((m[0] - o * 977).max(1 << 30), (s - o % 3).max(-31)))
                        .unzip()
                };
                let rq = Requant {
                    multipliers: &m,
                    shifts: &s,
                    output_zero_point: zo as i32,
                    act_min: -128,
                    act_max: 127,
                };
                let bias = (c.zp % 2 == 0).then_some(c.bias.as_slice());
                let plan = DeformPlan::new(
                    c.params,
                    c.input,
                    c.zp,
                    c.filter,
                    &c.w,
                    bias,
                    c.offset_scale,
                    c.mask.is_some(),
                    rq,
                )
                .unwrap();
                let n = plan.output.n * plan.output.h * plan.output.w * plan.output.c;
                let mut a = vec![0i8; n];
                let mask = c.mask.as_deref();
                deform::reference::eval(&plan, &c.x, &c.offsets, mask, &mut a).unwrap();
                for b in fast_paths(&plan, &c.x, &c.offsets, mask) {
                    prop_assert_eq!(&a, &b);
                }
                Ok(())
            },
        )
        .unwrap();
}

/// NHWC int8 → NCHW f32 (dequantized).
fn to_nchw(s: Shape4, v: &[f64]) -> Vec<f32> {
    let mut out = vec![0f32; v.len()];
    for b in 0..s.n {
        for y in 0..s.h {
            for x in 0..s.w {
                for c in 0..s.c {
                    out[((b * s.c + c) * s.h + y) * s.w + x] = v[s.offset(b, y, x, c)] as f32;
                }
            }
        }
    }
    out
}

/// The f32 reference engine's DeformConv on the dequantized inputs, NHWC out.
fn f32_reference(c: &Case, s_x: f32, s_w: &[f32], oh: usize, ow: usize) -> Vec<f64> {
    let (is, fs, p) = (c.input, c.filter, c.params);
    let taps = fs.h * fs.w;
    let og = p.offset_groups;
    let x: Vec<f64> =
        c.x.iter()
            .map(|&q| s_x as f64 * (q as i32 - c.zp) as f64)
            .collect();
    let xt = Tensor::f32(vec![is.n, is.c, is.h, is.w], to_nchw(is, &x));
    // Weights OHWI → OIHW.
    let mut w = vec![0f32; c.w.len()];
    for m in 0..fs.n {
        for i in 0..fs.h {
            for j in 0..fs.w {
                for ci in 0..fs.c {
                    w[((m * fs.c + ci) * fs.h + i) * fs.w + j] =
                        s_w[m] * c.w[fs.offset(m, i, j, ci)] as f32;
                }
            }
        }
    }
    let wt = Tensor::f32(vec![fs.n, fs.c, fs.h, fs.w], w);
    let off_shape = Shape4::new(is.n, oh, ow, 2 * og * taps);
    let off: Vec<f64> = c
        .offsets
        .iter()
        .map(|&q| c.offset_scale as f64 * q as f64)
        .collect();
    let offt = Tensor::f32(vec![is.n, 2 * og * taps, oh, ow], to_nchw(off_shape, &off));
    let bias: Vec<f32> = (0..fs.n)
        .map(|m| (s_x as f64 * s_w[m] as f64 * c.bias[m] as f64) as f32)
        .collect();
    let bt = Tensor::f32(vec![fs.n], bias);
    let maskt = c.mask.as_ref().map(|mk| {
        let ms = Shape4::new(is.n, oh, ow, og * taps);
        let v: Vec<f64> = mk.iter().map(|&q| q as f64 / 256.0).collect();
        Tensor::f32(vec![is.n, og * taps, oh, ow], to_nchw(ms, &v))
    });
    let node = Node {
        name: "dcn".into(),
        op: "DeformConv".into(),
        domain: String::new(),
        inputs: vec![],
        outputs: vec!["y".into()],
        attrs: vec![
            (
                "dilations".into(),
                Attr::Ints(vec![p.dilation_h as i64, p.dilation_w as i64]),
            ),
            (
                "strides".into(),
                Attr::Ints(vec![p.stride_h as i64, p.stride_w as i64]),
            ),
            (
                "pads".into(),
                Attr::Ints(vec![
                    p.padding.top as i64,
                    p.padding.left as i64,
                    p.padding.bottom as i64,
                    p.padding.right as i64,
                ]),
            ),
            ("group".into(), Attr::Int(p.groups as i64)),
            ("offset_group".into(), Attr::Int(og as i64)),
        ],
    };
    let args = [Some(&xt), Some(&wt), Some(&offt), Some(&bt), maskt.as_ref()];
    let y = ops::run(&node, 19, &args).unwrap().remove(0);
    let yv = y.as_f32().unwrap();
    // NCHW → NHWC.
    let os = Shape4::new(is.n, oh, ow, fs.n);
    let mut out = vec![0f64; yv.len()];
    for b in 0..os.n {
        for m in 0..os.c {
            for yy in 0..oh {
                for xx in 0..ow {
                    out[os.offset(b, yy, xx, m)] = yv[((b * os.c + m) * oh + yy) * ow + xx] as f64;
                }
            }
        }
    }
    out
}

#[test]
fn int8_is_within_2_lsb_of_f32_on_the_dequantized_inputs() {
    use std::cell::Cell;
    let (worst, sum, count) = (Cell::new(0f64), Cell::new(0f64), Cell::new(0usize));
    runner(64)
        .run(
            &(case(24, 9), 0.002f32..0.05, 0.001f32..0.02),
            |(mut c, s_x, s_w0)| {
                // Offsets of a few pixels for this accuracy test (huge ones only read zeros).
                for o in &mut c.offsets {
                    *o = (*o as i32 % 3000) as i16;
                }
                c.offset_scale = 1.0 / 256.0;
                let fs = c.filter;
                let s_w: Vec<f32> = (0..fs.n).map(|m| s_w0 * (1.0 + 0.1 * m as f32)).collect();
                let p = c.params;
                let oh = (c.input.h + p.padding.top + p.padding.bottom
                    - ((fs.h - 1) * p.dilation_h + 1))
                    / p.stride_h
                    + 1;
                let ow = (c.input.w + p.padding.left + p.padding.right
                    - ((fs.w - 1) * p.dilation_w + 1))
                    / p.stride_w
                    + 1;
                let y = f32_reference(&c, s_x, &s_w, oh, ow);
                let peak = y.iter().fold(0f64, |a, v| a.max(v.abs()));
                if peak == 0.0 {
                    return Ok(());
                }
                let s_out = (peak / 127.0) as f32;
                let (mut m, mut s) = (vec![0i32; fs.n], vec![0i32; fs.n]);
                deform::requant_multipliers(s_x, &s_w, s_out, &mut m, &mut s).unwrap();
                let rq = Requant {
                    multipliers: &m,
                    shifts: &s,
                    output_zero_point: 0,
                    act_min: -128,
                    act_max: 127,
                };
                let plan = DeformPlan::new(
                    c.params,
                    c.input,
                    c.zp,
                    c.filter,
                    &c.w,
                    Some(&c.bias),
                    c.offset_scale,
                    c.mask.is_some(),
                    rq,
                )
                .unwrap();
                let mut q = vec![0i8; y.len()];
                let mut scratch = vec![0u8; plan.scratch_bytes];
                deform::eval(
                    &plan,
                    &c.x,
                    &c.offsets,
                    c.mask.as_deref(),
                    &mut q,
                    &mut scratch,
                )
                .unwrap();
                for (&qv, &yv) in q.iter().zip(&y) {
                    let e = (qv as f64 - yv / s_out as f64).abs();
                    worst.set(worst.get().max(e));
                    sum.set(sum.get() + e);
                    count.set(count.get() + 1);
                    prop_assert!(
                        e <= 2.0,
                        "error {e} LSB: int8 {qv}, f32 {}",
                        yv / s_out as f64
                    );
                }
                Ok(())
            },
        )
        .unwrap();
    let (worst, count) = (worst.get(), count.get());
    let mean = sum.get() / count as f64;
    eprintln!("deform int8 vs f32: max {worst:.3} LSB, mean {mean:.4} LSB over {count} outputs");
    assert!(mean <= 0.5, "mean error {mean} LSB");
    assert!(count > 1000, "too few outputs compared: {count}");
}

#[test]
fn extreme_offsets_read_zero() {
    // 1×1 kernel, bias 0: every output whose offset leaves the image is exactly the zero point.
    let input = Shape4::new(1, 4, 5, 3);
    let filter = Shape4::new(2, 1, 1, 3);
    let x = vec![100i8; input.n * input.h * input.w * input.c];
    let w = vec![1i8, 2, 3, -1, -2, -3];
    let m = [1 << 30];
    let rq = Requant {
        multipliers: &m,
        shifts: &[0],
        output_zero_point: 7,
        act_min: -128,
        act_max: 127,
    };
    for scale in [1.0f32, 1.0 / 1024.0, 2f32.powi(-20), 1024.0] {
        let plan = DeformPlan::new(
            DeformParams::default(),
            input,
            -3,
            filter,
            &w,
            None,
            scale,
            false,
            rq,
        )
        .unwrap();
        for &(dy, dx) in &[
            (i16::MIN, 0),
            (i16::MAX, 0),
            (0, i16::MIN),
            (0, i16::MAX),
            (i16::MIN, i16::MAX),
        ] {
            let mut off = vec![0i16; plan.offsets_len()];
            for p in 0..20 {
                off[2 * p] = dy;
                off[2 * p + 1] = dx;
            }
            let mut out = vec![0i8; 40];
            let mut scratch = vec![0u8; plan.scratch_bytes];
            deform::eval(&plan, &x, &off, None, &mut out, &mut scratch).unwrap();
            let mut r = vec![0i8; 40];
            deform::reference::eval(&plan, &x, &off, None, &mut r).unwrap();
            assert_eq!(out, r);
            // The sample moves by |q|·scale pixels: at least 1 px out of a 4×5 image unless tiny.
            if (32767.0 * scale) >= 5.0 {
                assert!(
                    out.iter().all(|&v| v == 7),
                    "scale {scale}, ({dy},{dx}): {out:?}"
                );
            }
        }
    }
}

#[test]
fn zero_offsets_and_full_mask_are_a_plain_convolution() {
    use xalign_core::kernels::conv;
    let input = Shape4::new(1, 6, 7, 4);
    let filter = Shape4::new(5, 3, 3, 4);
    let x: Vec<i8> = (0..168).map(|i| ((i * 37) % 255) as i8).collect();
    let w: Vec<i8> = (0..180)
        .map(|i: i32| ((i * 53) % 200 - 100) as i8)
        .collect();
    let bias: Vec<i32> = vec![100, -200, 300, 0, 5];
    let (mut m, mut s) = ([0i32; 5], [0i32; 5]);
    let s_w = [0.01f32; 5];
    deform::requant_multipliers(0.05, &s_w, 0.5, &mut m, &mut s).unwrap();
    let rq = Requant {
        multipliers: &m,
        shifts: &s,
        output_zero_point: -5,
        act_min: -128,
        act_max: 127,
    };
    let pad = Padding {
        top: 1,
        bottom: 1,
        left: 1,
        right: 1,
    };
    let params = DeformParams {
        padding: pad,
        ..DeformParams::default()
    };
    let plan = DeformPlan::new(
        params,
        input,
        11,
        filter,
        &w,
        Some(&bias),
        1.0 / 64.0,
        false,
        rq,
    )
    .unwrap();
    let off = vec![0i16; plan.offsets_len()];
    let mut y = vec![0i8; 6 * 7 * 5];
    let mut scratch = vec![0u8; plan.scratch_bytes];
    deform::eval(&plan, &x, &off, None, &mut y, &mut scratch).unwrap();
    // The same conv with multipliers for the undivided scale.
    let (mut cm, mut cs) = ([0i32; 5], [0i32; 5]);
    xalign_core::tensor::per_channel_multipliers(0.05, &s_w, 0.5, &mut cm, &mut cs).unwrap();
    let crq = Requant {
        multipliers: &cm,
        shifts: &cs,
        ..rq
    };
    let cparams = conv::Conv2dParams {
        padding: pad,
        ..conv::Conv2dParams::default()
    };
    let cplan = conv::Conv2dPlan::new(cparams, input, 11, filter, &w, Some(&bias), crq).unwrap();
    let mut yc = vec![0i8; 6 * 7 * 5];
    conv::reference::eval(&cplan, &x, &mut yc).unwrap();
    // Integer samples are exact (x − zp)·16, so only the multipliers' rounding differs.
    for (a, b) in y.iter().zip(&yc) {
        assert!((*a as i32 - *b as i32).abs() <= 1, "{a} vs {b}");
    }
}

#[test]
fn plan_errors() {
    let input = Shape4::new(1, 4, 4, 8);
    let filter = Shape4::new(4, 3, 3, 8);
    let w = vec![0i8; 4 * 9 * 8];
    let m = [1 << 30];
    let rq = Requant {
        multipliers: &m,
        shifts: &[0],
        output_zero_point: 0,
        act_min: -128,
        act_max: 127,
    };
    let p = DeformParams {
        padding: Padding {
            top: 1,
            bottom: 1,
            left: 1,
            right: 1,
        },
        ..DeformParams::default()
    };
    let ok = DeformPlan::new(p, input, 0, filter, &w, None, 0.01, true, rq).unwrap();
    let bad_groups = DeformParams {
        offset_groups: 3,
        ..p
    };
    assert_eq!(
        DeformPlan::new(bad_groups, input, 0, filter, &w, None, 0.01, true, rq).unwrap_err(),
        Error::InvalidGroups
    );
    assert!(DeformPlan::new(p, input, 0, filter, &w, None, f32::NAN, true, rq).is_err());
    assert!(DeformPlan::new(p, input, 0, filter, &w, None, 0.0, true, rq).is_err());
    assert!(DeformPlan::new(p, input, 0, filter, &w[1..], None, 0.01, true, rq).is_err());
    assert!(DeformPlan::new(p, input, 200, filter, &w, None, 0.01, true, rq).is_err());
    let big_bias = vec![1 << 28; 4];
    assert_eq!(
        DeformPlan::new(p, input, 0, filter, &w, Some(&big_bias), 0.01, true, rq).unwrap_err(),
        Error::AccumulationTooDeep
    );
    let deep = Shape4::new(1, 4, 4, 512);
    let wd = vec![0i8; 4 * 9 * 512];
    assert_eq!(
        DeformPlan::new(
            p,
            deep,
            0,
            Shape4::new(4, 3, 3, 512),
            &wd,
            None,
            0.01,
            true,
            rq
        )
        .unwrap_err(),
        Error::AccumulationTooDeep
    );
    // Buffers: wrong lengths and a missing mask are errors, output untouched.
    let x = vec![0i8; 128];
    let off = vec![0i16; ok.offsets_len()];
    let mask = vec![0u8; ok.mask_len()];
    let mut out = vec![9i8; 64];
    let mut scratch = vec![0u8; ok.scratch_bytes];
    assert!(deform::eval(&ok, &x, &off, None, &mut out, &mut scratch).is_err());
    assert!(deform::eval(&ok, &x, &off[1..], Some(&mask), &mut out, &mut scratch).is_err());
    if !xalign_core::FORCE_SCALAR {
        // (The reference path needs no scratch.)
        assert!(deform::eval(&ok, &x, &off, Some(&mask), &mut out, &mut scratch[1..]).is_err());
    }
    assert!(out.iter().all(|&v| v == 9));
    deform::eval(&ok, &x, &off, Some(&mask), &mut out, &mut scratch).unwrap();
    assert!(OffsetScale::from_scale(1e30).is_err());
}

/// Wide channel runs (the AVX-512 builds sample 32 channels per step and finish the rest on
/// eight lanes and one by one): runs of 32, 33, 71 and 64 channels (two conv groups of 64,
/// two offset groups of 48), with zero offsets (every tap on one pixel: the Q15 weight 32768
/// case), fractional offsets up to ±3 px, and up to ±6 px (taps wholly and partly outside the image), with and
/// without a mask, at the extreme input zero points; per-channel requantization, with and
/// without bias. Fast path == reference bit for bit.
#[test]
fn wide_channel_runs_equal_reference() {
    wide_channel_cases();
}

fn wide_channel_cases() {
    let mut seed = 0x2545_f491u64;
    let mut next = move || {
        seed = seed
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (seed >> 33) as u32
    };
    let mut cases = 0;
    for (cin, groups, offset_groups, cout) in [
        (32, 1, 1, 8),
        (33, 1, 1, 13),
        (71, 1, 1, 16),
        (128, 2, 1, 20),
        (96, 1, 2, 9),
        (64, 1, 1, 40),
    ] {
        for offsets_kind in 0..3 {
            for (zp, masked, with_bias) in
                [(-128, false, true), (127, true, false), (3, true, true)]
            {
                let input = Shape4::new(1, 5, 6, cin);
                let filter = Shape4::new(cout, 3, 3, cin / groups);
                let params = DeformParams {
                    padding: Padding {
                        top: 1,
                        bottom: 1,
                        left: 1,
                        right: 1,
                    },
                    groups,
                    offset_groups,
                    ..DeformParams::default()
                };
                let x: Vec<i8> = (0..input.n * input.h * input.w * cin)
                    .map(|_| next() as i8)
                    .collect();
                let w: Vec<i8> = (0..cout * 9 * (cin / groups))
                    .map(|_| next() as i8)
                    .collect();
                let bias: Vec<i32> = (0..cout as i32).map(|c| c * 3_001 - 20_000).collect();
                let mult: Vec<i32> = (0..cout as i32).map(|c| (1 << 30) + c * 7_919).collect();
                let shift: Vec<i32> = (0..cout as i32).map(|c| -9 - c % 4).collect();
                let n_off = 5 * 6 * 2 * offset_groups * 9;
                let offsets: Vec<i16> = (0..n_off)
                    .map(|_| match offsets_kind {
                        0 => 0,
                        1 => (next() % 6001) as i16 - 3000,
                        // Up to ±6 px on a 5×6 image: many taps wholly or partly outside.
                        _ => (next() % 12_001) as i16 - 6_000,
                    })
                    .collect();
                let mask: Vec<u8> = (0..n_off / 2).map(|_| next() as u8).collect();
                let rq = Requant {
                    multipliers: &mult,
                    shifts: &shift,
                    output_zero_point: -5,
                    act_min: -128,
                    act_max: 127,
                };
                let plan = DeformPlan::new(
                    params,
                    input,
                    zp,
                    filter,
                    &w,
                    with_bias.then_some(bias.as_slice()),
                    1.0 / 1024.0,
                    masked,
                    rq,
                )
                .unwrap();
                let mask = masked.then_some(mask.as_slice());
                let len = plan.output.n * plan.output.h * plan.output.w * cout;
                let mut a = vec![0i8; len];
                deform::reference::eval(&plan, &x, &offsets, mask, &mut a).unwrap();
                for b in fast_paths(&plan, &x, &offsets, mask) {
                    assert_eq!(a, b, "{cin}/{groups}/{offset_groups}→{cout}, offsets {offsets_kind}, zp {zp}, mask {masked}");
                }
                assert!(
                    a.iter().any(|&v| v != -128 && v != 127 && v != -5),
                    "saturated: {a:?}"
                );
                cases += 1;
            }
        }
    }
    assert_eq!(cases, 54);
}
