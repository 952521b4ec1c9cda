//! One function per ONNX op, grouped by family. Each checks its attributes against the list it
//! implements (an unknown attribute is an error, not ignored), its input count and types, and
//! returns its outputs. Float math is f64 internally, rounded once to the output type.

mod conv;
mod einsum;
mod elementwise;
pub mod gemm;
mod grid_sample;
mod indexing;
mod matmul;
mod norm;
mod pool;
mod reduce;
mod resize;
mod shape;

use crate::onnx::{Error, Node};
use crate::tensor::{DType, Data, Tensor};

/// Every op type this engine runs (the `ai.onnx` domain).
pub const SUPPORTED_OPS: &[&str] = &[
    "Abs",
    "Acos",
    "Acosh",
    "Add",
    "And",
    "ArgMax",
    "ArgMin",
    "Asin",
    "Asinh",
    "Atan",
    "Atanh",
    "AveragePool",
    "BatchNormalization",
    "Cast",
    "CastLike",
    "Ceil",
    "Celu",
    "Clip",
    "Concat",
    "Constant",
    "ConstantOfShape",
    "Conv",
    "ConvTranspose",
    "Cos",
    "Cosh",
    "CumSum",
    "DeformConv",
    "DepthToSpace",
    "Div",
    "Dropout",
    "Einsum",
    "Elu",
    "Equal",
    "Erf",
    "Exp",
    "Expand",
    "EyeLike",
    "Flatten",
    "Floor",
    "Gather",
    "GatherElements",
    "GatherND",
    "Gelu",
    "Gemm",
    "GlobalAveragePool",
    "GlobalMaxPool",
    "Greater",
    "GreaterOrEqual",
    "GridSample",
    "GroupNormalization",
    "HardSigmoid",
    "HardSwish",
    "Hardmax",
    "Identity",
    "InstanceNormalization",
    "IsInf",
    "IsNaN",
    "LayerNormalization",
    "LeakyRelu",
    "Less",
    "LessOrEqual",
    "Log",
    "LogSoftmax",
    "LpNormalization",
    "MatMul",
    "Max",
    "MaxPool",
    "Mean",
    "MeanVarianceNormalization",
    "Min",
    "Mish",
    "Mod",
    "Mul",
    "Neg",
    "NonZero",
    "Not",
    "OneHot",
    "Or",
    "PRelu",
    "Pad",
    "Pow",
    "Range",
    "Reciprocal",
    "ReduceL1",
    "ReduceL2",
    "ReduceLogSum",
    "ReduceLogSumExp",
    "ReduceMax",
    "ReduceMean",
    "ReduceMin",
    "ReduceProd",
    "ReduceSum",
    "ReduceSumSquare",
    "Relu",
    "Reshape",
    "Resize",
    "Round",
    "ScatterElements",
    "ScatterND",
    "Selu",
    "Shape",
    "Shrink",
    "Sigmoid",
    "Sign",
    "Sin",
    "Sinh",
    "Size",
    "Slice",
    "Softmax",
    "Softplus",
    "Softsign",
    "SpaceToDepth",
    "Split",
    "Sqrt",
    "Squeeze",
    "Sub",
    "Sum",
    "Tan",
    "Tanh",
    "ThresholdedRelu",
    "Tile",
    "TopK",
    "Transpose",
    "Trilu",
    "Unsqueeze",
    "Where",
    "Xor",
];

/// The inputs of one node as the op sees them.
pub struct Ctx<'a> {
    pub node: &'a Node,
    pub opset: i64,
    pub inputs: &'a [Option<&'a Tensor>],
}

impl<'a> Ctx<'a> {
    /// Required input `i`.
    pub fn input(&self, i: usize) -> Result<&'a Tensor, Error> {
        self.inputs
            .get(i)
            .copied()
            .flatten()
            .ok_or_else(|| self.node.op_error(format!("input {i} is required")))
    }

    /// Optional input `i` (absent or empty name).
    pub fn opt(&self, i: usize) -> Option<&'a Tensor> {
        self.inputs.get(i).copied().flatten()
    }

    pub fn err(&self, detail: impl Into<String>) -> Error {
        self.node.op_error(detail)
    }

    /// Input `i` as f64 values; errors unless it is a float tensor.
    pub fn floats(&self, i: usize) -> Result<Vec<f64>, Error> {
        let t = self.input(i)?;
        if !t.dtype().is_float() {
            return Err(self.err(format!(
                "input {i} must be a float tensor, is {}",
                t.dtype()
            )));
        }
        Ok(t.data.to_f64())
    }

    /// Input `i` as a list of integers (a shape, axes, pads…); must be an integer tensor of
    /// rank ≤ 1.
    pub fn int_list(&self, i: usize) -> Result<Vec<i64>, Error> {
        let t = self.input(i)?;
        if !matches!(t.dtype(), DType::I64 | DType::I32) || t.rank() > 1 {
            return Err(self.err(format!(
                "input {i} must be a 1-D int64 or int32 tensor, is {} of shape {:?}",
                t.dtype(),
                t.shape
            )));
        }
        Ok(t.data.to_i64())
    }

    pub fn count(&self, min: usize, max: usize) -> Result<(), Error> {
        let n = self.inputs.len();
        if n < min || n > max {
            return Err(self.err(format!("takes {min}..={max} inputs, has {n}")));
        }
        Ok(())
    }
}

/// Maps a possibly negative axis into `0..rank`.
pub fn norm_axis(node: &Node, axis: i64, rank: usize) -> Result<usize, Error> {
    let r = rank as i64;
    if axis < -r || axis >= r {
        return Err(node.op_error(format!("axis {axis} out of range for rank {rank}")));
    }
    Ok(if axis < 0 {
        (axis + r) as usize
    } else {
        axis as usize
    })
}

/// A float tensor of `dtype` from f64 values.
pub fn float_tensor(dtype: DType, shape: Vec<usize>, v: &[f64]) -> Tensor {
    Tensor {
        shape,
        data: Data::from_f64(dtype, v),
    }
}

/// Runs one node.
pub fn run(node: &Node, opset: i64, inputs: &[Option<&Tensor>]) -> Result<Vec<Tensor>, Error> {
    if !(node.domain.is_empty() || node.domain == "ai.onnx") {
        return Err(Error::UnsupportedOp {
            node: node.name.clone(),
            op: node.op.clone(),
            domain: node.domain.clone(),
        });
    }
    let cx = Ctx {
        node,
        opset,
        inputs,
    };
    let one = |t: Result<Tensor, Error>| t.map(|t| vec![t]);
    match node.op.as_str() {
        // Element-wise.
        "Abs" | "Ceil" | "Cos" | "Erf" | "Exp" | "Floor" | "Log" | "Neg" | "Reciprocal"
        | "Relu" | "Sigmoid" | "Sign" | "Sin" | "Softplus" | "Sqrt" | "Tanh" => {
            one(elementwise::unary(&cx))
        }
        "Gelu" | "LeakyRelu" | "HardSigmoid" | "HardSwish" | "Sinh" | "Cosh" | "Tan" | "Asin"
        | "Acos" | "Atan" | "Asinh" | "Acosh" | "Atanh" | "Round" | "Softsign" | "Mish" | "Elu"
        | "Celu" | "Selu" | "ThresholdedRelu" | "Shrink" | "IsNaN" | "IsInf" => {
            one(elementwise::unary(&cx))
        }
        "PRelu" => one(elementwise::prelu(&cx)),
        "Mod" => one(elementwise::modulo(&cx)),
        "Einsum" => one(einsum::einsum(&cx)),
        "Add" | "Sub" | "Mul" | "Div" | "Pow" => one(elementwise::arithmetic(&cx)),
        "Max" | "Min" | "Sum" | "Mean" => one(elementwise::variadic(&cx)),
        "Equal" | "Less" | "LessOrEqual" | "Greater" | "GreaterOrEqual" => {
            one(elementwise::compare(&cx))
        }
        "And" | "Or" | "Xor" | "Not" => one(elementwise::logical(&cx)),
        "Where" => one(elementwise::where_(&cx)),
        "Clip" => one(elementwise::clip(&cx)),
        // Linear algebra and convolution.
        "Conv" => one(conv::conv(&cx)),
        "ConvTranspose" => one(conv::conv_transpose(&cx)),
        "DeformConv" => one(conv::deform_conv(&cx)),
        "Gemm" => one(matmul::gemm(&cx)),
        "MatMul" => one(matmul::matmul(&cx)),
        // Normalization.
        "BatchNormalization" => norm::batch_norm(&cx),
        "LayerNormalization" => norm::layer_norm(&cx),
        "Softmax" | "LogSoftmax" => one(norm::softmax(&cx)),
        "InstanceNormalization" => one(norm::instance_norm(&cx)),
        "GroupNormalization" => one(norm::group_norm(&cx)),
        "MeanVarianceNormalization" => one(norm::mean_variance_norm(&cx)),
        "LpNormalization" => one(norm::lp_norm(&cx)),
        "Hardmax" => one(norm::hardmax(&cx)),
        // Reductions and pooling.
        "ReduceMean" | "ReduceSum" | "ReduceMax" | "ReduceMin" | "ReduceProd" | "ReduceL2"
        | "ReduceSumSquare" | "ReduceL1" | "ReduceLogSum" | "ReduceLogSumExp" => {
            one(reduce::reduce(&cx))
        }
        // Indexing.
        "ArgMax" | "ArgMin" => one(indexing::arg_extreme(&cx)),
        "TopK" => indexing::topk(&cx),
        "CumSum" => one(indexing::cumsum(&cx)),
        "Trilu" => one(indexing::trilu(&cx)),
        "OneHot" => one(indexing::one_hot(&cx)),
        "EyeLike" => one(indexing::eye_like(&cx)),
        "NonZero" => one(indexing::non_zero(&cx)),
        "Dropout" => indexing::dropout(&cx),
        "DepthToSpace" | "SpaceToDepth" => one(indexing::depth_space(&cx)),
        "GatherElements" => one(indexing::gather_elements(&cx)),
        "GatherND" => one(indexing::gather_nd(&cx)),
        "ScatterND" => one(indexing::scatter_nd(&cx)),
        "ScatterElements" => one(indexing::scatter_elements(&cx)),
        "MaxPool" | "AveragePool" => pool::pool(&cx),
        "GlobalAveragePool" | "GlobalMaxPool" => one(pool::global_pool(&cx)),
        // Resampling.
        "Resize" => one(resize::resize(&cx)),
        "GridSample" => one(grid_sample::grid_sample(&cx)),
        // Shapes and data movement.
        "Cast" => one(shape::cast(&cx)),
        "CastLike" => one(shape::cast_like(&cx)),
        "Concat" => one(shape::concat(&cx)),
        "Constant" => one(shape::constant(&cx)),
        "ConstantOfShape" => one(shape::constant_of_shape(&cx)),
        "Expand" => one(shape::expand(&cx)),
        "Flatten" => one(shape::flatten(&cx)),
        "Gather" => one(shape::gather(&cx)),
        "Identity" => one(shape::identity(&cx)),
        "Pad" => one(shape::pad(&cx)),
        "Range" => one(shape::range(&cx)),
        "Reshape" => one(shape::reshape(&cx)),
        "Shape" => one(shape::shape(&cx)),
        "Size" => one(shape::size(&cx)),
        "Slice" => one(shape::slice(&cx)),
        "Split" => shape::split(&cx),
        "Squeeze" => one(shape::squeeze(&cx)),
        "Tile" => one(shape::tile(&cx)),
        "Transpose" => one(shape::transpose(&cx)),
        "Unsqueeze" => one(shape::unsqueeze(&cx)),
        _ => Err(Error::UnsupportedOp {
            node: node.name.clone(),
            op: node.op.clone(),
            domain: node.domain.clone(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bare(op: &str) -> Node {
        Node {
            name: "n".into(),
            op: op.into(),
            domain: String::new(),
            inputs: vec![],
            outputs: vec!["y".into()],
            attrs: vec![],
        }
    }

    #[test]
    fn the_supported_list_is_exactly_what_dispatches() {
        let mut sorted = SUPPORTED_OPS.to_vec();
        sorted.sort();
        sorted.dedup();
        assert_eq!(sorted, SUPPORTED_OPS, "sorted, no duplicates");
        for op in SUPPORTED_OPS {
            assert!(op.chars().all(|c| c.is_ascii_alphanumeric()), "{op}");
            // Without inputs every op fails, but never as an unknown op.
            let r = run(&bare(op), 19, &[]);
            assert!(
                !matches!(r, Err(Error::UnsupportedOp { .. })),
                "{op}: {r:?}"
            );
        }
        for op in ["Loop", "If", "NonMaxSuppression", "QuantizeLinear", "Foo"] {
            assert!(matches!(
                run(&bare(op), 19, &[]),
                Err(Error::UnsupportedOp { .. })
            ));
        }
    }
}
