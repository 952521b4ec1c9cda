//! Property tests: every kernel's `wide` path equals its reference bit for bit, over random
//! shapes (channels 1..=67 so SIMD tails appear, kernels 1..=7, strides and dilations 1..=3,
//! asymmetric paddings, batch 1..=3), zero points over the whole int8 range, random
//! per-channel multipliers with shifts from −31 to +8 and random clamps. Fixed seeds.
//!
//! One macro drives every op (as tract-linalg runs one test body over every implementation).

mod conv_cases;

use conv_cases::noise;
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

/// Dense 3×3 convs of stride 1 and dilation 1, the geometry AVX2 builds run with Winograd
/// F(2×2, 3×3) (`conv/winograd.rs`; [`conv_case`] draws the geometry about once in 12 000):
/// input channels 28..=80 (the path takes 32 and more), 100..=124 (around 114, where a larger
/// tile's exact recovery would end) and 200..=260 (either side of its limit of 256); outputs
/// 1..=48 channels, 1..=13 rows and columns, padding 0..=3 on each side, batches of 1 or 2.
fn winograd_case() -> impl Strategy<Value = ConvCase> {
    let cin = prop_oneof![3 => 28usize..=80, 1 => 100usize..=124, 1 => 200usize..=260];
    (
        cin,
        1usize..=48,
        1usize..=2,
        1usize..=13,
        1usize..=13,
        [0usize..=3, 0usize..=3, 0usize..=3, 0usize..=3],
    )
        .prop_flat_map(|(cin, cout, n, oh, ow, p)| {
            let pad = Padding {
                top: p[0],
                bottom: p[1],
                left: p[2],
                right: p[3],
            };
            // Output oh × ow where the padding allows it (at least one input row and column).
            let h = (oh + 2).saturating_sub(p[0] + p[1]).max(1);
            let w = (ow + 2).saturating_sub(p[2] + p[3]).max(1);
            let params = conv::Conv2dParams {
                padding: pad,
                ..conv::Conv2dParams::default()
            };
            (
                Just(params),
                Just(Shape4::new(n, h, w, cin)),
                Just(Shape4::new(cout, 3, 3, cin)),
                any::<i8>(),
                bytes(n * h * w * cin),
                bytes(cout * 9 * cin),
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
    winograd_conv_equals_reference,
    160,
    winograd_case(),
    |c: ConvCase| {
        for i16_out in [false, true] {
            let rq = Requant {
                multipliers: &c.rq.0,
                shifts: &c.rq.1,
                output_zero_point: if i16_out { 0 } else { c.rq.2 },
                act_min: if i16_out { -32768 } else { c.rq.3 },
                act_max: if i16_out { 32767 } else { c.rq.4 },
            };
            let (p, s, f, b) = (c.params, c.input, c.filter, Some(&c.bias[..]));
            if i16_out {
                let plan = conv::Conv2dPlan::new_i16(p, s, c.zp, f, &c.w, b, rq).unwrap();
                let o = plan.output;
                let n = o.n * o.h * o.w * o.c;
                let (mut a, mut r) = (vec![0i16; n], vec![1i16; n]);
                let mut scratch = vec![0u8; plan.scratch_bytes];
                conv::reference::eval_i16(&plan, &c.x, &mut a).unwrap();
                conv::eval_i16(&plan, &c.x, &mut r, &mut scratch).unwrap();
                prop_assert_eq!(a, r);
            } else {
                let plan = conv::Conv2dPlan::new(p, s, c.zp, f, &c.w, b, rq).unwrap();
                let o = plan.output;
                let n = o.n * o.h * o.w * o.c;
                let (mut a, mut r) = (vec![0i8; n], vec![1i8; n]);
                let mut scratch = vec![0u8; plan.scratch_bytes];
                conv::reference::eval(&plan, &c.x, &mut a).unwrap();
                conv::simd::eval(&plan, &c.x, &mut r, &mut scratch).unwrap();
                prop_assert_eq!(a, r);
            }
        }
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

/// The conv edge cases (`conv_cases`), on the build's tile.
#[test]
fn conv_fast_path_edges_equal_reference() {
    conv_cases::conv_fast_path_edges_equal_reference();
}

#[test]
fn depthwise_edges_equal_reference() {
    conv_cases::depthwise_edges_equal_reference();
}

#[test]
fn winograd_edges_equal_reference() {
    conv_cases::winograd_edges_equal_reference();
}

#[test]
fn conv_epilogue_extremes_equal_reference() {
    conv_cases::conv_epilogue_extremes_equal_reference();
}

#[test]
fn conv_row_windows_equal_reference() {
    conv_cases::conv_row_windows_equal_reference();
}

#[test]
fn fully_connected_entry_equals_reference() {
    conv_cases::fully_connected_entry_equals_reference();
}

#[test]
fn transpose_conv_phases_equal_reference() {
    conv_cases::transpose_conv_phases_equal_reference();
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

/// Concat along channels of requantized inputs whose runs straddle the 64-, 32- and 16-byte
/// look-up widths of the AVX-512 and AVX2 paths (1, 15–17, 31–33, 48, 63–65, 80, 130 bytes per
/// pixel), next to a copied input, over every byte value, and along the batch axis (one long
/// run per input).
#[test]
fn concat_table_runs_equal_reference() {
    let q = |scale: f32, zero_point: i32| QuantParams { scale, zero_point };
    let out_q = q(0.5, 3);
    let widths = [1usize, 15, 16, 17, 31, 32, 33, 48, 63, 64, 65, 80, 130];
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
