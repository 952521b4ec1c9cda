//! Plans reject bad input with a precise variant; eval rejects wrong buffers without touching
//! the output; nothing panics.

use xalign_core::kernels::conv::{self, Conv2dParams, Conv2dPlan};
use xalign_core::kernels::elementwise::{AddParams, BinaryOp, BinaryPlan};
use xalign_core::kernels::fully_connected::{MatMulPlan, MatMulShape};
use xalign_core::kernels::grid_sample::{GridSamplePlan, GridTap, SampleMode};
use xalign_core::kernels::pool::{PoolKind, PoolParams, PoolPlan};
use xalign_core::kernels::resize::{ResizeMethod, ResizePlan};
use xalign_core::kernels::MAX_ACCUMULATION_DEPTH;
use xalign_core::tensor::{QuantParams, Requant};
use xalign_core::{Error, Padding, Shape4};

const M: [i32; 1] = [1 << 30];
const S: [i32; 1] = [-3];

fn rq() -> Requant<'static> {
    Requant {
        multipliers: &M,
        shifts: &S,
        output_zero_point: 0,
        act_min: -128,
        act_max: 127,
    }
}

fn plan_3x3<'a>(w: &'a [i8]) -> Result<Conv2dPlan<'a>, Error> {
    Conv2dPlan::new(
        Conv2dParams::default(),
        Shape4::new(1, 5, 5, 4),
        0,
        Shape4::new(2, 3, 3, 4),
        w,
        None,
        rq(),
    )
}

#[test]
fn conv_plan_rejections() {
    let w = vec![1i8; 2 * 9 * 4];
    assert!(plan_3x3(&w).is_ok());
    assert_eq!(
        plan_3x3(&w[1..]).unwrap_err(),
        Error::BufferLength {
            expected: 72,
            actual: 71
        }
    );
    let bad_in = Conv2dPlan::new(
        Conv2dParams::default(),
        Shape4::new(1, 5, 5, 3),
        0,
        Shape4::new(2, 3, 3, 4),
        &w,
        None,
        rq(),
    );
    assert_eq!(bad_in.unwrap_err(), Error::ShapeMismatch);
    let zero = Conv2dPlan::new(
        Conv2dParams::default(),
        Shape4::new(1, 0, 5, 4),
        0,
        Shape4::new(2, 3, 3, 4),
        &w,
        None,
        rq(),
    );
    assert_eq!(zero.unwrap_err(), Error::ZeroDimension);
    let p = Conv2dParams {
        stride_h: 0,
        ..Conv2dParams::default()
    };
    assert_eq!(
        Conv2dPlan::new(
            p,
            Shape4::new(1, 5, 5, 4),
            0,
            Shape4::new(2, 3, 3, 4),
            &w,
            None,
            rq()
        )
        .unwrap_err(),
        Error::InvalidStride
    );
    let p = Conv2dParams {
        groups: 3,
        ..Conv2dParams::default()
    };
    assert_eq!(
        Conv2dPlan::new(
            p,
            Shape4::new(1, 5, 5, 4),
            0,
            Shape4::new(2, 3, 3, 4),
            &w,
            None,
            rq()
        )
        .unwrap_err(),
        Error::InvalidGroups
    );
    // Kernel larger than the padded input.
    let small = Conv2dPlan::new(
        Conv2dParams::default(),
        Shape4::new(1, 2, 5, 4),
        0,
        Shape4::new(2, 3, 3, 4),
        &w,
        None,
        rq(),
    );
    assert_eq!(small.unwrap_err(), Error::InvalidPadding);
    let huge_pad = Conv2dParams {
        padding: Padding {
            top: usize::MAX / 2,
            ..Padding::default()
        },
        ..Conv2dParams::default()
    };
    assert!(Conv2dPlan::new(
        huge_pad,
        Shape4::new(1, 5, 5, 4),
        0,
        Shape4::new(2, 3, 3, 4),
        &w,
        None,
        rq()
    )
    .is_err());
    assert_eq!(
        Conv2dPlan::new(
            Conv2dParams::default(),
            Shape4::new(1, 5, 5, 4),
            128,
            Shape4::new(2, 3, 3, 4),
            &w,
            None,
            rq()
        )
        .unwrap_err(),
        Error::InvalidZeroPoint
    );
    let two = [1 << 30, 1 << 30, 1 << 30];
    let bad_rq = Requant {
        multipliers: &two,
        shifts: &two,
        ..rq()
    };
    assert_eq!(
        Conv2dPlan::new(
            Conv2dParams::default(),
            Shape4::new(1, 5, 5, 4),
            0,
            Shape4::new(2, 3, 3, 4),
            &w,
            None,
            bad_rq
        )
        .unwrap_err(),
        Error::QuantArrayLength {
            expected: 2,
            actual: 3
        }
    );
    let bad_shift = Requant {
        shifts: &[31],
        ..rq()
    };
    assert_eq!(
        Conv2dPlan::new(
            Conv2dParams::default(),
            Shape4::new(1, 5, 5, 4),
            0,
            Shape4::new(2, 3, 3, 4),
            &w,
            None,
            bad_shift
        )
        .unwrap_err(),
        Error::InvalidMultiplier
    );
    let bad_clamp = Requant {
        act_min: 5,
        act_max: 4,
        ..rq()
    };
    assert_eq!(
        Conv2dPlan::new(
            Conv2dParams::default(),
            Shape4::new(1, 5, 5, 4),
            0,
            Shape4::new(2, 3, 3, 4),
            &w,
            None,
            bad_clamp
        )
        .unwrap_err(),
        Error::InvalidActivationRange
    );
    let b = [0i32; 3];
    assert_eq!(
        Conv2dPlan::new(
            Conv2dParams::default(),
            Shape4::new(1, 5, 5, 4),
            0,
            Shape4::new(2, 3, 3, 4),
            &w,
            Some(&b),
            rq()
        )
        .unwrap_err(),
        Error::BufferLength {
            expected: 2,
            actual: 3
        }
    );
}

#[test]
fn conv_depth_bound_is_enforced_at_the_edge() {
    let c = MAX_ACCUMULATION_DEPTH; // 1×1 kernel over exactly the limit: accepted
    let w = vec![0i8; c + 1];
    let ok = Conv2dPlan::new(
        Conv2dParams::default(),
        Shape4::new(1, 1, 1, c),
        0,
        Shape4::new(1, 1, 1, c),
        &w[..c],
        None,
        rq(),
    );
    assert!(ok.is_ok());
    let deep = Conv2dPlan::new(
        Conv2dParams::default(),
        Shape4::new(1, 1, 1, c + 1),
        0,
        Shape4::new(1, 1, 1, c + 1),
        &w,
        None,
        rq(),
    );
    assert_eq!(deep.unwrap_err(), Error::AccumulationTooDeep);
}

#[test]
fn worst_case_accumulation_does_not_overflow() {
    // x = 127 with zp = -128 gives 255; w = -128: the largest product magnitude, at full depth.
    let c = MAX_ACCUMULATION_DEPTH;
    let x = vec![127i8; c];
    let w = vec![-128i8; c];
    let plan = Conv2dPlan::new(
        Conv2dParams::default(),
        Shape4::new(1, 1, 1, c),
        -128,
        Shape4::new(1, 1, 1, c),
        &w,
        None,
        rq(),
    )
    .unwrap();
    let mut out = [0i8; 1];
    conv::reference::eval(&plan, &x, &mut out).unwrap();
    assert_eq!(out[0], -128);
    let mut scratch = vec![0u8; plan.scratch_bytes];
    conv::simd::eval(&plan, &x, &mut out, &mut scratch).unwrap();
    assert_eq!(out[0], -128);
}

#[test]
fn eval_rejects_wrong_buffers_and_keeps_output() {
    let w = vec![1i8; 2 * 9 * 4];
    let plan = plan_3x3(&w).unwrap();
    let x = vec![1i8; 100];
    let mut out = vec![7i8; 18];
    let mut scratch = vec![0u8; plan.scratch_bytes];
    assert_eq!(
        conv::eval(&plan, &x[..99], &mut out, &mut scratch).unwrap_err(),
        Error::BufferLength {
            expected: 100,
            actual: 99
        }
    );
    assert_eq!(
        conv::eval(&plan, &x, &mut out[..17], &mut scratch).unwrap_err(),
        Error::BufferLength {
            expected: 18,
            actual: 17
        }
    );
    if !xalign_core::FORCE_SCALAR {
        let e =
            conv::eval(&plan, &x, &mut out, &mut scratch[..plan.scratch_bytes - 1]).unwrap_err();
        assert!(matches!(e, Error::ScratchTooSmall { .. }));
    }
    assert!(out.iter().all(|&v| v == 7));
    // Every scratch start alignment works.
    let mut big = vec![0u8; plan.scratch_bytes + 8];
    for off in 0..4 {
        conv::eval(&plan, &x, &mut out, &mut big[off..off + plan.scratch_bytes]).unwrap();
    }
}

#[test]
fn other_plan_rejections() {
    let add = AddParams::from_scales(0.1, 0, 0.2, 0, 0.3, 0).unwrap();
    assert_eq!(
        BinaryPlan::new(
            BinaryOp::Add(add),
            Shape4::new(1, 2, 3, 4),
            Shape4::new(1, 2, 3, 5),
            -128,
            127
        )
        .unwrap_err(),
        Error::IncompatibleBroadcast
    );
    assert_eq!(
        AddParams::from_scales(0.0, 0, 0.2, 0, 0.3, 0).unwrap_err(),
        Error::InvalidScale
    );
    assert_eq!(
        AddParams::from_scales(f32::NAN, 0, 0.2, 0, 0.3, 0).unwrap_err(),
        Error::InvalidScale
    );
    let pool = PoolParams {
        kind: PoolKind::Average,
        filter_h: 2,
        filter_w: 2,
        stride_h: 1,
        stride_w: 1,
        padding: Padding::same_all(2),
    };
    assert_eq!(
        PoolPlan::new(pool, Shape4::new(1, 4, 4, 1), -128, 127).unwrap_err(),
        Error::InvalidPadding
    );
    assert!(ResizePlan::new(
        Shape4::new(1, 4, 4, 1),
        8,
        8,
        ResizeMethod::Bilinear,
        true,
        true
    )
    .is_err());
    let shape = MatMulShape {
        batches: 1,
        rows: 1,
        depth: 40_000,
        units: 1,
    };
    assert_eq!(
        MatMulPlan::matmul(shape, 0, 3, None, rq()).unwrap_err(),
        Error::AccumulationTooDeep
    );
    assert!(MatMulPlan::matmul(shape, 0, 0, None, rq()).is_ok());
    let q = QuantParams::new(0.1, 0).unwrap();
    let mut table = vec![GridTap::default(); 3];
    let grid = [0.0f32; 8];
    assert_eq!(
        GridSamplePlan::new(
            Shape4::new(1, 2, 2, 1),
            q,
            q,
            &grid,
            2,
            2,
            SampleMode::Bilinear,
            false,
            &mut table
        )
        .unwrap_err(),
        Error::TableTooSmall {
            needed: 4,
            actual: 3
        }
    );
    let mut table = vec![GridTap::default(); 4];
    let nan = [0.0, f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    assert_eq!(
        GridSamplePlan::new(
            Shape4::new(1, 2, 2, 1),
            q,
            q,
            &nan,
            2,
            2,
            SampleMode::Bilinear,
            false,
            &mut table
        )
        .unwrap_err(),
        Error::NonFiniteCoordinate
    );
    assert!(QuantParams::new(0.1, -129).is_err());
}

#[test]
fn grid_sample_far_outside_reads_zero() {
    let q = QuantParams::new(0.1, -5).unwrap();
    let mut table = vec![GridTap::default(); 4];
    let grid = [1e30f32, 0.0, -1e30, 0.0, 0.0, 3.0, -1.0, -1.0];
    let plan = GridSamplePlan::new(
        Shape4::new(1, 2, 2, 1),
        q,
        q,
        &grid,
        2,
        2,
        SampleMode::Bilinear,
        true,
        &mut table,
    )
    .unwrap();
    let x = [10i8, 20, 30, 40];
    let mut out = [0i8; 4];
    xalign_core::kernels::grid_sample::eval(&plan, &x, &mut out).unwrap();
    // Outside reads real 0 (the zero point); (-1, -1) with align-corners is pixel (0, 0).
    assert_eq!(out, [-5, -5, -5, 10]);
}

#[test]
fn error_display_is_informative() {
    let e = Error::ScratchTooSmall {
        needed: 10,
        actual: 3,
    };
    assert_eq!(e.to_string(), "scratch buffer is 3 bytes, plan needs 10");
    assert_eq!(
        Error::InvalidGroups.to_string(),
        "groups must divide input and output channels"
    );
}

/// The plans of the deformable conv, softmax, attention, LayerNorm and L2 normalization take
/// any sizes a model file could hold — `usize::MAX` included — and answer with an error, never
/// an overflow panic.
#[test]
fn extreme_sizes_are_errors_in_the_newer_plans() {
    use xalign_core::kernels::attention::AttentionPlan;
    use xalign_core::kernels::deform::{DeformParams, DeformPlan};
    use xalign_core::kernels::l2_norm::L2NormPlan;
    use xalign_core::kernels::layer_norm::LayerNormPlan;
    use xalign_core::kernels::softmax::SoftmaxPlan;
    use xalign_core::tensor::QuantParams;
    let big = usize::MAX;
    let q = QuantParams::new(0.1, 0).unwrap();
    let (m, s) = ([1 << 30], [0]);
    let rq = Requant {
        multipliers: &m,
        shifts: &s,
        output_zero_point: 0,
        act_min: -128,
        act_max: 127,
    };
    for (t, h, d) in [
        (big, 1, 1),
        (1, big, 1),
        (2, big / 2 + 1, 2),
        (4096, big, 8),
        (1, 1, big),
    ] {
        assert!(
            AttentionPlan::new(t, h, d, q, q, q, 0.5, rq).is_err(),
            "{t} {h} {d}"
        );
    }
    for (r, d) in [(big, 1), (big, 4095), (2, big)] {
        assert!(SoftmaxPlan::new(r, d, 0.1, 1.0).is_err());
        assert!(SoftmaxPlan::new_scores(r, d, 0.1, 1.0).is_err());
    }
    assert!(L2NormPlan::new(big, big, big, 0).is_err());
    assert!(L2NormPlan::new(big, 2, 2, 0).is_err());
    let (g, b) = ([1i32; 4], [0i64; 4]);
    assert!(LayerNormPlan::new(big, 4, q, 0.0, &g, &b, 0, 0).is_err());
    let w = [0i8; 36];
    for input in [
        Shape4::new(big, 4, 4, 4),
        Shape4::new(1, big, big, 4),
        Shape4::new(1, 4, 4, big),
    ] {
        let r = DeformPlan::new(
            DeformParams::default(),
            input,
            0,
            Shape4::new(1, 3, 3, 4),
            &w,
            None,
            0.01,
            true,
            rq,
        );
        assert!(r.is_err(), "{input:?}");
    }
    let huge_filter = Shape4::new(big, 3, 3, 4);
    assert!(DeformPlan::new(
        DeformParams::default(),
        Shape4::new(1, 4, 4, 4),
        0,
        huge_filter,
        &w,
        None,
        0.01,
        true,
        rq
    )
    .is_err());
}
