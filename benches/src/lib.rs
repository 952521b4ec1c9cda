//! Shared bench fixtures: the model's conv shapes and deterministic data for them.

use xalign_core::kernels::conv::{Conv2dParams, Conv2dPlan};
use xalign_core::tensor::Requant;
use xalign_core::{Padding, Shape4};

/// One benchmarked convolution shape.
#[derive(Debug, Clone)]
pub struct ConvShape {
    /// Criterion ID, also used by the ONNX Runtime peer script.
    pub id: &'static str,
    /// Input height and width.
    pub hw: (usize, usize),
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Square kernel size.
    pub k: usize,
    /// Groups (cin for depthwise).
    pub groups: usize,
    /// Stride (both axes).
    pub stride: usize,
}

impl ConvShape {
    /// Output height and width (SAME padding `k/2`).
    pub fn out_hw(&self) -> (usize, usize) {
        let o = |n: usize| (n + 2 * (self.k / 2) - self.k) / self.stride + 1;
        (o(self.hw.0), o(self.hw.1))
    }
}

/// The shapes issue #2 names: the camera encoder's 3×3, the BEV 1×1, a depthwise 3×3, and the
/// paper's fuser conv (camera 80 + LiDAR 256 channels → 256).
pub fn conv_shapes() -> Vec<ConvShape> {
    vec![
        // The shipped X-Align-Tiny model's two heaviest conv shapes (`xalign inspect
        // weights/all/model.xam`): the BEV encoder's 3×3 48→48 at 100×100 and a camera stage's
        // 3×3 24→24 at 48×88 (one of the six cameras).
        ConvShape {
            id: "3x3_48to48_100x100",
            hw: (100, 100),
            cin: 48,
            cout: 48,
            k: 3,
            groups: 1,
            stride: 1,
        },
        ConvShape {
            id: "3x3_24to24_48x88",
            hw: (48, 88),
            cin: 24,
            cout: 24,
            k: 3,
            groups: 1,
            stride: 1,
        },
        // The shipped model's heaviest conv (node 32, the BEV decoder's 3×3 64→48 after the
        // fuser) and the BEV encoders' 3×3 32→32 (nodes 17 and 18).
        ConvShape {
            id: "3x3_64to48_100x100",
            hw: (100, 100),
            cin: 64,
            cout: 48,
            k: 3,
            groups: 1,
            stride: 1,
        },
        ConvShape {
            id: "3x3_32to32_100x100",
            hw: (100, 100),
            cin: 32,
            cout: 32,
            k: 3,
            groups: 1,
            stride: 1,
        },
        // The shipped model's first camera conv (one camera, RGB in): k = 27, the epilogue and
        // the gather dominate.
        ConvShape {
            id: "3x3s2_3to24_96x176",
            hw: (96, 176),
            cin: 3,
            cout: 24,
            k: 3,
            groups: 1,
            stride: 2,
        },
        ConvShape {
            id: "3x3_64to64_64x176",
            hw: (64, 176),
            cin: 64,
            cout: 64,
            k: 3,
            groups: 1,
            stride: 1,
        },
        ConvShape {
            id: "1x1_256to256_128x128",
            hw: (128, 128),
            cin: 256,
            cout: 256,
            k: 1,
            groups: 1,
            stride: 1,
        },
        // The shipped model's BEV decoder 1×1s: the fused 112 → 48 after the skip concat and
        // the 48 → 6 class head (fewer output channels than one 16-channel block).
        ConvShape {
            id: "1x1_112to48_100x100",
            hw: (100, 100),
            cin: 112,
            cout: 48,
            k: 1,
            groups: 1,
            stride: 1,
        },
        ConvShape {
            id: "1x1_48to6_100x100",
            hw: (100, 100),
            cin: 48,
            cout: 6,
            k: 1,
            groups: 1,
            stride: 1,
        },
        ConvShape {
            id: "dw3x3_256_128x128",
            hw: (128, 128),
            cin: 256,
            cout: 256,
            k: 3,
            groups: 256,
            stride: 1,
        },
        ConvShape {
            id: "3x3_336to256_128x128",
            hw: (128, 128),
            cin: 336,
            cout: 256,
            k: 3,
            groups: 1,
            stride: 1,
        },
    ]
}

/// Data and requantization arrays for one shape.
pub struct ConvFixture {
    /// The shape.
    pub shape: ConvShape,
    /// NHWC input.
    pub input: Vec<i8>,
    /// OHWI weights.
    pub weights: Vec<i8>,
    /// Bias.
    pub bias: Vec<i32>,
    multipliers: Vec<i32>,
    shifts: Vec<i32>,
}

fn lcg(seed: &mut u64) -> i8 {
    *seed = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (*seed >> 56) as i8
}

impl ConvFixture {
    /// Deterministic pseudo-random data.
    pub fn new(shape: &ConvShape) -> Self {
        let mut s = 7u64;
        let (h, w) = shape.hw;
        let input = (0..h * w * shape.cin).map(|_| lcg(&mut s)).collect();
        let weights = (0..shape.cout * shape.k * shape.k * (shape.cin / shape.groups))
            .map(|_| lcg(&mut s))
            .collect();
        let bias = (0..shape.cout).map(|i| (i as i32 - 100) * 37).collect();
        ConvFixture {
            shape: shape.clone(),
            input,
            weights,
            bias,
            multipliers: vec![1_518_500_250; shape.cout],
            shifts: vec![-9; shape.cout],
        }
    }

    /// The plan (SAME padding `k/2`, the shape's stride).
    pub fn plan(&self) -> Conv2dPlan<'_> {
        let s = &self.shape;
        let p = s.k / 2;
        let params = Conv2dParams {
            padding: Padding::same_all(p),
            groups: s.groups,
            stride_h: s.stride,
            stride_w: s.stride,
            ..Conv2dParams::default()
        };
        let rq = Requant {
            multipliers: &self.multipliers,
            shifts: &self.shifts,
            output_zero_point: -3,
            act_min: -128,
            act_max: 127,
        };
        Conv2dPlan::new(
            params,
            Shape4::new(1, s.hw.0, s.hw.1, s.cin),
            5,
            Shape4::new(s.cout, s.k, s.k, s.cin / s.groups),
            &self.weights,
            Some(&self.bias),
            rq,
        )
        .expect("bench shapes are valid")
    }

    /// Output element count.
    pub fn output_len(&self) -> usize {
        let (h, w) = self.shape.out_hw();
        h * w * self.shape.cout
    }
}

/// One benchmarked deformable-convolution shape (3×3, stride 1, SAME padding, one offset group,
/// with mask).
#[derive(Debug, Clone)]
pub struct DeformShape {
    /// Criterion ID, also used by the ONNX Runtime peer script.
    pub id: &'static str,
    /// Input height and width.
    pub hw: (usize, usize),
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Whether the (slow) reference path is benched too.
    pub with_reference: bool,
}

/// The paper's fuser DCN (camera 80 + LiDAR 256 channels → 256 at 128×128), a mid-size one
/// (128 → 128 at 64×64) until the reference model (issue 8) fixes its own fuser shape, and the
/// golden PyTorch export's (32 → 16 at 16×16), small enough to bench the reference too.
pub fn deform_shapes() -> Vec<DeformShape> {
    vec![
        DeformShape {
            id: "dcn3x3_32to16_16x16",
            hw: (16, 16),
            cin: 32,
            cout: 16,
            with_reference: true,
        },
        DeformShape {
            id: "dcn3x3_128to128_64x64",
            hw: (64, 64),
            cin: 128,
            cout: 128,
            with_reference: false,
        },
        DeformShape {
            id: "dcn3x3_336to256_128x128",
            hw: (128, 128),
            cin: 336,
            cout: 256,
            with_reference: false,
        },
    ]
}

/// Data for one deformable shape: offsets within ±4 px (scale 1/256), a random mask.
pub struct DeformFixture {
    /// The shape.
    pub shape: DeformShape,
    /// NHWC features.
    pub input: Vec<i8>,
    /// OHWI weights.
    pub weights: Vec<i8>,
    /// Bias.
    pub bias: Vec<i32>,
    /// i16 offsets, NHWC `[1, H, W, 18]`.
    pub offsets: Vec<i16>,
    /// u8 mask, NHWC `[1, H, W, 9]`.
    pub mask: Vec<u8>,
    multipliers: Vec<i32>,
    shifts: Vec<i32>,
}

impl DeformFixture {
    /// Deterministic pseudo-random data.
    pub fn new(shape: &DeformShape) -> Self {
        let mut s = 11u64;
        let (h, w) = shape.hw;
        let input = (0..h * w * shape.cin).map(|_| lcg(&mut s)).collect();
        let weights = (0..shape.cout * 9 * shape.cin)
            .map(|_| lcg(&mut s))
            .collect();
        let bias = (0..shape.cout).map(|i| (i as i32 - 100) * 37).collect();
        let offsets = (0..h * w * 18).map(|_| lcg(&mut s) as i16 * 8).collect();
        let mask = (0..h * w * 9).map(|_| lcg(&mut s) as u8).collect();
        DeformFixture {
            shape: shape.clone(),
            input,
            weights,
            bias,
            offsets,
            mask,
            multipliers: vec![1_518_500_250; shape.cout],
            shifts: vec![-13; shape.cout],
        }
    }

    /// The plan.
    pub fn plan(&self) -> xalign_core::kernels::deform::DeformPlan<'_> {
        use xalign_core::kernels::deform::{DeformParams, DeformPlan};
        let s = &self.shape;
        let rq = Requant {
            multipliers: &self.multipliers,
            shifts: &self.shifts,
            output_zero_point: -3,
            act_min: -128,
            act_max: 127,
        };
        DeformPlan::new(
            DeformParams {
                padding: Padding::same_all(1),
                ..DeformParams::default()
            },
            Shape4::new(1, s.hw.0, s.hw.1, s.cin),
            5,
            Shape4::new(s.cout, 3, 3, s.cin),
            &self.weights,
            Some(&self.bias),
            1.0 / 256.0,
            true,
            rq,
        )
        .expect("bench shapes are valid")
    }

    /// Output element count.
    pub fn output_len(&self) -> usize {
        self.shape.hw.0 * self.shape.hw.1 * self.shape.cout
    }
}

/// One benchmarked attention shape.
#[derive(Debug, Clone)]
pub struct AttentionShape {
    /// Criterion ID, also used by the ONNX Runtime peer script.
    pub id: &'static str,
    /// Tokens.
    pub tokens: usize,
    /// Heads.
    pub heads: usize,
    /// Dimensions per head.
    pub head_dim: usize,
    /// Whether the reference path is benched too.
    pub with_reference: bool,
}

/// The golden export's self-attention (16×16 BEV → 64 tokens, 8 heads of 4) and the paper's
/// (128×128 BEV → 4096 tokens, 8 heads of 32).
pub fn attention_shapes() -> Vec<AttentionShape> {
    vec![
        AttentionShape {
            id: "attn_64tok_8x4",
            tokens: 64,
            heads: 8,
            head_dim: 4,
            with_reference: true,
        },
        // The shipped model's X-FF fuser: 25×25 BEV tokens, 64 wide, 4 heads of 16.
        AttentionShape {
            id: "attn_625tok_4x16",
            tokens: 625,
            heads: 4,
            head_dim: 16,
            with_reference: false,
        },
        AttentionShape {
            id: "attn_4096tok_8x32",
            tokens: 4096,
            heads: 8,
            head_dim: 32,
            with_reference: false,
        },
    ]
}

/// Deterministic Q, K, V for one attention shape.
pub fn attention_data(shape: &AttentionShape) -> [Vec<i8>; 3] {
    let mut s = 13u64;
    let n = shape.tokens * shape.heads * shape.head_dim;
    core::array::from_fn(|_| (0..n).map(|_| lcg(&mut s)).collect())
}
