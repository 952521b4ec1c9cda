//! The ops a model can hold, their parameters (little-endian i32 words, a fixed count per op,
//! docs/model-format.md) and how each node becomes a kernel plan. [`bind`] is the one place that
//! turns a node into a plan: the parser calls it to validate, the interpreter to run.
//!
//! Divisions by dimensions or parameters use `checked_div`: decoded dims are ≥ 1, and a zero
//! from a hostile file becomes a size the kernel plan rejects, never a division panic.

use super::error::{Fault, ModelError};
use super::format::{DType, NodeInfo, Storage, TensorInfo};
use super::Model;
use crate::kernels::attention::AttentionPlan;
use crate::kernels::channel_attention::ChannelAttentionPlan;
use crate::kernels::concat::{self, ConcatPlan, MAX_INPUTS};
use crate::kernels::conv::{Conv2dParams, Conv2dPlan};
use crate::kernels::deform::{DeformParams, DeformPlan};
use crate::kernels::elementwise::{AddParams, BinaryOp, BinaryPlan, MulParams};
use crate::kernels::fully_connected::MatMulPlan;
use crate::kernels::grid_sample::{GridSamplePlan, GridTap};
use crate::kernels::l2_norm::L2NormPlan;
use crate::kernels::layer_norm::LayerNormPlan;
use crate::kernels::lut::LutPlan;
use crate::kernels::pad::PadPlan;
use crate::kernels::pillars::{PaddedPoints, PillarAxis, PillarNet, PillarParams, PillarPlan};
use crate::kernels::pool::{PoolKind, PoolParams, PoolPlan};
use crate::kernels::resize::{ResizeMethod, ResizePlan};
use crate::kernels::slice::SlicePlan;
use crate::kernels::softmax::SoftmaxPlan;
use crate::kernels::transpose_conv::{TransposeConvParams, TransposeConvPlan};
use crate::kernels::voxel_pool::geometry::{GeometryTable, Interval, TableShape};
use crate::kernels::voxel_pool::{DepthQuant, VoxelPoolParams, VoxelPoolPlan};
use crate::tensor::{QuantParams, Requant};
use crate::{Padding, Shape4};

/// Op codes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u16)]
pub enum Op {
    /// `[x, w, bias, multipliers, shifts] → y`; 11 words: stride h, w, dilation h, w, padding
    /// top, bottom, left, right, groups, act min, act max.
    Conv2d = 1,
    /// `[x, w, bias, multipliers, shifts] → y`, x `[.., depth]`, w `[units, depth]`; 2 words:
    /// act min, max.
    FullyConnected = 2,
    /// `[a, b] → y` with broadcasting; 2 words: act min, max.
    Add = 3,
    /// `[a, b] → y`; 2 words: act min, max.
    Mul = 4,
    /// `[x] → y`; 10 words: filter h, w, stride h, w, padding t, b, l, r, act min, max.
    MaxPool = 5,
    /// As max pool.
    AveragePool = 6,
    /// `[x] → y`; 3 words: method (0 nearest, 1 bilinear), align corners, half pixel.
    Resize = 7,
    /// `[x1 … xk] → y` (k ≤ 8); 1 word: axis of the NHWC view (0..=3).
    Concat = 8,
    /// `[x, table] → y`, table a constant int8 `[256]`; no words.
    Lut = 9,
    /// `[x] → y` over the last axis, y at 1/256, zero point −128; 1 word: β as f32 bits.
    Softmax = 10,
    /// `[x, w, bias, multipliers, shifts] → y`, w OHWI; 12 words: stride h, w, dilation h, w,
    /// padding top, bottom, left, right, output padding h, w, act min, max.
    TransposeConv2d = 11,
    /// `[x, gamma (i32 [C]), beta (i64 [C])] → y` over the last axis; 2 words: the gamma shift
    /// `K`, ε as f32 bits.
    LayerNorm = 12,
    /// `[x, taps (i32 [out_h·out_w, 6]: four u32 corner indices, four i16 Q14 weights))] → y`;
    /// no words.
    GridSample = 13,
    /// `[depth (u8 [cams, fH, fW, D]), context (i8 [cams, fH, fW, C]), entries (i32
    /// [kept]), intervals (i32 [occupied, 3])] → y [1, nx, ny, nz·C]`: LSS voxel pooling over a
    /// precomputed BEVFusion interval table; no words.
    VoxelPool = 14,
    /// `[points (u8 [capacity·20], .pcd.bin records), used bytes (i32 [1]), w (int8 [C, 9]),
    /// bias, multipliers, shifts] → [canvas (int8 [1, nx, ny, C]), stats (i32 [8])]`: LiDAR
    /// pillars; 12 words: x min, max, step, y min, max, step, z min, max, intensity max (f32
    /// bits), max pillars, max points per pillar, padding (0 zero features, 1 ignore).
    Pillars = 15,
    /// `[q, k, v (int8 [.., E], token-major, head h in columns h·E/H..), multiplier (i32 [1]),
    /// shift (i32 [1])] → y [.., E]`: multi-head scaled dot-product attention (u16 softmax
    /// probabilities, O(tokens) scratch); 2 words: heads, β (the score scale) as f32 bits.
    Attention = 16,
    /// `[x] → y`: the box of `x` starting at `begin` with `y`'s dims (step 1), same quantization
    /// as `x` (Slice, Split, chunk); 4 words: begin n, h, w, c of the NHWC view. Version 1.2.
    Slice = 17,
    /// `[x] → y`: L2 normalization along one axis of the NHWC view, y at scale 1/127, zero
    /// point 0, same dims (`F.normalize`, LpNormalization p = 2); 1 word: the axis (0..=3).
    /// Version 1.2.
    L2Norm = 18,
    /// `[x, offsets (i16 arena [N, Ho, Wo, 2·G·K], zero point 0), w (int8 OHWI), bias,
    /// multipliers, shifts, optional mask (u8 arena [N, Ho, Wo, G·K] at 1/256, zero point 0)] →
    /// y`: modulated deformable convolution (DCNv2); 12 words: stride h, w, dilation h, w,
    /// padding top, bottom, left, right, groups, offset groups, act min, max. Version 1.3.
    DeformConv2d = 19,
    /// `[q, k, v (int8 [.., C], token-major, head h in columns h·C/H..), betas (const i32 [H],
    /// f32 bits), multiplier, shift (const i32 [1])] → y [.., C]`: cross-covariance attention
    /// between the channels of each head (XCiT, EdgeNeXt's SDTA); 1 word: heads. Version 1.3.
    ChannelAttention = 20,
    /// `[x] → y`: `x` placed at `before` in a box of `y`'s dims filled with a constant, same
    /// quantization as `x` (ONNX `Pad`, mode constant); 5 words: before n, h, w, c of the NHWC
    /// view, the fill in output steps. Version 1.3.
    Pad = 21,
}

impl Op {
    /// The op of a code.
    pub fn from_code(c: u16) -> Option<Op> {
        Some(match c {
            1 => Op::Conv2d,
            2 => Op::FullyConnected,
            3 => Op::Add,
            4 => Op::Mul,
            5 => Op::MaxPool,
            6 => Op::AveragePool,
            7 => Op::Resize,
            8 => Op::Concat,
            9 => Op::Lut,
            10 => Op::Softmax,
            11 => Op::TransposeConv2d,
            12 => Op::LayerNorm,
            13 => Op::GridSample,
            14 => Op::VoxelPool,
            15 => Op::Pillars,
            16 => Op::Attention,
            17 => Op::Slice,
            18 => Op::L2Norm,
            19 => Op::DeformConv2d,
            20 => Op::ChannelAttention,
            21 => Op::Pad,
            _ => return None,
        })
    }

    /// Parameter words.
    pub const fn param_words(self) -> usize {
        match self {
            Op::Conv2d => 11,
            Op::FullyConnected | Op::Add | Op::Mul => 2,
            Op::MaxPool | Op::AveragePool => 10,
            Op::Resize => 3,
            Op::Concat | Op::Softmax | Op::L2Norm | Op::ChannelAttention => 1,
            Op::Lut | Op::GridSample | Op::VoxelPool => 0,
            Op::TransposeConv2d | Op::Pillars | Op::DeformConv2d => 12,
            Op::LayerNorm | Op::Attention => 2,
            Op::Slice => 4,
            Op::Pad => 5,
        }
    }

    /// `(min, max)` inputs.
    const fn arity(self) -> (usize, usize) {
        match self {
            Op::Pillars => (6, 6),
            Op::DeformConv2d => (6, 7),
            Op::ChannelAttention => (6, 6),
            Op::Conv2d | Op::FullyConnected | Op::TransposeConv2d | Op::Attention => (5, 5),
            Op::LayerNorm => (3, 3),
            Op::VoxelPool => (4, 4),
            Op::Add | Op::Mul | Op::Lut | Op::GridSample => (2, 2),
            Op::MaxPool
            | Op::AveragePool
            | Op::Resize
            | Op::Softmax
            | Op::Slice
            | Op::L2Norm
            | Op::Pad => (1, 1),
            Op::Concat => (1, MAX_INPUTS),
        }
    }

    /// Lower-case name.
    pub const fn name(self) -> &'static str {
        match self {
            Op::Conv2d => "conv2d",
            Op::FullyConnected => "fully_connected",
            Op::Add => "add",
            Op::Mul => "mul",
            Op::MaxPool => "max_pool",
            Op::AveragePool => "average_pool",
            Op::Resize => "resize",
            Op::Concat => "concat",
            Op::Lut => "lut",
            Op::Softmax => "softmax",
            Op::TransposeConv2d => "transpose_conv2d",
            Op::LayerNorm => "layer_norm",
            Op::GridSample => "grid_sample",
            Op::VoxelPool => "voxel_pool",
            Op::Pillars => "pillars",
            Op::Attention => "attention",
            Op::Slice => "slice",
            Op::L2Norm => "l2_norm",
            Op::DeformConv2d => "deform_conv2d",
            Op::ChannelAttention => "channel_attention",
            Op::Pad => "pad",
        }
    }

    /// Outputs.
    pub const fn outputs(self) -> usize {
        match self {
            Op::Pillars => 2,
            _ => 1,
        }
    }
}

/// A node ready to run: its plan and the tensors it reads and writes.
pub(crate) struct Bound<'m> {
    pub kind: Kind<'m>,
    /// Arena tensor ids read (activation inputs), in order.
    pub inputs: [usize; MAX_INPUTS],
    pub input_count: usize,
    /// The output tensor.
    pub output: TensorInfo,
    /// The second output (pillars' statistics).
    pub second_output: Option<TensorInfo>,
}

// One `Bound` lives on the stack at a time (the concat plan's tables are 2 KiB); boxing the
// large variant would need an allocator.
#[allow(clippy::large_enum_variant)]
pub(crate) enum Kind<'m> {
    Conv(Conv2dPlan<'m>),
    /// A convolution writing i16 (the deformable conv's offsets).
    ConvI16(Conv2dPlan<'m>),
    Deform(DeformPlan<'m>),
    ChannelAttention(ChannelAttentionPlan<'m>),
    Fc(MatMulPlan<'m>),
    Binary(BinaryPlan),
    Pool(PoolPlan),
    Resize(ResizePlan),
    Concat(ConcatPlan),
    Lut(LutPlan),
    /// The plan, and whether the output is u8 (the int8 result plus 128).
    Softmax(SoftmaxPlan, bool),
    TransposeConv(TransposeConvPlan<'m>),
    LayerNorm(LayerNormPlan<'m>),
    GridSample(GridSamplePlan<'m>),
    VoxelPool(VoxelPoolPlan, GeometryTable<'m>),
    Pillars(PillarPlan<'m>),
    Attention(AttentionPlan<'m>),
    Slice(SlicePlan),
    Pad(PadPlan),
    L2Norm(L2NormPlan),
}

impl Bound<'_> {
    pub fn scratch_bytes(&self) -> usize {
        match &self.kind {
            Kind::Conv(p) | Kind::ConvI16(p) => p.scratch_bytes,
            Kind::Deform(p) => p.scratch_bytes,
            Kind::ChannelAttention(p) => p.scratch_bytes,
            Kind::Fc(p) => p.scratch_bytes,
            Kind::TransposeConv(p) => p.scratch_bytes,
            Kind::VoxelPool(p, _) => p.scratch_bytes,
            // The minimum: a model sized for the row path still runs (the blocked path needs more).
            Kind::Attention(p) => p.min_scratch_bytes,
            Kind::Pillars(p) => p.scratch_bytes,
            _ => 0,
        }
    }
}

/// Parameter word `k` (0 past the end: `bind` only reads the op's own words, which the parser
/// checked are present, and this keeps a slip from being a panic).
fn word(p: &[u8], k: usize) -> i32 {
    match p.get(4 * k..4 * k + 4) {
        Some(b) => i32::from_le_bytes([b[0], b[1], b[2], b[3]]),
        None => 0,
    }
}

fn uword(p: &[u8], k: usize, fault: ModelError) -> Result<usize, ModelError> {
    usize::try_from(word(p, k)).map_err(|_| fault)
}

/// Validates node `n` and builds its kernel plan. `full` re-checks O(data) tables (the parser);
/// the interpreter passes `false` for a model the parser accepted.
pub(crate) fn bind<'m>(
    m: &Model<'m>,
    n: usize,
    node: &NodeInfo,
    full: bool,
) -> Result<Bound<'m>, ModelError> {
    let fault = |fault| ModelError::Node {
        node: n as u16,
        fault,
    };
    let kernel = |error| ModelError::Kernel {
        node: n as u16,
        error,
    };
    let op = Op::from_code(node.op).ok_or(fault(Fault::Op))?;
    let (lo, hi) = op.arity();
    if node.outputs != op.outputs() || node.inputs < lo || node.inputs > hi {
        return Err(fault(Fault::Arity));
    }
    let p = m
        .params(node, 4 * op.param_words())
        .ok_or(fault(Fault::Params))?;
    let tensor = |k: usize| m.tensor(m.node_tensor(node, k));
    let out = tensor(node.inputs)?;
    // Every op writes an int8 per-tensor arena tensor, except that a softmax or a table may
    // write u8 (TFLite's uint8 softmax at 1/256, zero point 0, which voxel pooling reads as its
    // depth distribution; the sigmoid table of a deformable conv's mask) and a convolution may
    // write i16 (a deformable conv's offsets).
    let wide_ok = match out.dtype {
        DType::I8 => true,
        DType::U8 => matches!(op, Op::Softmax | Op::Lut),
        DType::I16 => op == Op::Conv2d,
        _ => false,
    };
    let unsigned_softmax = op == Op::Softmax && out.dtype == DType::U8;
    let (so, zo) = if wide_ok { out.per_tensor() } else { None }.ok_or(fault(Fault::Quant))?;
    // The clamp's range in output steps.
    let (out_min, out_max) = match out.dtype {
        DType::I16 => (i16::MIN as i32, i16::MAX as i32),
        _ => (-128, 127),
    };
    let mut inputs = [0usize; MAX_INPUTS];
    let mut input_count = 0;
    // Records input `k`, of type `dtype`, per-tensor quantized unless it is raw i32: an arena
    // tensor, or also a constant where `constant_ok`.
    let mut typed_input =
        |k: usize, dtype: DType, constant_ok: bool| -> Result<TensorInfo, ModelError> {
            let t = tensor(k)?;
            let quant_ok = match dtype {
                DType::I32 => t.quant == super::format::Quant::None,
                _ => t.per_tensor().is_some(),
            };
            if t.dtype != dtype || !quant_ok {
                return Err(fault(Fault::Quant));
            }
            if t.storage != Storage::Arena && !(constant_ok && t.storage == Storage::Constant) {
                return Err(fault(Fault::Storage));
            }
            *inputs.get_mut(input_count).ok_or(fault(Fault::Arity))? = m.node_tensor(node, k);
            input_count += 1;
            Ok(t)
        };
    let shape_check = |want: Shape4| {
        if out.shape4() == want {
            Ok(())
        } else {
            Err(fault(Fault::Shape))
        }
    };
    let act = |k| -> Result<(i32, i32), ModelError> {
        let (a, b) = (word(p, k), word(p, k + 1));
        if a > b || a < out_min || b > out_max {
            return Err(fault(Fault::Params));
        }
        Ok((a, b))
    };
    let mut second = None;
    let kind = match op {
        Op::Conv2d | Op::FullyConnected | Op::TransposeConv2d => {
            let x = typed_input(0, DType::I8, false)?;
            let w = constant(m, &tensor(1)?, DType::I8).ok_or(fault(Fault::Storage))?;
            let bias = constant(m, &tensor(2)?, DType::I32).ok_or(fault(Fault::Storage))?;
            let mult = constant(m, &tensor(3)?, DType::I32).ok_or(fault(Fault::Storage))?;
            let shift = constant(m, &tensor(4)?, DType::I32).ok_or(fault(Fault::Storage))?;
            let w_info = tensor(1)?;
            let w8: &'m [i8] = bytemuck::cast_slice(w);
            let bias: &'m [i32] =
                bytemuck::try_cast_slice(bias).map_err(|_| fault(Fault::Alignment))?;
            let mult: &'m [i32] =
                bytemuck::try_cast_slice(mult).map_err(|_| fault(Fault::Alignment))?;
            let shift: &'m [i32] =
                bytemuck::try_cast_slice(shift).map_err(|_| fault(Fault::Alignment))?;
            let (_, zx) = activation(&x).ok_or(fault(Fault::Quant))?;
            // The fused clamp's words follow the op's geometry words.
            let (act_min, act_max) = act(match op {
                Op::Conv2d => 9,
                Op::TransposeConv2d => 10,
                _ => 0,
            })?;
            let requant = Requant {
                multipliers: mult,
                shifts: shift,
                output_zero_point: zo,
                act_min,
                act_max,
            };
            if op != Op::FullyConnected && (x.rank != 4 || w_info.rank != 4 || out.rank != 4) {
                return Err(fault(Fault::Rank));
            }
            // Both convolutions start with stride h, w, dilation h, w, padding t, b, l, r.
            let u = |k| uword(p, k, fault(Fault::Params));
            let padding = || -> Result<Padding, ModelError> {
                Ok(Padding {
                    top: u(4)?,
                    bottom: u(5)?,
                    left: u(6)?,
                    right: u(7)?,
                })
            };
            if op == Op::TransposeConv2d {
                let params = TransposeConvParams {
                    stride_h: u(0)?,
                    stride_w: u(1)?,
                    dilation_h: u(2)?,
                    dilation_w: u(3)?,
                    padding: padding()?,
                    output_padding_h: u(8)?,
                    output_padding_w: u(9)?,
                };
                let plan = TransposeConvPlan::new(
                    params,
                    x.shape4(),
                    zx,
                    w_info.shape4(),
                    w8,
                    Some(bias),
                    requant,
                )
                .map_err(kernel)?;
                shape_check(plan.output)?;
                Kind::TransposeConv(plan)
            } else if op == Op::Conv2d {
                let params = Conv2dParams {
                    stride_h: u(0)?,
                    stride_w: u(1)?,
                    dilation_h: u(2)?,
                    dilation_w: u(3)?,
                    padding: padding()?,
                    groups: u(8)?,
                };
                let xs = x.shape4();
                let ws = w_info.shape4();
                let (ho, wo) = params.output_hw(xs, ws.h, ws.w).map_err(kernel)?;
                shape_check(Shape4::new(xs.n, ho, wo, ws.n))?;
                if out.dtype == DType::I16 {
                    let plan = Conv2dPlan::new_i16(params, xs, zx, ws, w8, Some(bias), requant)
                        .map_err(kernel)?;
                    Kind::ConvI16(plan)
                } else {
                    let plan = Conv2dPlan::new(params, xs, zx, ws, w8, Some(bias), requant)
                        .map_err(kernel)?;
                    Kind::Conv(plan)
                }
            } else {
                if w_info.rank != 2 {
                    return Err(fault(Fault::Rank));
                }
                let depth = x.last_dim();
                let units = w_info.dims[0];
                let rows = x.elements().checked_div(depth).unwrap_or(0);
                // y holds `rows · units` elements, each row's units its trailing dims: `[.., units]`,
                // or (version 1.3) a row reshaped into a map, `[rows, h, w, C]` with
                // `h·w·C = units` (a pose embedding written in NHWC order).
                let trailing = (0..out.rank).any(|k| {
                    out.dims
                        .get(k..out.rank)
                        .map(|d| d.iter().product::<usize>())
                        == Some(units)
                });
                if w_info.dims[1] != depth
                    || !trailing
                    || out.elements().checked_div(units).unwrap_or(0) != rows
                {
                    return Err(fault(Fault::Shape));
                }
                let plan =
                    MatMulPlan::fully_connected(rows, depth, units, zx, w8, 0, Some(bias), requant)
                        .map_err(kernel)?;
                Kind::Fc(plan)
            }
        }
        Op::Add | Op::Mul => {
            // Either operand may also be an int8 constant (version 1.3: a positional encoding
            // or any other fixed tensor added to an activation); the interpreter reads it from
            // the constants section.
            let a = typed_input(0, DType::I8, true)?;
            let b = typed_input(1, DType::I8, true)?;
            let (act_min, act_max) = act(0)?;
            let (sa, za) = activation(&a).ok_or(fault(Fault::Quant))?;
            let (sb, zb) = activation(&b).ok_or(fault(Fault::Quant))?;
            let binop = if op == Op::Add {
                BinaryOp::Add(AddParams::from_scales(sa, za, sb, zb, so, zo).map_err(kernel)?)
            } else {
                BinaryOp::Mul(MulParams::from_scales(sa, za, sb, zb, so, zo).map_err(kernel)?)
            };
            let plan =
                BinaryPlan::new(binop, a.shape4(), b.shape4(), act_min, act_max).map_err(kernel)?;
            shape_check(plan.output)?;
            Kind::Binary(plan)
        }
        Op::MaxPool | Op::AveragePool => {
            let x = typed_input(0, DType::I8, false)?;
            let u = |k| uword(p, k, fault(Fault::Params));
            let (act_min, act_max) = act(8)?;
            if activation(&x) != Some((so, zo)) {
                return Err(fault(Fault::Quant));
            }
            let params = PoolParams {
                kind: if op == Op::MaxPool {
                    PoolKind::Max
                } else {
                    PoolKind::Average
                },
                filter_h: u(0)?,
                filter_w: u(1)?,
                stride_h: u(2)?,
                stride_w: u(3)?,
                padding: Padding {
                    top: u(4)?,
                    bottom: u(5)?,
                    left: u(6)?,
                    right: u(7)?,
                },
            };
            let plan = PoolPlan::new(params, x.shape4(), act_min, act_max).map_err(kernel)?;
            shape_check(plan.output)?;
            Kind::Pool(plan)
        }
        Op::Resize => {
            let x = typed_input(0, DType::I8, false)?;
            if activation(&x) != Some((so, zo)) {
                return Err(fault(Fault::Quant));
            }
            let method = match word(p, 0) {
                0 => ResizeMethod::Nearest,
                1 => ResizeMethod::Bilinear,
                _ => return Err(fault(Fault::Params)),
            };
            let flag = |k| match word(p, k) {
                0 => Ok(false),
                1 => Ok(true),
                _ => Err(fault(Fault::Params)),
            };
            let xs = x.shape4();
            let os = out.shape4();
            if os.n != xs.n || os.c != xs.c {
                return Err(fault(Fault::Shape));
            }
            let plan =
                ResizePlan::new(xs, os.h, os.w, method, flag(1)?, flag(2)?).map_err(kernel)?;
            Kind::Resize(plan)
        }
        Op::Slice => {
            let x = typed_input(0, DType::I8, false)?;
            // A copy: the output must read the same real values.
            if activation(&x) != Some((so, zo)) {
                return Err(fault(Fault::Quant));
            }
            let u = |k| uword(p, k, fault(Fault::Params));
            let plan = SlicePlan::new(x.shape4(), [u(0)?, u(1)?, u(2)?, u(3)?], out.shape4())
                .map_err(kernel)?;
            Kind::Slice(plan)
        }
        Op::Pad => {
            let x = typed_input(0, DType::I8, false)?;
            // A copy: the output must read the same real values.
            if activation(&x) != Some((so, zo)) {
                return Err(fault(Fault::Quant));
            }
            let u = |k| uword(p, k, fault(Fault::Params));
            let fill = word(p, 4);
            let fill = i8::try_from(fill).map_err(|_| fault(Fault::Params))?;
            let plan = PadPlan::new(x.shape4(), [u(0)?, u(1)?, u(2)?, u(3)?], out.shape4(), fill)
                .map_err(kernel)?;
            Kind::Pad(plan)
        }
        Op::L2Norm => {
            let x = typed_input(0, DType::I8, false)?;
            let (_, zx) = activation(&x).ok_or(fault(Fault::Quant))?;
            // The kernel's output quantization: normalized values in [−1, 1] at 1/127.
            if (so, zo) != (1.0 / 127.0, 0) {
                return Err(fault(Fault::Quant));
            }
            let xs = x.shape4();
            let d = [xs.n, xs.h, xs.w, xs.c];
            let axis = uword(p, 0, fault(Fault::Params))?;
            if axis > 3 || out.shape4() != xs {
                return Err(fault(Fault::Params));
            }
            let outer = d[..axis].iter().product();
            let inner = d[axis + 1..].iter().product();
            let plan = L2NormPlan::new(outer, d[axis], inner, zx).map_err(kernel)?;
            Kind::L2Norm(plan)
        }
        Op::Concat => {
            let axis = match word(p, 0) {
                0 => concat::Axis::N,
                1 => concat::Axis::H,
                2 => concat::Axis::W,
                3 => concat::Axis::C,
                _ => return Err(fault(Fault::Params)),
            };
            let mut parts = [(
                Shape4::default(),
                QuantParams {
                    scale: 1.0,
                    zero_point: 0,
                },
            ); MAX_INPUTS];
            for (k, part) in parts.iter_mut().enumerate().take(node.inputs) {
                let x = typed_input(k, DType::I8, false)?;
                let (s, z) = activation(&x).ok_or(fault(Fault::Quant))?;
                *part = (
                    x.shape4(),
                    QuantParams {
                        scale: s,
                        zero_point: z,
                    },
                );
            }
            let plan = ConcatPlan::new(
                axis,
                &parts[..node.inputs],
                QuantParams {
                    scale: so,
                    zero_point: zo,
                },
            )
            .map_err(kernel)?;
            shape_check(plan.output)?;
            Kind::Concat(plan)
        }
        Op::Lut => {
            let x = typed_input(0, DType::I8, false)?;
            let t = tensor(1)?;
            // The table has the output's type: int8 entries for an int8 y, uint8 for a uint8 y.
            let table = constant(m, &t, out.dtype).ok_or(fault(Fault::Storage))?;
            if table.len() != 256 || t.rank != 1 {
                return Err(fault(Fault::Shape));
            }
            let mut plan = LutPlan { table: [0; 256] };
            for (d, &s) in plan.table.iter_mut().zip(table) {
                *d = s as i8;
            }
            shape_check(x.shape4())?;
            Kind::Lut(plan)
        }
        Op::LayerNorm => {
            let x = typed_input(0, DType::I8, false)?;
            let (sx, zx) = activation(&x).ok_or(fault(Fault::Quant))?;
            let g = constant(m, &tensor(1)?, DType::I32).ok_or(fault(Fault::Storage))?;
            let b = constant(m, &tensor(2)?, DType::I64).ok_or(fault(Fault::Storage))?;
            let g: &'m [i32] = bytemuck::try_cast_slice(g).map_err(|_| fault(Fault::Alignment))?;
            let b: &'m [i64] = bytemuck::try_cast_slice(b).map_err(|_| fault(Fault::Alignment))?;
            let c = x.last_dim();
            let shift = u32::try_from(word(p, 0)).map_err(|_| fault(Fault::Params))?;
            let eps = f32::from_bits(word(p, 1) as u32);
            let plan = LayerNormPlan::new(
                x.elements().checked_div(c).unwrap_or(0),
                c,
                QuantParams {
                    scale: sx,
                    zero_point: zx,
                },
                eps,
                g,
                b,
                shift,
                zo,
            )
            .map_err(kernel)?;
            shape_check(x.shape4())?;
            Kind::LayerNorm(plan)
        }
        Op::GridSample => {
            let x = typed_input(0, DType::I8, false)?;
            let (sx, zx) = activation(&x).ok_or(fault(Fault::Quant))?;
            let t = tensor(1)?;
            let raw = constant(m, &t, DType::I32).ok_or(fault(Fault::Storage))?;
            let taps: &'m [GridTap] =
                bytemuck::try_cast_slice(raw).map_err(|_| fault(Fault::Alignment))?;
            let os = out.shape4();
            if t.rank != 2 || t.dims[1] != 6 || out.rank != 4 {
                return Err(fault(Fault::Shape));
            }
            let plan = GridSamplePlan::from_taps(
                x.shape4(),
                QuantParams {
                    scale: sx,
                    zero_point: zx,
                },
                QuantParams {
                    scale: so,
                    zero_point: zo,
                },
                os.h,
                os.w,
                taps,
            )
            .map_err(kernel)?;
            shape_check(plan.output)?;
            Kind::GridSample(plan)
        }
        Op::VoxelPool => {
            // The depth input is u8; record it by hand (arena_input wants int8).
            let depth = typed_input(0, DType::U8, false)?;
            let (sd, zd) = depth.per_tensor().ok_or(fault(Fault::Quant))?;
            let ctx = typed_input(1, DType::I8, false)?;
            let (sc, zc) = activation(&ctx).ok_or(fault(Fault::Quant))?;
            let et = tensor(2)?;
            let it = tensor(3)?;
            let entries = constant(m, &et, DType::I32).ok_or(fault(Fault::Storage))?;
            let ivs = constant(m, &it, DType::I32).ok_or(fault(Fault::Storage))?;
            let entries: &'m [u32] =
                bytemuck::try_cast_slice(entries).map_err(|_| fault(Fault::Alignment))?;
            let ivs: &'m [Interval] =
                bytemuck::try_cast_slice(ivs).map_err(|_| fault(Fault::Alignment))?;
            if et.rank != 1 || it.rank != 2 || it.dims[1] != 3 || depth.rank != 4 || ctx.rank != 4 {
                return Err(fault(Fault::Shape));
            }
            let ch = ctx.dims[3];
            let d = depth.dims[3];
            if depth.dims[..3] != ctx.dims[..3] || out.elements().checked_rem(ch) != Some(0) {
                return Err(fault(Fault::Shape));
            }
            let shape = TableShape {
                pixels: ctx.elements() / ch,
                depth_bins: d,
                cells: out.elements() / ch,
            };
            let table = if full {
                GeometryTable::new(entries, ivs, shape).map_err(kernel)?
            } else {
                GeometryTable::revalidated(entries, ivs, shape)
            };
            let params = VoxelPoolParams {
                channels: ch,
                depth: DepthQuant {
                    scale: sd,
                    zero_point: zd,
                },
                context: QuantParams {
                    scale: sc,
                    zero_point: zc,
                },
                output: QuantParams {
                    scale: so,
                    zero_point: zo,
                },
            };
            let plan = VoxelPoolPlan::new(params, &table).map_err(kernel)?;
            Kind::VoxelPool(plan, table)
        }
        Op::Pillars => {
            let pts = tensor(0)?;
            if pts.dtype != DType::U8 || pts.storage != Storage::Arena || pts.rank != 1 {
                return Err(fault(Fault::DType));
            }
            inputs[0] = m.node_tensor(node, 0);
            let count = tensor(1)?;
            if count.dtype != DType::I32 || count.storage != Storage::Arena || count.elements() != 1
            {
                return Err(fault(Fault::DType));
            }
            inputs[1] = m.node_tensor(node, 1);
            input_count = 2;
            let w_info = tensor(2)?;
            let w = constant(m, &w_info, DType::I8).ok_or(fault(Fault::Storage))?;
            let bias = constant(m, &tensor(3)?, DType::I32).ok_or(fault(Fault::Storage))?;
            let mult = constant(m, &tensor(4)?, DType::I32).ok_or(fault(Fault::Storage))?;
            let shift = constant(m, &tensor(5)?, DType::I32).ok_or(fault(Fault::Storage))?;
            let cast = |b: &'m [u8]| -> Result<&'m [i32], ModelError> {
                bytemuck::try_cast_slice(b).map_err(|_| fault(Fault::Alignment))
            };
            let (bias, mult, shift) = (cast(bias)?, cast(mult)?, cast(shift)?);
            let f = |k: usize| f32::from_bits(word(p, k) as u32);
            let u = |k| uword(p, k, fault(Fault::Params));
            let params = PillarParams {
                x: PillarAxis {
                    min: f(0),
                    max: f(1),
                    step: f(2),
                },
                y: PillarAxis {
                    min: f(3),
                    max: f(4),
                    step: f(5),
                },
                z_min: f(6),
                z_max: f(7),
                intensity_max: f(8),
                max_pillars: u(9)?,
                max_points: u(10)?,
                padding: match word(p, 11) {
                    0 => PaddedPoints::ZeroFeatures,
                    1 => PaddedPoints::Ignore,
                    _ => return Err(fault(Fault::Params)),
                },
            };
            let net = PillarNet {
                channels: w_info.dims[0],
                weights: bytemuck::cast_slice(w),
                bias,
                requant: Requant {
                    multipliers: mult,
                    shifts: shift,
                    output_zero_point: zo,
                    act_min: zo,
                    act_max: 127,
                },
            };
            if w_info.rank != 2 || w_info.dims[1] != crate::kernels::pillars::DECORATED_FEATURES {
                return Err(fault(Fault::Shape));
            }
            let plan = PillarPlan::new(params, net).map_err(kernel)?;
            shape_check(Shape4::new(1, plan.nx, plan.ny, net.channels))?;
            let stats = m.tensor(m.node_tensor(node, node.inputs + 1))?;
            if stats.dtype != DType::I32 || stats.storage != Storage::Arena || stats.elements() != 8
            {
                return Err(fault(Fault::Shape));
            }
            second = Some(stats);
            Kind::Pillars(plan)
        }
        Op::ChannelAttention => {
            let q = typed_input(0, DType::I8, false)?;
            let k = typed_input(1, DType::I8, false)?;
            let v = typed_input(2, DType::I8, false)?;
            let cast = |t: TensorInfo| -> Result<&'m [i32], ModelError> {
                let b = constant(m, &t, DType::I32).ok_or(fault(Fault::Storage))?;
                bytemuck::try_cast_slice(b).map_err(|_| fault(Fault::Alignment))
            };
            let (betas, mult, shift) = (cast(tensor(3)?)?, cast(tensor(4)?)?, cast(tensor(5)?)?);
            let width = out.last_dim();
            let heads = uword(p, 0, fault(Fault::Params))?;
            for t in [&q, &k, &v] {
                if t.elements() != out.elements() || t.last_dim() != width {
                    return Err(fault(Fault::Shape));
                }
            }
            if heads == 0 || width % heads != 0 {
                return Err(fault(Fault::Params));
            }
            let qp = |t: &TensorInfo| {
                activation(t).map(|(scale, zero_point)| QuantParams { scale, zero_point })
            };
            let plan = ChannelAttentionPlan::new(
                out.elements().checked_div(width).unwrap_or(0),
                width,
                heads,
                qp(&q).ok_or(fault(Fault::Quant))?,
                qp(&k).ok_or(fault(Fault::Quant))?,
                qp(&v).ok_or(fault(Fault::Quant))?,
                betas,
                Requant {
                    multipliers: mult,
                    shifts: shift,
                    output_zero_point: zo,
                    act_min: -128,
                    act_max: 127,
                },
            )
            .map_err(kernel)?;
            Kind::ChannelAttention(plan)
        }
        Op::Attention => {
            let q = typed_input(0, DType::I8, false)?;
            let k = typed_input(1, DType::I8, false)?;
            let v = typed_input(2, DType::I8, false)?;
            let mult = constant(m, &tensor(3)?, DType::I32).ok_or(fault(Fault::Storage))?;
            let shift = constant(m, &tensor(4)?, DType::I32).ok_or(fault(Fault::Storage))?;
            let mult: &'m [i32] =
                bytemuck::try_cast_slice(mult).map_err(|_| fault(Fault::Alignment))?;
            let shift: &'m [i32] =
                bytemuck::try_cast_slice(shift).map_err(|_| fault(Fault::Alignment))?;
            let width = out.last_dim();
            let heads = uword(p, 0, fault(Fault::Params))?;
            // Q, K, V and the output: the same token-major matrix shape.
            for t in [&q, &k, &v] {
                if t.elements() != out.elements() || t.last_dim() != width {
                    return Err(fault(Fault::Shape));
                }
            }
            if heads == 0 || width % heads != 0 {
                return Err(fault(Fault::Params));
            }
            let qp = |t: &TensorInfo| {
                activation(t).map(|(scale, zero_point)| QuantParams { scale, zero_point })
            };
            let plan = AttentionPlan::new(
                out.elements().checked_div(width).unwrap_or(0),
                heads,
                width.checked_div(heads).unwrap_or(0),
                qp(&q).ok_or(fault(Fault::Quant))?,
                qp(&k).ok_or(fault(Fault::Quant))?,
                qp(&v).ok_or(fault(Fault::Quant))?,
                f32::from_bits(word(p, 1) as u32),
                Requant {
                    multipliers: mult,
                    shifts: shift,
                    output_zero_point: zo,
                    act_min: -128,
                    act_max: 127,
                },
            )
            .map_err(kernel)?;
            Kind::Attention(plan)
        }
        Op::DeformConv2d => {
            let x = typed_input(0, DType::I8, false)?;
            let offsets = typed_input(1, DType::I16, false)?;
            let w_info = tensor(2)?;
            let w = constant(m, &w_info, DType::I8).ok_or(fault(Fault::Storage))?;
            let bias = constant(m, &tensor(3)?, DType::I32).ok_or(fault(Fault::Storage))?;
            let mult = constant(m, &tensor(4)?, DType::I32).ok_or(fault(Fault::Storage))?;
            let shift = constant(m, &tensor(5)?, DType::I32).ok_or(fault(Fault::Storage))?;
            let mask = if node.inputs == 7 {
                Some(typed_input(6, DType::U8, false)?)
            } else {
                None
            };
            let cast = |b: &'m [u8]| -> Result<&'m [i32], ModelError> {
                bytemuck::try_cast_slice(b).map_err(|_| fault(Fault::Alignment))
            };
            let (bias, mult, shift) = (cast(bias)?, cast(mult)?, cast(shift)?);
            let (_, zx) = activation(&x).ok_or(fault(Fault::Quant))?;
            // Offsets are symmetric (zero point 0); the mask holds probabilities m/256.
            let (s_off, z_off) = offsets.per_tensor().ok_or(fault(Fault::Quant))?;
            if z_off != 0 {
                return Err(fault(Fault::Quant));
            }
            if let Some(mk) = &mask {
                if mk.per_tensor() != Some((1.0 / 256.0, 0)) {
                    return Err(fault(Fault::Quant));
                }
            }
            if x.rank != 4 || w_info.rank != 4 || out.rank != 4 || offsets.rank != 4 {
                return Err(fault(Fault::Rank));
            }
            let u = |k| uword(p, k, fault(Fault::Params));
            let params = DeformParams {
                stride_h: u(0)?,
                stride_w: u(1)?,
                dilation_h: u(2)?,
                dilation_w: u(3)?,
                padding: Padding {
                    top: u(4)?,
                    bottom: u(5)?,
                    left: u(6)?,
                    right: u(7)?,
                },
                groups: u(8)?,
                offset_groups: u(9)?,
            };
            let (act_min, act_max) = act(10)?;
            let plan = DeformPlan::new(
                params,
                x.shape4(),
                zx,
                w_info.shape4(),
                bytemuck::cast_slice(w),
                Some(bias),
                s_off,
                mask.is_some(),
                Requant {
                    multipliers: mult,
                    shifts: shift,
                    output_zero_point: zo,
                    act_min,
                    act_max,
                },
            )
            .map_err(kernel)?;
            shape_check(plan.output)?;
            let o = plan.output;
            let per_pixel = plan.params.offset_groups * plan.taps();
            if offsets.shape4() != Shape4::new(o.n, o.h, o.w, 2 * per_pixel) {
                return Err(fault(Fault::Shape));
            }
            if let Some(mk) = &mask {
                if mk.shape4() != Shape4::new(o.n, o.h, o.w, per_pixel) {
                    return Err(fault(Fault::Shape));
                }
            }
            Kind::Deform(plan)
        }
        Op::Softmax => {
            let x = typed_input(0, DType::I8, false)?;
            let (sx, _) = activation(&x).ok_or(fault(Fault::Quant))?;
            let want = if unsigned_softmax { 0 } else { -128 };
            if (so, zo) != (1.0 / 256.0, want) {
                return Err(fault(Fault::Quant));
            }
            let beta = f32::from_bits(word(p, 0) as u32);
            let depth = x.last_dim();
            let plan = SoftmaxPlan::new(
                x.elements().checked_div(depth).unwrap_or(0),
                depth,
                sx,
                beta,
            )
            .map_err(kernel)?;
            shape_check(x.shape4())?;
            Kind::Softmax(plan, unsigned_softmax)
        }
    };
    Ok(Bound {
        kind,
        inputs,
        input_count,
        output: out,
        second_output: second,
    })
}

/// `(scale, zero point)` of an int8 per-tensor tensor.
fn activation(t: &TensorInfo) -> Option<(f32, i32)> {
    if t.dtype != DType::I8 {
        return None;
    }
    t.per_tensor()
}

/// The bytes of a constant of the given type.
fn constant<'m>(m: &Model<'m>, t: &TensorInfo, dtype: DType) -> Option<&'m [u8]> {
    (t.storage == Storage::Constant && t.dtype == dtype).then(|| m.const_bytes(t))
}
