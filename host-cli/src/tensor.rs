//! Host tensors: a shape and one typed buffer. The f32 reference engine computes on these; the
//! ONNX reader fills them from `TensorProto`s.
//!
//! Data movement (transpose, slice, gather, concat, expand, pad) is written once, as an index map
//! applied by [`Data::gather`], so every element type moves the same way.

use std::fmt;

/// ONNX element types the host holds. Codes are `TensorProto.DataType`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DType {
    F32,
    F64,
    F16,
    BF16,
    I8,
    I16,
    I32,
    I64,
    U8,
    U16,
    U32,
    U64,
    Bool,
}

impl DType {
    pub fn from_onnx(code: i32) -> Option<DType> {
        Some(match code {
            1 => DType::F32,
            2 => DType::U8,
            3 => DType::I8,
            4 => DType::U16,
            5 => DType::I16,
            6 => DType::I32,
            7 => DType::I64,
            9 => DType::Bool,
            10 => DType::F16,
            11 => DType::F64,
            12 => DType::U32,
            13 => DType::U64,
            16 => DType::BF16,
            _ => return None,
        })
    }

    pub fn onnx_code(self) -> i32 {
        match self {
            DType::F32 => 1,
            DType::U8 => 2,
            DType::I8 => 3,
            DType::U16 => 4,
            DType::I16 => 5,
            DType::I32 => 6,
            DType::I64 => 7,
            DType::Bool => 9,
            DType::F16 => 10,
            DType::F64 => 11,
            DType::U32 => 12,
            DType::U64 => 13,
            DType::BF16 => 16,
        }
    }

    pub fn is_float(self) -> bool {
        matches!(self, DType::F32 | DType::F64 | DType::F16 | DType::BF16)
    }

    /// Bytes per element in `raw_data`.
    pub fn size(self) -> usize {
        match self {
            DType::I8 | DType::U8 | DType::Bool => 1,
            DType::F16 | DType::BF16 | DType::I16 | DType::U16 => 2,
            DType::F32 | DType::I32 | DType::U32 => 4,
            DType::F64 | DType::I64 | DType::U64 => 8,
        }
    }
}

/// ONNX type names, as the spec writes them.
pub fn onnx_type_name(code: i32) -> &'static str {
    match code {
        0 => "UNDEFINED",
        1 => "FLOAT",
        2 => "UINT8",
        3 => "INT8",
        4 => "UINT16",
        5 => "INT16",
        6 => "INT32",
        7 => "INT64",
        8 => "STRING",
        9 => "BOOL",
        10 => "FLOAT16",
        11 => "DOUBLE",
        12 => "UINT32",
        13 => "UINT64",
        14 => "COMPLEX64",
        15 => "COMPLEX128",
        16 => "BFLOAT16",
        17 => "FLOAT8E4M3FN",
        18 => "FLOAT8E4M3FNUZ",
        19 => "FLOAT8E5M2",
        20 => "FLOAT8E5M2FNUZ",
        21 => "UINT4",
        22 => "INT4",
        23 => "FLOAT4E2M1",
        24 => "FLOAT8E8M0",
        25 => "UINT2",
        26 => "INT2",
        _ => "unknown",
    }
}

impl fmt::Display for DType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(onnx_type_name(self.onnx_code()))
    }
}

/// One typed buffer. f16 and bf16 keep their bit patterns.
#[derive(Clone, Debug, PartialEq)]
pub enum Data {
    F32(Vec<f32>),
    F64(Vec<f64>),
    F16(Vec<half::f16>),
    BF16(Vec<half::bf16>),
    I8(Vec<i8>),
    I16(Vec<i16>),
    I32(Vec<i32>),
    I64(Vec<i64>),
    U8(Vec<u8>),
    U16(Vec<u16>),
    U32(Vec<u32>),
    U64(Vec<u64>),
    Bool(Vec<bool>),
}

/// Applies `$body` to the vector inside any variant, rebuilding the same variant.
macro_rules! map_same {
    ($data:expr, $v:ident => $body:expr) => {
        match $data {
            Data::F32($v) => Data::F32($body),
            Data::F64($v) => Data::F64($body),
            Data::F16($v) => Data::F16($body),
            Data::BF16($v) => Data::BF16($body),
            Data::I8($v) => Data::I8($body),
            Data::I16($v) => Data::I16($body),
            Data::I32($v) => Data::I32($body),
            Data::I64($v) => Data::I64($body),
            Data::U8($v) => Data::U8($body),
            Data::U16($v) => Data::U16($body),
            Data::U32($v) => Data::U32($body),
            Data::U64($v) => Data::U64($body),
            Data::Bool($v) => Data::Bool($body),
        }
    };
}

impl Data {
    pub fn dtype(&self) -> DType {
        match self {
            Data::F32(_) => DType::F32,
            Data::F64(_) => DType::F64,
            Data::F16(_) => DType::F16,
            Data::BF16(_) => DType::BF16,
            Data::I8(_) => DType::I8,
            Data::I16(_) => DType::I16,
            Data::I32(_) => DType::I32,
            Data::I64(_) => DType::I64,
            Data::U8(_) => DType::U8,
            Data::U16(_) => DType::U16,
            Data::U32(_) => DType::U32,
            Data::U64(_) => DType::U64,
            Data::Bool(_) => DType::Bool,
        }
    }

    pub fn len(&self) -> usize {
        match self {
            Data::F32(v) => v.len(),
            Data::F64(v) => v.len(),
            Data::F16(v) => v.len(),
            Data::BF16(v) => v.len(),
            Data::I8(v) => v.len(),
            Data::I16(v) => v.len(),
            Data::I32(v) => v.len(),
            Data::I64(v) => v.len(),
            Data::U8(v) => v.len(),
            Data::U16(v) => v.len(),
            Data::U32(v) => v.len(),
            Data::U64(v) => v.len(),
            Data::Bool(v) => v.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// A buffer of `n` zeros (false) of `dtype`.
    pub fn zeros(dtype: DType, n: usize) -> Data {
        Data::from_f64(dtype, &vec![0.0; n])
    }

    /// `out[i] = self[index[i]]`; the caller guarantees every index is in range (index maps are
    /// built from validated shapes).
    pub fn gather(&self, index: &[usize]) -> Data {
        map_same!(self, v => index.iter().map(|&i| v[i]).collect())
    }

    /// Like [`Data::gather`], with `None` reading `fill` (converted to this type).
    pub fn gather_or(&self, index: &[Option<usize>], fill: f64) -> Data {
        let fill = Data::from_f64(self.dtype(), &[fill]);
        match (self, &fill) {
            (Data::F32(v), Data::F32(f)) => Data::F32(pick(v, index, f[0])),
            (Data::F64(v), Data::F64(f)) => Data::F64(pick(v, index, f[0])),
            (Data::F16(v), Data::F16(f)) => Data::F16(pick(v, index, f[0])),
            (Data::BF16(v), Data::BF16(f)) => Data::BF16(pick(v, index, f[0])),
            (Data::I8(v), Data::I8(f)) => Data::I8(pick(v, index, f[0])),
            (Data::I16(v), Data::I16(f)) => Data::I16(pick(v, index, f[0])),
            (Data::I32(v), Data::I32(f)) => Data::I32(pick(v, index, f[0])),
            (Data::I64(v), Data::I64(f)) => Data::I64(pick(v, index, f[0])),
            (Data::U8(v), Data::U8(f)) => Data::U8(pick(v, index, f[0])),
            (Data::U16(v), Data::U16(f)) => Data::U16(pick(v, index, f[0])),
            (Data::U32(v), Data::U32(f)) => Data::U32(pick(v, index, f[0])),
            (Data::U64(v), Data::U64(f)) => Data::U64(pick(v, index, f[0])),
            (Data::Bool(v), Data::Bool(f)) => Data::Bool(pick(v, index, f[0])),
            _ => unreachable!("from_f64 keeps the dtype"),
        }
    }

    /// The buffers one after another; all must share this buffer's type (checked by the caller).
    pub fn concat(parts: &[&Data]) -> Option<Data> {
        let first = parts.first()?;
        let mut out = map_same!(first, v => Vec::with_capacity(v.len()));
        for p in parts {
            if p.dtype() != out.dtype() {
                return None;
            }
            match (&mut out, p) {
                (Data::F32(o), Data::F32(v)) => o.extend_from_slice(v),
                (Data::F64(o), Data::F64(v)) => o.extend_from_slice(v),
                (Data::F16(o), Data::F16(v)) => o.extend_from_slice(v),
                (Data::BF16(o), Data::BF16(v)) => o.extend_from_slice(v),
                (Data::I8(o), Data::I8(v)) => o.extend_from_slice(v),
                (Data::I16(o), Data::I16(v)) => o.extend_from_slice(v),
                (Data::I32(o), Data::I32(v)) => o.extend_from_slice(v),
                (Data::I64(o), Data::I64(v)) => o.extend_from_slice(v),
                (Data::U8(o), Data::U8(v)) => o.extend_from_slice(v),
                (Data::U16(o), Data::U16(v)) => o.extend_from_slice(v),
                (Data::U32(o), Data::U32(v)) => o.extend_from_slice(v),
                (Data::U64(o), Data::U64(v)) => o.extend_from_slice(v),
                (Data::Bool(o), Data::Bool(v)) => o.extend_from_slice(v),
                _ => return None,
            }
        }
        Some(out)
    }

    /// Every element as f64 (exact for all types but u64/i64 beyond 2^53).
    pub fn to_f64(&self) -> Vec<f64> {
        match self {
            Data::F32(v) => v.iter().map(|&x| x as f64).collect(),
            Data::F64(v) => v.clone(),
            Data::F16(v) => v.iter().map(|x| x.to_f64()).collect(),
            Data::BF16(v) => v.iter().map(|x| x.to_f64()).collect(),
            Data::I8(v) => v.iter().map(|&x| x as f64).collect(),
            Data::I16(v) => v.iter().map(|&x| x as f64).collect(),
            Data::I32(v) => v.iter().map(|&x| x as f64).collect(),
            Data::I64(v) => v.iter().map(|&x| x as f64).collect(),
            Data::U8(v) => v.iter().map(|&x| x as f64).collect(),
            Data::U16(v) => v.iter().map(|&x| x as f64).collect(),
            Data::U32(v) => v.iter().map(|&x| x as f64).collect(),
            Data::U64(v) => v.iter().map(|&x| x as f64).collect(),
            Data::Bool(v) => v.iter().map(|&x| x as u8 as f64).collect(),
        }
    }

    /// Integer view (floats truncate toward zero, as ONNX Cast does for in-range values).
    pub fn to_i64(&self) -> Vec<i64> {
        match self {
            Data::I64(v) => v.clone(),
            Data::U64(v) => v.iter().map(|&x| x as i64).collect(),
            other => other.to_f64().iter().map(|&x| x as i64).collect(),
        }
    }

    /// Converts f64 values to `dtype`: floats round to nearest, integers truncate toward zero
    /// and saturate (Rust `as`), bool is `x != 0`. ONNX leaves out-of-range float→int casts
    /// undefined; saturation is our documented choice.
    pub fn from_f64(dtype: DType, v: &[f64]) -> Data {
        match dtype {
            DType::F32 => Data::F32(v.iter().map(|&x| x as f32).collect()),
            DType::F64 => Data::F64(v.to_vec()),
            DType::F16 => Data::F16(v.iter().map(|&x| half::f16::from_f64(x)).collect()),
            DType::BF16 => Data::BF16(v.iter().map(|&x| half::bf16::from_f64(x)).collect()),
            DType::I8 => Data::I8(v.iter().map(|&x| x as i8).collect()),
            DType::I16 => Data::I16(v.iter().map(|&x| x as i16).collect()),
            DType::I32 => Data::I32(v.iter().map(|&x| x as i32).collect()),
            DType::I64 => Data::I64(v.iter().map(|&x| x as i64).collect()),
            DType::U8 => Data::U8(v.iter().map(|&x| x as u8).collect()),
            DType::U16 => Data::U16(v.iter().map(|&x| x as u16).collect()),
            DType::U32 => Data::U32(v.iter().map(|&x| x as u32).collect()),
            DType::U64 => Data::U64(v.iter().map(|&x| x as u64).collect()),
            DType::Bool => Data::Bool(v.iter().map(|&x| x != 0.0).collect()),
        }
    }

    /// Converts i64 values to `dtype` (integers wrap as two's complement, as ONNX Cast between
    /// integer types does).
    pub fn from_i64(dtype: DType, v: &[i64]) -> Data {
        match dtype {
            DType::I8 => Data::I8(v.iter().map(|&x| x as i8).collect()),
            DType::I16 => Data::I16(v.iter().map(|&x| x as i16).collect()),
            DType::I32 => Data::I32(v.iter().map(|&x| x as i32).collect()),
            DType::I64 => Data::I64(v.to_vec()),
            DType::U8 => Data::U8(v.iter().map(|&x| x as u8).collect()),
            DType::U16 => Data::U16(v.iter().map(|&x| x as u16).collect()),
            DType::U32 => Data::U32(v.iter().map(|&x| x as u32).collect()),
            DType::U64 => Data::U64(v.iter().map(|&x| x as u64).collect()),
            DType::Bool => Data::Bool(v.iter().map(|&x| x != 0).collect()),
            float => Data::from_f64(float, &v.iter().map(|&x| x as f64).collect::<Vec<_>>()),
        }
    }
}

fn pick<T: Copy>(v: &[T], index: &[Option<usize>], fill: T) -> Vec<T> {
    index.iter().map(|i| i.map_or(fill, |i| v[i])).collect()
}

/// A dense row-major tensor.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    pub shape: Vec<usize>,
    pub data: Data,
}

impl Tensor {
    /// A tensor from parts; `None` if the element count does not match the shape.
    pub fn new(shape: Vec<usize>, data: Data) -> Option<Tensor> {
        (element_count(&shape)? == data.len()).then_some(Tensor { shape, data })
    }

    pub fn f32(shape: Vec<usize>, v: Vec<f32>) -> Tensor {
        assert_eq!(element_count(&shape), Some(v.len()), "f32 tensor shape");
        Tensor {
            shape,
            data: Data::F32(v),
        }
    }

    pub fn i64(shape: Vec<usize>, v: Vec<i64>) -> Tensor {
        assert_eq!(element_count(&shape), Some(v.len()), "i64 tensor shape");
        Tensor {
            shape,
            data: Data::I64(v),
        }
    }

    pub fn scalar_f32(x: f32) -> Tensor {
        Tensor::f32(vec![], vec![x])
    }

    pub fn dtype(&self) -> DType {
        self.data.dtype()
    }

    pub fn len(&self) -> usize {
        self.data.len()
    }

    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    pub fn rank(&self) -> usize {
        self.shape.len()
    }

    /// The f32 buffer, if this is an f32 tensor.
    pub fn as_f32(&self) -> Option<&[f32]> {
        match &self.data {
            Data::F32(v) => Some(v),
            _ => None,
        }
    }
}

/// Product of the dims, `None` on overflow.
pub fn element_count(shape: &[usize]) -> Option<usize> {
    shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d))
}

/// Row-major strides of `shape`.
pub fn strides(shape: &[usize]) -> Vec<usize> {
    let mut s = vec![1; shape.len()];
    for i in (0..shape.len().saturating_sub(1)).rev() {
        s[i] = s[i + 1] * shape[i + 1];
    }
    s
}

/// Numpy-style broadcast of two shapes; `None` if incompatible.
pub fn broadcast_shapes(a: &[usize], b: &[usize]) -> Option<Vec<usize>> {
    let rank = a.len().max(b.len());
    let mut out = vec![0; rank];
    for i in 0..rank {
        let da = if i + a.len() >= rank {
            a[i + a.len() - rank]
        } else {
            1
        };
        let db = if i + b.len() >= rank {
            b[i + b.len() - rank]
        } else {
            1
        };
        out[i] = match (da, db) {
            (x, y) if x == y => x,
            (1, y) => y,
            (x, 1) => x,
            _ => return None,
        };
    }
    Some(out)
}

/// For each element of `out_shape`, the flat index into a tensor of `in_shape` that broadcasts
/// to it (`in_shape` right-aligned, dims of 1 repeat).
pub fn broadcast_index(in_shape: &[usize], out_shape: &[usize]) -> Vec<usize> {
    let rank = out_shape.len();
    let n = element_count(out_shape).unwrap_or(0);
    let in_strides = strides(in_shape);
    // Stride of each output axis in the input (0 where the input repeats).
    let mut step = vec![0usize; rank];
    for i in 0..in_shape.len() {
        let o = rank - in_shape.len() + i;
        if in_shape[i] != 1 {
            step[o] = in_strides[i];
        }
    }
    let mut index = Vec::with_capacity(n);
    let mut counter = vec![0usize; rank];
    let mut flat = 0usize;
    for _ in 0..n {
        index.push(flat);
        for ax in (0..rank).rev() {
            counter[ax] += 1;
            flat += step[ax];
            if counter[ax] < out_shape[ax] {
                break;
            }
            flat -= step[ax] * counter[ax];
            counter[ax] = 0;
        }
    }
    index
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn broadcast_index_repeats_unit_dims() {
        assert_eq!(broadcast_shapes(&[2, 1, 3], &[4, 1]), Some(vec![2, 4, 3]));
        assert_eq!(broadcast_shapes(&[2, 3], &[4]), None);
        let idx = broadcast_index(&[2, 1], &[2, 3]);
        assert_eq!(idx, vec![0, 0, 0, 1, 1, 1]);
        let idx = broadcast_index(&[3], &[2, 3]);
        assert_eq!(idx, vec![0, 1, 2, 0, 1, 2]);
        assert_eq!(broadcast_index(&[], &[2]), vec![0, 0]);
        assert!(broadcast_index(&[0, 3], &[0, 3]).is_empty());
    }

    #[test]
    fn casts_saturate_and_wrap_as_documented() {
        assert_eq!(
            Data::from_f64(DType::I8, &[300.0, -300.0, 1.9, -1.9]),
            Data::I8(vec![127, -128, 1, -1])
        );
        assert_eq!(
            Data::from_i64(DType::U8, &[256, -1]),
            Data::U8(vec![0, 255])
        );
    }
}
