//! Property tests: every kernel's `wide` path equals its reference bit for bit, over random
//! shapes (channels 1..=67 so SIMD tails appear, kernels 1..=7, strides and dilations 1..=3,
//! asymmetric paddings, batch 1..=3), zero points over the whole int8 range, random
//! per-channel multipliers with shifts from −31 to +8 and random clamps. Fixed seeds.
//!
//! One macro drives every op (as tract-linalg runs one test body over every implementation).

use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use xalign_core::kernels::concat::{self, Axis, ConcatPlan};
use xalign_core::kernels::elementwise::{self, AddParams, BinaryOp, BinaryPlan, MulParams};
use xalign_core::kernels::grid_sample::{self, GridSamplePlan, GridTap, SampleMode};
use xalign_core::kernels::lut::{self, LutFunction, LutPlan};
use xalign_core::kernels::pool::{self, PoolKind, PoolParams, PoolPlan};
use xalign_core::kernels::resize::{self, ResizeMethod, ResizePlan};
use xalign_core::kernels::{conv, fully_connected, transpose_conv};
use xalign_core::tensor::{QuantParams, Requant};
use xalign_core::{Padding, Shape4};

/// Runs `body` over `cases` values of `strategy` from a fixed seed.
macro_rules! simd_matches_reference {
    ($name:ident, $cases:expr, $strategy:expr, $body:expr) => {
        #[test]
        fn $name() {
            let mut runner = TestRunner::new_with_rng(
                Config {
                    cases: $cases,
                    failure_persistence: None,
                    ..Config::default()
                },
                TestRng::deterministic_rng(RngAlgorithm::ChaCha),
            );
            runner.run(&$strategy, $body).unwrap();
        }
    };
}

fn bytes(n: usize) -> impl Strategy<Value = Vec<i8>> {
    prop::collection::vec(any::<i8>(), n)
}

/// Random TFLite-style requantization for `channels` outputs (per-channel or per-tensor).
fn requant(channels: usize) -> impl Strategy<Value = (Vec<i32>, Vec<i32>, i32, i32, i32)> {
    let per = prop_oneof![Just(1usize), Just(channels)];
    (per, any::<i8>(), -128i32..=127, 0i32..=255).prop_flat_map(|(n, zp, lo, span)| {
        let hi = (lo + span).min(127);
        (
            prop::collection::vec((1i32 << 30)..i32::MAX, n),
            prop::collection::vec(-31i32..=8, n),
            Just(zp as i32),
            Just(lo),
            Just(hi),
        )
    })
}

#[derive(Debug, Clone)]
struct ConvCase {
    params: conv::Conv2dParams,
    input: Shape4,
    filter: Shape4,
    zp: i32,
    x: Vec<i8>,
    w: Vec<i8>,
    bias: Vec<i32>,
    rq: (Vec<i32>, Vec<i32>, i32, i32, i32),
}

fn conv_case() -> impl Strategy<Value = ConvCase> {
    // groups: 0 = dense, 1 = grouped (2 or 3), 2 = depthwise with multiplier 1..3
    (
        0usize..3,
        1usize..=3,
        1usize..=7,
        1usize..=7,
        1usize..=3,
        1usize..=3,
        1usize..=3,
        1usize..=3,
        [0usize..=3, 0usize..=3, 0usize..=3, 0usize..=3],
        0usize..=6,
        0usize..=6,
    )
        .prop_flat_map(|(gk, n, kh, kw, sh, sw, dh, dw, pads, eh, ew)| {
            let ch = match gk {
                0 => (1usize..=67, Just(1usize), 1usize..=19).boxed(),
                1 => (1usize..=12, 2usize..=3, 1usize..=6).boxed(),
                _ => (1usize..=33, Just(0usize), 1usize..=3).boxed(),
            };
            (Just((n, kh, kw, sh, sw, dh, dw, pads, eh, ew)), ch)
        })
        .prop_flat_map(|((n, kh, kw, sh, sw, dh, dw, p, eh, ew), (cg, g, og))| {
            let (groups, cin, cout, fc) = if g == 0 {
                (cg, cg, cg * og, 1)
            } else {
                (g, cg * g, og * g, cg)
            };
            let pad = Padding {
                top: p[0],
                bottom: p[1],
                left: p[2],
                right: p[3],
            };
            let h = ((kh - 1) * dh + 1 + eh).saturating_sub(p[0] + p[1]).max(1);
            let w = ((kw - 1) * dw + 1 + ew).saturating_sub(p[2] + p[3]).max(1);
            let params = conv::Conv2dParams {
                stride_h: sh,
                stride_w: sw,
                dilation_h: dh,
                dilation_w: dw,
                padding: pad,
                groups,
            };
            let input = Shape4::new(n, h, w, cin);
            let filter = Shape4::new(cout, kh, kw, fc);
            (
                Just(params),
                Just(input),
                Just(filter),
                any::<i8>(),
                bytes(n * h * w * cin),
                bytes(cout * kh * kw * fc),
                prop::collection::vec(-100_000i32..100_000, cout),
                requant(cout),
            )
        })
        .prop_map(|(params, input, filter, zp, x, w, bias, rq)| ConvCase {
            params,
            input,
            filter,
            zp: zp as i32,
            x,
            w,
            bias,
            rq,
        })
}

simd_matches_reference!(
    conv_simd_equals_reference,
    160,
    conv_case(),
    |c: ConvCase| {
        let rq = Requant {
            multipliers: &c.rq.0,
            shifts: &c.rq.1,
            output_zero_point: c.rq.2,
            act_min: c.rq.3,
            act_max: c.rq.4,
        };
        let plan =
            conv::Conv2dPlan::new(c.params, c.input, c.zp, c.filter, &c.w, Some(&c.bias), rq)
                .unwrap();
        let n = plan.output.n * plan.output.h * plan.output.w * plan.output.c;
        let (mut a, mut b) = (vec![0i8; n], vec![1i8; n]);
        let mut scratch = vec![0u8; plan.scratch_bytes];
        conv::reference::eval(&plan, &c.x, &mut a).unwrap();
        conv::simd::eval(&plan, &c.x, &mut b, &mut scratch).unwrap();
        prop_assert_eq!(a, b);
        Ok(())
    }
);

simd_matches_reference!(
    conv_i16_simd_equals_reference_and_int8_is_its_clamp,
    96,
    conv_case(),
    |c: ConvCase| {
        let rq16 = Requant {
            multipliers: &c.rq.0,
            shifts: &c.rq.1,
            output_zero_point: 0,
            act_min: -32768,
            act_max: 32767,
        };
        let plan =
            conv::Conv2dPlan::new_i16(c.params, c.input, c.zp, c.filter, &c.w, Some(&c.bias), rq16)
                .unwrap();
        let n = plan.output.n * plan.output.h * plan.output.w * plan.output.c;
        let (mut a, mut b) = (vec![0i16; n], vec![1i16; n]);
        let mut scratch = vec![0u8; plan.scratch_bytes];
        conv::reference::eval_i16(&plan, &c.x, &mut a).unwrap();
        conv::eval_i16(&plan, &c.x, &mut b, &mut scratch).unwrap();
        prop_assert_eq!(&a, &b);
        // The int8 plan with the same multipliers is the i16 result clamped to int8.
        let rq8 = Requant {
            act_min: -128,
            act_max: 127,
            ..rq16
        };
        let p8 = conv::Conv2dPlan::new(c.params, c.input, c.zp, c.filter, &c.w, Some(&c.bias), rq8)
            .unwrap();
        let mut c8 = vec![0i8; n];
        conv::reference::eval(&p8, &c.x, &mut c8).unwrap();
        for (x8, x16) in c8.iter().zip(&a) {
            prop_assert_eq!(*x8 as i16, (*x16).clamp(-128, 127));
        }
        // Writing into the wrong element type is refused.
        let mut wrong = vec![0i8; n];
        prop_assert!(conv::eval(&plan, &c.x, &mut wrong, &mut scratch).is_err());
        Ok(())
    }
);

simd_matches_reference!(
    transpose_conv_simd_equals_reference,
    128,
    (
        1usize..=2,
        1usize..=6,
        1usize..=6,
        1usize..=5,
        1usize..=5,
        1usize..=3,
        1usize..=3,
        1usize..=2,
        1usize..=35,
        1usize..=9,
        [0usize..=2, 0usize..=2, 0usize..=2, 0usize..=2]
    )
        .prop_flat_map(|(n, h, w, kh, kw, sh, sw, d, cin, cout, p)| {
            let params = transpose_conv::TransposeConvParams {
                stride_h: sh,
                stride_w: sw,
                dilation_h: d,
                dilation_w: d,
                padding: Padding {
                    top: p[0],
                    bottom: p[1],
                    left: p[2],
                    right: p[3],
                },
                output_padding_h: (sh.max(d) - 1).min(1),
                output_padding_w: 0,
            };
            (
                Just(params),
                Just(Shape4::new(n, h, w, cin)),
                Just(Shape4::new(cout, kh, kw, cin)),
                any::<i8>(),
                bytes(n * h * w * cin),
                bytes(cout * kh * kw * cin),
                requant(cout),
            )
        }),
    |(params, is, fs, zp, x, w, rq)| {
        let rq = Requant {
            multipliers: &rq.0,
            shifts: &rq.1,
            output_zero_point: rq.2,
            act_min: rq.3,
            act_max: rq.4,
        };
        let Ok(plan) =
            transpose_conv::TransposeConvPlan::new(params, is, zp as i32, fs, &w, None, rq)
        else {
            // Padding larger than the full output: a typed error, nothing to compare.
            return Ok(());
        };
        let n = plan.output.n * plan.output.h * plan.output.w * plan.output.c;
        let (mut a, mut b) = (vec![0i8; n], vec![1i8; n]);
        let mut scratch = vec![0u8; plan.scratch_bytes];
        transpose_conv::reference::eval(&plan, &x, &mut a).unwrap();
        transpose_conv::simd::eval(&plan, &x, &mut b, &mut scratch).unwrap();
        prop_assert_eq!(a, b);
        Ok(())
    }
);

simd_matches_reference!(
    matmul_simd_equals_reference,
    160,
    (1usize..=3, 1usize..=5, 1usize..=67, 1usize..=23).prop_flat_map(|(bt, r, d, u)| (
        Just((bt, r, d, u)),
        any::<i8>(),
        any::<i8>(),
        bytes(bt * r * d),
        bytes(bt * u * d),
        prop::collection::vec(-50_000i32..50_000, u),
        requant(u)
    )),
    |((bt, r, d, u), zl, zr, l, rh, bias, rq)| {
        let rq = Requant {
            multipliers: &rq.0,
            shifts: &rq.1,
            output_zero_point: rq.2,
            act_min: rq.3,
            act_max: rq.4,
        };
        let shape = fully_connected::MatMulShape {
            batches: bt,
            rows: r,
            depth: d,
            units: u,
        };
        let plan =
            fully_connected::MatMulPlan::matmul(shape, zl as i32, zr as i32, Some(&bias), rq)
                .unwrap();
        let (mut a, mut b) = (vec![0i8; bt * r * u], vec![1i8; bt * r * u]);
        let mut scratch = vec![0u8; plan.scratch_bytes];
        fully_connected::reference::eval_matmul(&plan, &l, &rh, &mut a).unwrap();
        fully_connected::simd::eval_matmul(&plan, &l, &rh, &mut b, &mut scratch).unwrap();
        prop_assert_eq!(a, b);
        Ok(())
    }
);

fn bshape(full: [usize; 4], mask: u8) -> Shape4 {
    let d = |i: usize| if mask & (1 << i) != 0 { 1 } else { full[i] };
    Shape4::new(d(0), d(1), d(2), d(3))
}

simd_matches_reference!(
    add_mul_simd_equals_reference,
    256,
    (
        [1usize..=3, 1usize..=4, 1usize..=4, 1usize..=67],
        0u8..16,
        0u8..16,
        any::<bool>(),
        [0.001f32..2.0, 0.001f32..2.0, 0.001f32..2.0],
        [any::<i8>(), any::<i8>(), any::<i8>()],
        -128i32..=0,
        0i32..=127
    )
        .prop_flat_map(|(full, ma, mb, add, s, z, lo, hi)| {
            let (a, b) = (bshape(full, ma), bshape(full, mb));
            (
                Just((a, b, add, s, z, lo, hi)),
                bytes(a.n * a.h * a.w * a.c),
                bytes(b.n * b.h * b.w * b.c),
            )
        }),
    |((sa, sb, add, s, z, lo, hi), a, b)| {
        let (z0, z1, z2) = (z[0] as i32, z[1] as i32, z[2] as i32);
        let op = if add {
            AddParams::from_scales(s[0], z0, s[1], z1, s[2], z2).map(BinaryOp::Add)
        } else {
            MulParams::from_scales(s[0], z0, s[1], z1, s[2], z2).map(BinaryOp::Mul)
        };
        let plan = BinaryPlan::new(op.unwrap(), sa, sb, lo, hi).unwrap();
        let n = plan.output.n * plan.output.h * plan.output.w * plan.output.c;
        let (mut x, mut y) = (vec![0i8; n], vec![1i8; n]);
        elementwise::reference::eval(&plan, &a, &b, &mut x).unwrap();
        elementwise::simd::eval(&plan, &a, &b, &mut y).unwrap();
        prop_assert_eq!(x, y);
        Ok(())
    }
);

simd_matches_reference!(
    add_mul_full_shapes_equal_reference,
    256,
    (
        [1usize..=2, 1usize..=3, 1usize..=5, 1usize..=70],
        any::<bool>(),
        [1e-4f32..4.0, 1e-4f32..4.0, 1e-4f32..4.0],
        [any::<i8>(), any::<i8>(), any::<i8>()],
        prop::sample::select(vec![-128i32, 0]),
        prop::sample::select(vec![0i32, 127]),
    )
        .prop_flat_map(|(d, add, s, z, lo, hi)| {
            let shape = Shape4::new(d[0], d[1], d[2], d[3]);
            let n = shape.n * shape.h * shape.w * shape.c;
            (Just((shape, add, s, z, lo, hi)), bytes(n), bytes(n))
        }),
    |((shape, add, s, z, lo, hi), a, b)| {
        // No side broadcasts: the whole tensor is one run (16-lane chunks and a scalar tail).
        check_binary(
            shape,
            add,
            s,
            [z[0] as i32, z[1] as i32, z[2] as i32],
            (lo, hi),
            &a,
            &b,
        )
        .map_err(TestCaseError::fail)
    }
);

/// Reference against fast path for one add or mul over equal shapes (`Err` names the case).
fn check_binary(
    shape: Shape4,
    add: bool,
    s: [f32; 3],
    z: [i32; 3],
    (lo, hi): (i32, i32),
    a: &[i8],
    b: &[i8],
) -> Result<(), String> {
    let op = if add {
        AddParams::from_scales(s[0], z[0], s[1], z[1], s[2], z[2]).map(BinaryOp::Add)
    } else {
        MulParams::from_scales(s[0], z[0], s[1], z[1], s[2], z[2]).map(BinaryOp::Mul)
    };
    let plan = BinaryPlan::new(op.map_err(|e| e.to_string())?, shape, shape, lo, hi).unwrap();
    let (mut x, mut y) = (vec![0i8; a.len()], vec![1i8; a.len()]);
    elementwise::reference::eval(&plan, a, b, &mut x).unwrap();
    elementwise::simd::eval(&plan, a, b, &mut y).unwrap();
    if x == y {
        Ok(())
    } else {
        Err(format!(
            "{shape:?} add={add} scales {s:?} zero points {z:?}"
        ))
    }
}

/// Every pair of int8 inputs (65 536 values, one run) through add and mul at the extreme zero
/// points and at scale ratios from 1/1000 to 1000, so each `MBQM` of the lane pipeline meets
/// its whole input range and the clamp both ends.
#[test]
fn add_mul_every_input_pair_equals_reference() {
    let a: Vec<i8> = (0..65_536).map(|i| (i >> 8) as u8 as i8).collect();
    let b: Vec<i8> = (0..65_536).map(|i| i as u8 as i8).collect();
    let shape = Shape4::new(1, 256, 256, 1);
    let scales = [
        [0.02, 0.02, 0.04],
        [0.001, 1.0, 0.5],
        [1.0, 0.001, 0.003],
        [0.5, 0.25, 1e-3],
    ];
    for add in [true, false] {
        for s in scales {
            for z in [
                [-128, -128, -128],
                [127, 127, 127],
                [-128, 127, 0],
                [0, 0, 127],
            ] {
                for act in [(-128, 127), (-20, 35)] {
                    check_binary(shape, add, s, z, act, &a, &b).unwrap();
                }
            }
        }
    }
}

simd_matches_reference!(
    pool_simd_equals_reference,
    160,
    (
        any::<bool>(),
        1usize..=3,
        1usize..=7,
        1usize..=7,
        1usize..=3,
        1usize..=3,
        [0usize..=3, 0usize..=3, 0usize..=3, 0usize..=3],
        1usize..=9,
        1usize..=9,
        1usize..=67,
        -128i32..=0,
        0i32..=127
    )
        .prop_flat_map(|(max, n, fh, fw, sh, sw, p, h, w, c, lo, hi)| {
            let p = Padding {
                top: p[0] % fh,
                bottom: p[1] % fh,
                left: p[2] % fw,
                right: p[3] % fw,
            };
            let (h, w) = (h.max(fh), w.max(fw));
            let params = PoolParams {
                kind: if max {
                    PoolKind::Max
                } else {
                    PoolKind::Average
                },
                filter_h: fh,
                filter_w: fw,
                stride_h: sh,
                stride_w: sw,
                padding: p,
            };
            (
                Just((params, Shape4::new(n, h, w, c), lo, hi)),
                bytes(n * h * w * c),
            )
        }),
    |((params, is, lo, hi), x)| {
        let plan = PoolPlan::new(params, is, lo, hi).unwrap();
        let n = plan.output.n * plan.output.h * plan.output.w * plan.output.c;
        let (mut a, mut b) = (vec![0i8; n], vec![1i8; n]);
        pool::reference::eval(&plan, &x, &mut a).unwrap();
        pool::simd::eval(&plan, &x, &mut b).unwrap();
        prop_assert_eq!(a, b);
        Ok(())
    }
);

simd_matches_reference!(
    resize_simd_equals_reference,
    160,
    (
        any::<bool>(),
        0u8..3,
        1usize..=3,
        1usize..=9,
        1usize..=9,
        1usize..=17,
        1usize..=17,
        1usize..=67
    )
        .prop_flat_map(|(bil, mode, n, h, w, oh, ow, c)| (
            Just((bil, mode, Shape4::new(n, h, w, c), oh, ow)),
            bytes(n * h * w * c)
        )),
    |((bil, mode, is, oh, ow), x)| {
        let m = if bil {
            ResizeMethod::Bilinear
        } else {
            ResizeMethod::Nearest
        };
        let plan = ResizePlan::new(is, oh, ow, m, mode == 1, mode == 2).unwrap();
        let n = plan.output.n * oh * ow * is.c;
        let (mut a, mut b) = (vec![0i8; n], vec![1i8; n]);
        resize::reference::eval(&plan, &x, &mut a).unwrap();
        resize::simd::eval(&plan, &x, &mut b).unwrap();
        prop_assert_eq!(a, b);
        Ok(())
    }
);

simd_matches_reference!(
    grid_sample_simd_equals_reference,
    128,
    (
        any::<bool>(),
        any::<bool>(),
        1usize..=2,
        1usize..=8,
        1usize..=8,
        1usize..=6,
        1usize..=6,
        1usize..=67,
        any::<i8>(),
        any::<i8>(),
        0.01f32..1.0,
        0.01f32..1.0
    )
        .prop_flat_map(|(bil, ac, n, h, w, oh, ow, c, zi, zo, si, so)| {
            // Grid values beyond [-1, 1] so every side of the input is left.
            (
                Just((bil, ac, Shape4::new(n, h, w, c), oh, ow, zi, zo, si, so)),
                bytes(n * h * w * c),
                prop::collection::vec(-1.6f32..1.6, oh * ow * 2),
            )
        }),
    |((bil, ac, is, oh, ow, zi, zo, si, so), x, grid)| {
        let mut table = vec![GridTap::default(); GridSamplePlan::table_len(oh, ow)];
        let mode = if bil {
            SampleMode::Bilinear
        } else {
            SampleMode::Nearest
        };
        let plan = GridSamplePlan::new(
            is,
            QuantParams::new(si, zi as i32).unwrap(),
            QuantParams::new(so, zo as i32).unwrap(),
            &grid,
            oh,
            ow,
            mode,
            ac,
            &mut table,
        )
        .unwrap();
        let n = is.n * oh * ow * is.c;
        let (mut a, mut b) = (vec![0i8; n], vec![1i8; n]);
        grid_sample::reference::eval(&plan, &x, &mut a).unwrap();
        grid_sample::simd::eval(&plan, &x, &mut b).unwrap();
        prop_assert_eq!(a, b);
        Ok(())
    }
);

simd_matches_reference!(
    concat_simd_equals_reference,
    128,
    (
        0u8..4,
        1usize..=5,
        [1usize..=3, 1usize..=4, 1usize..=4, 1usize..=19]
    )
        .prop_flat_map(|(ax, k, base)| {
            let shapes =
                prop::collection::vec((1usize..=5, 0.01f32..1.0, any::<i8>(), any::<bool>()), k);
            (Just((ax, base)), shapes)
        })
        .prop_flat_map(|((ax, base), parts)| {
            let axis = [Axis::N, Axis::H, Axis::W, Axis::C][ax as usize];
            let ins: Vec<(Shape4, QuantParams)> = parts
                .iter()
                .map(|&(len, s, z, same)| {
                    let mut d = base;
                    d[ax as usize] = len;
                    let q = if same {
                        QuantParams {
                            scale: 0.5,
                            zero_point: 3,
                        }
                    } else {
                        QuantParams {
                            scale: s,
                            zero_point: z as i32,
                        }
                    };
                    (Shape4::new(d[0], d[1], d[2], d[3]), q)
                })
                .collect();
            let data = ins
                .iter()
                .map(|(s, _)| bytes(s.n * s.h * s.w * s.c))
                .collect::<Vec<_>>();
            (Just((axis, ins)), data)
        }),
    |((axis, ins), data)| {
        let plan = ConcatPlan::new(
            axis,
            &ins,
            QuantParams {
                scale: 0.5,
                zero_point: 3,
            },
        )
        .unwrap();
        let n = plan.output.n * plan.output.h * plan.output.w * plan.output.c;
        let refs: Vec<&[i8]> = data.iter().map(|v| v.as_slice()).collect();
        let (mut a, mut b) = (vec![0i8; n], vec![1i8; n]);
        concat::reference::eval(&plan, &refs, &mut a).unwrap();
        concat::simd::eval(&plan, &refs, &mut b).unwrap();
        prop_assert_eq!(a, b);
        Ok(())
    }
);

simd_matches_reference!(
    lut_simd_equals_reference,
    64,
    (
        0u8..6,
        0.005f32..0.5,
        any::<i8>(),
        0.005f32..0.5,
        any::<i8>(),
        bytes(300)
    ),
    |(f, si, zi, so, zo, x)| {
        let f = [
            LutFunction::Sigmoid,
            LutFunction::Tanh,
            LutFunction::Gelu,
            LutFunction::Silu,
            LutFunction::HardSwish,
            LutFunction::GeluTanh,
        ][f as usize];
        let plan = LutPlan::new(
            f,
            QuantParams::new(si, zi as i32).unwrap(),
            QuantParams::new(so, zo as i32).unwrap(),
        )
        .unwrap();
        let (mut a, mut b) = (vec![0i8; x.len()], vec![1i8; x.len()]);
        lut::reference::eval(&plan, &x, &mut a).unwrap();
        lut::simd::eval(&plan, &x, &mut b).unwrap();
        prop_assert_eq!(a, b);
        Ok(())
    }
);

/// Deterministic pseudo-random bytes (xorshift), for the fixed-shape edge cases below.
fn noise(n: usize, seed: u64) -> Vec<i8> {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 24) as i8
        })
        .collect()
}

/// One conv case of the edge tests below: seeded noise input and weights, a bias and a
/// per-channel requantization that leave most outputs unclamped, the reference against the
/// fast path at each of `scratch` (garbage-filled scratch sizes, from the plan).
fn check_conv_case(
    params: conv::Conv2dParams,
    input: Shape4,
    filter: Shape4,
    zp: i32,
    scratch: impl Fn(&conv::Conv2dPlan<'_>) -> Vec<usize>,
    what: &str,
) {
    let cout = filter.n as i32;
    let epilogue = ConvEpilogue {
        bias: (0..cout).map(|c| c * 997 - 20_000).collect(),
        mult: (0..cout).map(|c| (1 << 30) + c * 12_345).collect(),
        shift: (0..cout).map(|c| -8 - c % 5).collect(),
        output_zero_point: -5,
    };
    check_conv_epilogue(params, input, filter, zp, &epilogue, scratch, what);
}

/// Bias and requantization of a [`check_conv_epilogue`] case.
struct ConvEpilogue {
    bias: Vec<i32>,
    mult: Vec<i32>,
    shift: Vec<i32>,
    output_zero_point: i32,
}

/// [`check_conv_case`] with the given bias and requantization.
fn check_conv_epilogue(
    params: conv::Conv2dParams,
    input: Shape4,
    filter: Shape4,
    zp: i32,
    ep: &ConvEpilogue,
    scratch: impl Fn(&conv::Conv2dPlan<'_>) -> Vec<usize>,
    what: &str,
) {
    let cout = filter.n;
    let seed = (input.w * 1000 + input.c * 10 + cout) as u64 * 256 + (zp + 128) as u64;
    let x = noise(input.n * input.h * input.w * input.c, seed);
    let wts = noise(filter.n * filter.h * filter.w * filter.c, seed + 1);
    let bias = &ep.bias;
    let rq = Requant {
        multipliers: &ep.mult,
        shifts: &ep.shift,
        output_zero_point: ep.output_zero_point,
        act_min: -128,
        act_max: 127,
    };
    let plan = conv::Conv2dPlan::new(params, input, zp, filter, &wts, Some(bias), rq).unwrap();
    let o = plan.output;
    let n = o.n * o.h * o.w * o.c;
    let mut a = vec![0i8; n];
    conv::reference::eval(&plan, &x, &mut a).unwrap();
    for bytes in scratch(&plan) {
        // Garbage in the scratch: no path may depend on its contents.
        let (mut b, mut sc) = (vec![1i8; n], vec![0x5Au8; bytes]);
        conv::simd::eval(&plan, &x, &mut b, &mut sc).unwrap();
        assert_eq!(a, b, "{what}, zp {zp}, scratch {bytes}");
    }
    // The outputs are not all clamped: the case exercises the arithmetic.
    assert!(a.iter().any(|&v| v != -128 && v != 127), "{what}");
}

/// The shapes the random cases rarely reach, on whatever fast path the build has (the portable
/// `wide` path, or the AVX-512 VNNI tile under `-C target-cpu=native`): output rows of 4k, 4k + 1,
/// 4k + 2 and 4k + 3 pixels (quads plus the pair / single remainder), rows of k = 64·m and
/// 64·m + r bytes (masked tails), channel counts that are not a multiple of four, two groups,
/// padding on every side, and the extreme input zero points (−128 makes `x − zp` reach 255;
/// 127 makes the padded taps' `zp + 128` reach 255).
#[test]
fn conv_fast_path_edges_equal_reference() {
    let mut cases = 0;
    for (w, cin, cout, groups, k) in [
        (9, 64, 70, 1, 1),
        (10, 48, 33, 1, 3),
        (11, 7, 5, 1, 3),
        (12, 96, 16, 2, 3),
        (5, 130, 9, 1, 1),
        (4, 1, 3, 1, 5),
        // The AVX-512 broadcast tile (one group, packed weights within 128 KiB; the rows above
        // give it partial last blocks of 6, 1 and 5 channels): k a multiple of 4 and not, one
        // and several passes of four blocks, and packed weights at the 128 KiB limit (k = 504,
        // 256 channels: 129 024 bytes) and just past it (k = 513: the four-channel tile).
        (9, 40, 32, 1, 3),
        (6, 13, 48, 1, 3),
        (5, 56, 256, 1, 3),
        (5, 57, 256, 1, 3),
    ] {
        for zp in [-128, -1, 0, 127] {
            let params = conv::Conv2dParams {
                padding: Padding {
                    top: k / 2,
                    bottom: k / 2,
                    left: k / 2,
                    right: k / 2,
                },
                groups,
                ..conv::Conv2dParams::default()
            };
            check_conv_case(
                params,
                Shape4::new(2, 3, w, cin),
                Shape4::new(cout, k, k, cin / groups),
                zp,
                |plan| vec![plan.scratch_bytes],
                &format!("w {w}, cin {cin}, cout {cout}, groups {groups}, k {k}"),
            );
            cases += 1;
        }
    }
    assert_eq!(cases, 40);
}

/// The epilogue at the edges of what a plan accepts, on every tile (the AVX-512 broadcast tile
/// with full and partial 16-channel blocks, from patches and from row windows, and the
/// four-channel tile of a grouped conv): per-channel multipliers 0, 1, 2^30, i32::MAX and
/// between, shifts from −31 (right shifts of 31, the mask wrapping to i32::MAX) through 0 to
/// +30 (left shifts that wrap), biases near both ends of i32 (the bias add wraps), and output
/// zero points −128 and 127. The sixteen-lane epilogue reads per-channel shift parts and the
/// odd lanes' multipliers from tables (`avx512_util::requantize_prepared`); a table entry off
/// by one channel shows here.
#[test]
fn conv_epilogue_extremes_equal_reference() {
    const MULTS: [i32; 8] = [
        0,
        1,
        1 << 30,
        i32::MAX,
        1_518_500_250,
        1 << 29,
        77,
        i32::MAX - 1,
    ];
    const SHIFTS: [i32; 11] = [-31, -30, -17, -9, -1, 0, 1, 7, 13, 30, -5];
    let mut cases = 0;
    // (cin, cout, groups, kernel, window scratch)
    for (cin, cout, groups, k, windows) in [
        (24, 40, 1, 3, false),
        (24, 40, 1, 3, true),
        (16, 27, 1, 1, false),
        (12, 22, 2, 3, false),
    ] {
        for out_zp in [-128, 127] {
            let c = cout as i32;
            let ep = ConvEpilogue {
                bias: (0..c)
                    .map(|c| match c % 4 {
                        0 => i32::MAX - c * 1_000,
                        1 => i32::MIN + c * 1_000,
                        _ => (c - 20) * 5_003,
                    })
                    .collect(),
                mult: (0..cout).map(|c| MULTS[c % MULTS.len()]).collect(),
                shift: (0..cout).map(|c| SHIFTS[c % SHIFTS.len()]).collect(),
                output_zero_point: out_zp,
            };
            let params = conv::Conv2dParams {
                padding: Padding {
                    top: k / 2,
                    bottom: k / 2,
                    left: k / 2,
                    right: k / 2,
                },
                groups,
                ..conv::Conv2dParams::default()
            };
            let sizes = |plan: &conv::Conv2dPlan<'_>| {
                let extra = if windows { plan.window_bytes } else { 0 };
                vec![plan.scratch_bytes + extra]
            };
            check_conv_epilogue(
                params,
                Shape4::new(1, 4, 13, cin),
                Shape4::new(cout, k, k, cin / groups),
                -3,
                &ep,
                sizes,
                &format!("cin {cin}, cout {cout}, groups {groups}, k {k}, out zp {out_zp}"),
            );
            cases += 1;
        }
    }
    assert_eq!(cases, 8);
}

/// The AVX-512 broadcast tile reading patches in place from row windows (one group, no
/// horizontal dilation, not 1×1): rows of several 32-pixel window segments with a partial last
/// one and a pixel tail, stride 2, vertical dilation, a single kernel row of 9 bytes (no whole
/// dwords), several rows of 9 and 15 bytes (padded to whole dwords in the packed weights), 5×5,
/// and padding so wide that whole segments lie outside the input, at the extreme zero points;
/// with the windows' optional scratch and at the plan's minimum. Every build runs it (the
/// windows are AVX-512 only; elsewhere the same cases test the gather).
#[test]
fn conv_row_windows_equal_reference() {
    let mut cases = 0;
    // (w, cin, cout, kh, kw, stride, dilation_h, [top, bottom, left, right])
    for (w, cin, cout, kh, kw, stride, dil, pad) in [
        (77, 8, 20, 3, 3, 1, 1, [1, 1, 1, 1]),
        (70, 24, 24, 3, 3, 2, 1, [1, 1, 1, 1]),
        (40, 3, 16, 1, 3, 1, 1, [0, 0, 1, 1]),
        (9, 4, 17, 3, 3, 1, 2, [2, 2, 0, 0]),
        (3, 4, 16, 3, 3, 1, 1, [1, 1, 1, 70]),
        (50, 12, 33, 5, 5, 1, 1, [2, 2, 2, 2]),
        (36, 4, 8, 3, 4, 1, 1, [1, 1, 40, 0]),
        // Kernel rows that are not whole dwords (padded in the packed weights): the shipped
        // model's first conv (3 channels, 3×3, stride 2) and 15-byte rows.
        (96, 3, 24, 3, 3, 2, 1, [1, 1, 1, 1]),
        (30, 5, 16, 3, 3, 1, 1, [1, 1, 1, 1]),
        // 1×1 with few output channels (`conv::WINDOW_1X1_MAX_COUT`): the shipped model's 48 → 6
        // head and 112 → 48, stride 2 over 3-byte rows, and a padded 1×1 at exactly 64.
        (100, 48, 6, 1, 1, 1, 1, [0, 0, 0, 0]),
        (37, 112, 48, 1, 1, 1, 1, [0, 0, 0, 0]),
        (33, 3, 16, 1, 1, 2, 1, [0, 0, 0, 0]),
        (20, 7, 64, 1, 1, 1, 1, [1, 1, 2, 1]),
    ] {
        for zp in [-128, 0, 127] {
            let params = conv::Conv2dParams {
                stride_h: stride,
                stride_w: stride,
                dilation_h: dil,
                padding: Padding {
                    top: pad[0],
                    bottom: pad[1],
                    left: pad[2],
                    right: pad[3],
                },
                ..conv::Conv2dParams::default()
            };
            // The windows take scratch past the plan's minimum (which still runs: the gather).
            let sizes = |plan: &conv::Conv2dPlan<'_>| {
                assert!(plan.window_bytes > 0);
                vec![plan.scratch_bytes + plan.window_bytes, plan.scratch_bytes]
            };
            check_conv_case(
                params,
                Shape4::new(2, 7, w, cin),
                Shape4::new(cout, kh, kw, cin),
                zp,
                sizes,
                &format!("w {w}, cin {cin}, cout {cout}, {kh}x{kw}, s {stride}"),
            );
            cases += 1;
        }
    }
    assert_eq!(cases, 39);
}

/// The fully connected entry (`fully_connected::eval`), which VNNI builds route through the 1×1
/// convolution tile for four rows or more: every row count around the pixel quad and the
/// shipped model's 625 tokens, depths and unit counts off and on the 16-lane blocks, extreme
/// zero points, per-channel and per-tensor requantization; at the route's scratch and at the
/// stated minimum.
#[test]
fn fully_connected_entry_equals_reference() {
    let mut cases = 0;
    for (rows, depth, units) in [
        (1, 7, 3),
        (3, 64, 16),
        (4, 64, 16),
        (5, 33, 48),
        (9, 128, 64),
        (13, 100, 49),
        (625, 64, 64),
        (625, 64, 128),
        (7, 300, 1030),
    ] {
        for (zp, per_channel) in [(-128, true), (0, false), (127, true)] {
            let seed = (rows * 10_000 + depth * 10 + units) as u64 * 256 + (zp + 128) as u64;
            let x = noise(rows * depth, seed);
            let w = noise(units * depth, seed + 1);
            let bias: Vec<i32> = (0..units as i32).map(|c| c * 311 - 9_000).collect();
            let n = if per_channel { units } else { 1 };
            let mult: Vec<i32> = (0..n as i32).map(|c| (1 << 30) + c * 7_919).collect();
            let shift: Vec<i32> = (0..n as i32).map(|c| -7 - c % 4).collect();
            let rq = Requant {
                multipliers: &mult,
                shifts: &shift,
                output_zero_point: 3,
                act_min: -128,
                act_max: 127,
            };
            let plan = fully_connected::MatMulPlan::fully_connected(
                rows,
                depth,
                units,
                zp,
                &w,
                0,
                Some(&bias),
                rq,
            )
            .unwrap();
            let (mut a, mut b) = (vec![0i8; rows * units], vec![1i8; rows * units]);
            let mut scratch = vec![0u8; plan.fast_scratch_bytes()];
            fully_connected::reference::eval_matmul(&plan, &x, &w, &mut a).unwrap();
            fully_connected::eval(&plan, &x, &mut b, &mut scratch).unwrap();
            assert_eq!(a, b, "rows {rows}, depth {depth}, units {units}, zp {zp}");
            // The stated minimum (the `wide` matmul): the same bytes.
            b.fill(1);
            let min = &mut scratch[..plan.scratch_bytes];
            fully_connected::eval(&plan, &x, &mut b, min).unwrap();
            assert_eq!(
                a, b,
                "minimum scratch: rows {rows}, depth {depth}, units {units}"
            );
            assert!(a.iter().any(|&v| v != -128 && v != 127));
            cases += 1;
        }
    }
    assert_eq!(cases, 27);
}

/// Transposed convs with stride = kernel and no padding (the X-FF up-projection), which VNNI
/// builds run as one 1×1 conv per kernel phase when the scratch holds the conv's: square and
/// non-square phases, the shipped model's 4×4 64→48, two batches, runs of input pixels longer
/// than one 32 KiB output buffer, extreme zero points, with and without bias; at a roomy scratch
/// and at the plan's own.
#[test]
fn transpose_conv_phases_equal_reference() {
    let mut cases = 0;
    for (n, h, w, k, cin, cout) in [
        (1, 5, 5, (4, 4), 64, 48),
        (2, 3, 7, (2, 3), 9, 17),
        (1, 1, 1, (1, 1), 3, 1),
        (1, 30, 30, (2, 2), 16, 40),
    ] {
        for (zp, with_bias) in [(-128, true), (127, false), (0, true)] {
            let params = transpose_conv::TransposeConvParams {
                stride_h: k.0,
                stride_w: k.1,
                dilation_h: 1,
                dilation_w: 1,
                padding: Padding::default(),
                output_padding_h: 0,
                output_padding_w: 0,
            };
            let is = Shape4::new(n, h, w, cin);
            let fs = Shape4::new(cout, k.0, k.1, cin);
            let seed = (h * 1000 + w * 10 + cin) as u64 * 512 + (zp + 128) as u64;
            let x = noise(n * h * w * cin, seed);
            let wt = noise(cout * k.0 * k.1 * cin, seed + 1);
            let bias: Vec<i32> = (0..cout as i32).map(|c| c * 523 - 7_000).collect();
            let mult: Vec<i32> = (0..cout as i32).map(|c| (1 << 30) + c * 4_099).collect();
            let shift: Vec<i32> = (0..cout as i32).map(|c| -7 - c % 3).collect();
            let rq = Requant {
                multipliers: &mult,
                shifts: &shift,
                output_zero_point: -2,
                act_min: -128,
                act_max: 127,
            };
            let b = with_bias.then_some(bias.as_slice());
            let plan =
                transpose_conv::TransposeConvPlan::new(params, is, zp, fs, &wt, b, rq).unwrap();
            let o = plan.output;
            assert_eq!((o.h, o.w), (h * k.0, w * k.1));
            let len = o.n * o.h * o.w * o.c;
            let (mut a, mut got) = (vec![0i8; len], vec![1i8; len]);
            transpose_conv::reference::eval(&plan, &x, &mut a).unwrap();
            // 1 MiB more, as the interpreter's shared scratch: the phases' 1×1 convs then read
            // row windows (at most 64 outputs); 4 KiB more: the phases without windows.
            for scratch_len in [
                plan.scratch_bytes + (1 << 20),
                plan.scratch_bytes + 4096,
                plan.scratch_bytes,
            ] {
                got.fill(1);
                let mut scratch = vec![0u8; scratch_len];
                transpose_conv::simd::eval(&plan, &x, &mut got, &mut scratch).unwrap();
                assert_eq!(
                    a, got,
                    "{h}×{w}, k {k:?}, {cin}→{cout}, zp {zp}, {scratch_len} B"
                );
            }
            assert!(a.iter().any(|&v| v != -128 && v != 127));
            cases += 1;
        }
    }
    assert_eq!(cases, 12);
}

/// Bilinear resize at the fast path's strip edges: a pixel's channels past one 1024-value
/// segment (1030, 2100: several channel blocks per pixel), rows wider than one strip (c = 1, 3,
/// 6 over 600 columns), downscales (rows used once) and upscales (rows reused), every mode, and
/// inputs of only −128, −1, 0, 1, 127 (exact halves of the rounding occur).
#[test]
fn resize_strips_equal_reference() {
    let cases: &[(usize, usize, usize, usize, usize)] = &[
        // (h, w, c, out_h, out_w)
        (2, 3, 1030, 3, 5),
        (3, 2, 2100, 2, 3),
        (3, 150, 1, 7, 600),
        (4, 300, 3, 9, 600),
        (5, 90, 6, 11, 600),
        (9, 600, 6, 4, 171),
        (50, 50, 64, 100, 100),
    ];
    let edges = [-128i8, -1, 0, 1, 127];
    for (k, &(h, w, c, oh, ow)) in cases.iter().enumerate() {
        let is = Shape4::new(1, h, w, c);
        let random = noise(h * w * c, k as u64);
        let extremes: Vec<i8> = random
            .iter()
            .map(|&v| edges[v as u8 as usize % 5])
            .collect();
        for mode in 0..3 {
            let plan =
                ResizePlan::new(is, oh, ow, ResizeMethod::Bilinear, mode == 1, mode == 2).unwrap();
            for x in [&random, &extremes] {
                let n = oh * ow * c;
                let (mut a, mut b) = (vec![0i8; n], vec![1i8; n]);
                resize::reference::eval(&plan, x, &mut a).unwrap();
                resize::simd::eval(&plan, x, &mut b).unwrap();
                assert_eq!(a, b, "case {k} mode {mode}");
            }
        }
    }
}

/// A hostile upscale whose scale rounds to 1/1024: 64 → 131071 columns. Unpinned, the fraction
/// at the clamped right edge is 66558 and one product 8.7·10⁹, past i32 (a debug build panics);
/// with the corners pinned (resize module docs) the edge columns are exactly the last input
/// column, TFLite's i64 value.
#[test]
fn resize_hostile_scale_stays_exact() {
    let (w, ow) = (64, 131_071);
    let is = Shape4::new(1, 2, w, 1);
    let x: Vec<i8> = (0..2 * w)
        .map(|i| if i % w == w - 1 { -128 } else { 127 })
        .collect();
    for mode in [0, 2] {
        let plan = ResizePlan::new(is, 2, ow, ResizeMethod::Bilinear, false, mode == 2).unwrap();
        let (mut a, mut b) = (vec![0i8; 2 * ow], vec![1i8; 2 * ow]);
        resize::reference::eval(&plan, &x, &mut a).unwrap();
        resize::simd::eval(&plan, &x, &mut b).unwrap();
        assert_eq!(a, b, "mode {mode}");
        // From source position 63 · 1024 on (column x at x − 512 with half-pixel centres, the
        // scale being 1) every column reads only the last input column.
        let first_clamped = 63 * 1024 + if mode == 2 { 512 } else { 0 };
        for row in a.chunks(ow) {
            assert!(
                row[first_clamped..].iter().all(|&v| v == -128),
                "mode {mode}"
            );
            assert_eq!(row[0], 127);
        }
    }
}

/// Concat along channels of requantized inputs whose runs straddle the 64- and 16-byte look-up
/// widths (1, 15–17, 48, 63–65, 80, 130 bytes per pixel), next to a copied input, over every
/// byte value, and along the batch axis (one long run per input).
#[test]
fn concat_table_runs_equal_reference() {
    let q = |scale: f32, zero_point: i32| QuantParams { scale, zero_point };
    let out_q = q(0.5, 3);
    let widths = [1usize, 15, 16, 17, 48, 63, 64, 65, 80, 130];
    for (k, &w) in widths.iter().enumerate() {
        let pixels = 37;
        for axis in [Axis::C, Axis::N] {
            let shape = |c: usize| match axis {
                Axis::C => Shape4::new(1, 1, pixels, c),
                _ => Shape4::new(1, 1, pixels, w),
            };
            let ins = [
                (shape(w), q(0.37, -128)),
                (shape(w), out_q),
                (shape(w + 3), q(1.9, 127)),
            ];
            let data: Vec<Vec<i8>> = ins
                .iter()
                .enumerate()
                .map(|(i, (s, _))| {
                    let n = s.n * s.h * s.w * s.c;
                    (0..n).map(|j| (j * 7 + i * 13 + k) as u8 as i8).collect()
                })
                .collect();
            let plan = ConcatPlan::new(axis, &ins, out_q).unwrap();
            let refs: Vec<&[i8]> = data.iter().map(|d| d.as_slice()).collect();
            let n = plan.output.n * plan.output.h * plan.output.w * plan.output.c;
            let (mut a, mut b) = (vec![0i8; n], vec![1i8; n]);
            concat::reference::eval(&plan, &refs, &mut a).unwrap();
            concat::simd::eval(&plan, &refs, &mut b).unwrap();
            assert_eq!(a, b, "width {w} axis {axis:?}");
        }
    }
}
