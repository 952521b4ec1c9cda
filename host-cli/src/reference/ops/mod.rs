//! One function per ONNX op, grouped by family. Each checks its attributes against the list it
//! implements (an unknown attribute is an error, not ignored), its input count and types, and
//! returns its outputs. Float math is f64 internally, rounded once to the output type.

mod conv;
mod elementwise;
mod grid_sample;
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
    "Add",
    "And",
    "AveragePool",
    "BatchNormalization",
    "Cast",
    "CastLike",
    "Ceil",
    "Clip",
    "Concat",
    "Constant",
    "ConstantOfShape",
    "Conv",
    "ConvTranspose",
    "Cos",
    "DeformConv",
    "Div",
    "Equal",
    "Erf",
    "Exp",
    "Expand",
    "Flatten",
    "Floor",
    "Gather",
    "Gelu",
    "Gemm",
    "GlobalAveragePool",
    "GlobalMaxPool",
    "Greater",
    "GreaterOrEqual",
    "GridSample",
    "HardSigmoid",
    "HardSwish",
    "Identity",
    "LayerNormalization",
    "LeakyRelu",
    "Less",
    "LessOrEqual",
    "Log",
    "LogSoftmax",
    "MatMul",
    "Max",
    "MaxPool",
    "Mean",
    "Min",
    "Mul",
    "Neg",
    "Not",
    "Or",
    "Pad",
    "Pow",
    "Range",
    "Reciprocal",
    "ReduceL2",
    "ReduceMax",
    "ReduceMean",
    "ReduceMin",
    "ReduceProd",
    "ReduceSum",
    "ReduceSumSquare",
    "Relu",
    "Reshape",
    "Resize",
    "Shape",
    "Sigmoid",
    "Sign",
    "Sin",
    "Size",
    "Slice",
    "Softmax",
    "Softplus",
    "Split",
    "Sqrt",
    "Squeeze",
    "Sub",
    "Sum",
    "Tanh",
    "Tile",
    "Transpose",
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
    if axis < -r || axis >= r.max(1) && !(rank == 0 && axis == 0) {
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
        "Gelu" | "LeakyRelu" | "HardSigmoid" | "HardSwish" => one(elementwise::unary(&cx)),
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
        // Reductions and pooling.
        "ReduceMean" | "ReduceSum" | "ReduceMax" | "ReduceMin" | "ReduceProd" | "ReduceL2"
        | "ReduceSumSquare" => one(reduce::reduce(&cx)),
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
