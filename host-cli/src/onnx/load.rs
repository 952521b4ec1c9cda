//! `ModelProto` bytes → [`Graph`]. Decoding is prost's; everything after it is validation: every
//! tensor's dims against its data, every name defined before it is read (topological order),
//! no value defined twice, model-local functions inlined. Any violation is an [`Error`]; no input
//! makes this code panic or allocate more than the file's own size (plus bounded bookkeeping).

use super::graph::{Attr, Dim, Graph, Node, ValueInfo};
use super::proto;
use super::Error;
use crate::tensor::{element_count, onnx_type_name, DType, Data, Tensor};
use prost::Message;
use std::collections::{HashMap, HashSet};

/// Oldest and newest `ai.onnx` opset the engine implements (every supported op was checked
/// against its schemas up to 28: 26–28 change only Cast and Range types and add an attribute,
/// which the attribute check rejects). Older opsets changed the signature
/// of too many ops (attributes that later became inputs) to accept silently.
pub const MIN_OPSET: i64 = 11;
pub const MAX_OPSET: i64 = 28;

/// Deepest nesting of model-local function calls that is inlined.
const MAX_FUNCTION_DEPTH: usize = 16;

/// Reads and validates a model file.
pub fn load_file(path: &std::path::Path) -> Result<Graph, Error> {
    let bytes = std::fs::read(path).map_err(|e| Error::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    load_bytes(&bytes)
}

/// Decodes and validates a serialized `ModelProto`.
pub fn load_bytes(bytes: &[u8]) -> Result<Graph, Error> {
    let model = proto::ModelProto::decode(bytes).map_err(|e| Error::Decode(e.to_string()))?;
    from_model(&model)
}

fn is_default_domain(d: &str) -> bool {
    d.is_empty() || d == "ai.onnx"
}

pub fn from_model(model: &proto::ModelProto) -> Result<Graph, Error> {
    let graph = model
        .graph
        .as_ref()
        .ok_or_else(|| Error::Model("the model has no graph".into()))?;
    let mut opset = None;
    for o in &model.opset_import {
        let domain = o.domain.clone().unwrap_or_default();
        if is_default_domain(&domain) {
            let v = o.version.unwrap_or(0);
            if !(MIN_OPSET..=MAX_OPSET).contains(&v) {
                return Err(Error::UnsupportedOpset { domain, version: v });
            }
            opset = Some(v);
        }
    }
    let opset = opset.ok_or_else(|| Error::Model("no ai.onnx opset_import".into()))?;

    let functions: HashMap<(String, String), &proto::FunctionProto> = model
        .functions
        .iter()
        .map(|f| {
            (
                (
                    f.domain.clone().unwrap_or_default(),
                    f.name.clone().unwrap_or_default(),
                ),
                f,
            )
        })
        .collect();

    let mut initializers = HashMap::new();
    for t in &graph.initializer {
        let name = t.name.clone().unwrap_or_default();
        if name.is_empty() {
            return Err(Error::Model("an initializer has no name".into()));
        }
        let tensor = tensor_from_proto(t)?;
        if initializers.insert(name.clone(), tensor).is_some() {
            return Err(Error::Model(format!(
                "initializer '{name}' is defined twice"
            )));
        }
    }
    if let Some(s) = graph.sparse_initializer.first() {
        let name = s
            .values
            .as_ref()
            .and_then(|v| v.name.clone())
            .unwrap_or_default();
        return Err(Error::UnsupportedTensor {
            name,
            detail: "sparse initializers".into(),
        });
    }

    let inputs = graph
        .input
        .iter()
        .map(value_info)
        .collect::<Result<Vec<_>, _>>()?
        .into_iter()
        .filter(|v| !initializers.contains_key(&v.name))
        .collect::<Vec<_>>();
    let outputs = graph
        .output
        .iter()
        .map(value_info)
        .collect::<Result<Vec<_>, _>>()?;

    let mut nodes = Vec::with_capacity(graph.node.len());
    for (i, n) in graph.node.iter().enumerate() {
        let node = node_from_proto(n, i)?;
        inline_into(&mut nodes, node, &functions, 0)?;
    }

    let g = Graph {
        name: graph.name.clone().unwrap_or_default(),
        opset,
        inputs,
        outputs,
        initializers,
        nodes,
    };
    check_topology(&g)?;
    Ok(g)
}

/// Every value read is defined earlier, every value is defined once, and outputs exist.
fn check_topology(g: &Graph) -> Result<(), Error> {
    let mut defined: HashSet<&str> = HashSet::new();
    for v in &g.inputs {
        if v.name.is_empty() || !defined.insert(&v.name) {
            return Err(Error::Model(format!(
                "graph input '{}' is empty or declared twice",
                v.name
            )));
        }
    }
    for k in g.initializers.keys() {
        defined.insert(k);
    }
    for n in &g.nodes {
        for i in n.inputs.iter().filter(|i| !i.is_empty()) {
            if !defined.contains(i.as_str()) {
                return Err(Error::Model(format!(
                    "node '{}' ({}) reads '{i}', which no earlier node, input or initializer defines (nodes must be in topological order)",
                    n.name, n.op
                )));
            }
        }
        for o in n.outputs.iter().filter(|o| !o.is_empty()) {
            if !defined.insert(o) {
                return Err(Error::Model(format!(
                    "node '{}' ({}) defines '{o}', which is already defined",
                    n.name, n.op
                )));
            }
        }
    }
    for o in &g.outputs {
        if !defined.contains(o.name.as_str()) {
            return Err(Error::Model(format!(
                "graph output '{}' is never defined",
                o.name
            )));
        }
    }
    Ok(())
}

fn value_info(v: &proto::ValueInfoProto) -> Result<ValueInfo, Error> {
    let name = v.name.clone().unwrap_or_default();
    let mut info = ValueInfo {
        name,
        dtype: None,
        shape: None,
    };
    if let Some(proto::type_proto::Value::TensorType(t)) =
        v.r#type.as_ref().and_then(|t| t.value.as_ref())
    {
        info.dtype = t.elem_type.and_then(DType::from_onnx);
        if let Some(s) = &t.shape {
            let mut dims = Vec::with_capacity(s.dim.len());
            for d in &s.dim {
                use proto::tensor_shape_proto::dimension::Value;
                dims.push(match &d.value {
                    Some(Value::DimValue(n)) if *n >= 0 => Dim::Fixed(*n as usize),
                    Some(Value::DimValue(n)) => {
                        return Err(Error::Model(format!(
                            "value '{}' declares dimension {n}",
                            info.name
                        )))
                    }
                    Some(Value::DimParam(p)) => Dim::Param(p.clone()),
                    None => Dim::Unknown,
                });
            }
            info.shape = Some(dims);
        }
    }
    Ok(info)
}

fn node_from_proto(n: &proto::NodeProto, index: usize) -> Result<Node, Error> {
    let op = n.op_type.clone().unwrap_or_default();
    if op.is_empty() {
        return Err(Error::Model(format!("node #{index} has no op_type")));
    }
    let name = match n.name.as_deref() {
        Some(s) if !s.is_empty() => s.to_string(),
        _ => format!("#{index}:{op}"),
    };
    let mut attrs = Vec::with_capacity(n.attribute.len());
    for a in &n.attribute {
        let an = a.name.clone().unwrap_or_default();
        if an.is_empty() {
            return Err(Error::Model(format!(
                "node '{name}' ({op}) has an attribute without a name"
            )));
        }
        if attrs.iter().any(|(x, _): &(String, Attr)| *x == an) {
            return Err(Error::Model(format!(
                "node '{name}' ({op}) has attribute '{an}' twice"
            )));
        }
        attrs.push((an, attr_from_proto(a, &name)?));
    }
    Ok(Node {
        name,
        op,
        domain: n.domain.clone().unwrap_or_default(),
        inputs: n.input.clone(),
        outputs: n.output.clone(),
        attrs,
    })
}

/// An attribute by its declared type, or (for writers that leave `type` unset) by the one field
/// that is present.
fn attr_from_proto(a: &proto::AttributeProto, node: &str) -> Result<Attr, Error> {
    use proto::attribute_proto::AttributeType as T;
    let ty = a.r#type.and_then(|t| T::try_from(t).ok());
    let string = |b: &[u8]| {
        String::from_utf8(b.to_vec()).map_err(|_| {
            Error::Model(format!(
                "node '{node}': attribute '{}' is not UTF-8",
                a.name.as_deref().unwrap_or("")
            ))
        })
    };
    Ok(match ty {
        Some(T::Float) => Attr::Float(a.f.unwrap_or(0.0)),
        Some(T::Int) => Attr::Int(a.i.unwrap_or(0)),
        Some(T::String) => Attr::String(string(a.s.as_deref().unwrap_or(&[]))?),
        Some(T::Tensor) => match &a.t {
            Some(t) => Attr::Tensor(tensor_from_proto(t)?),
            None => {
                return Err(Error::Model(format!(
                    "node '{node}': TENSOR attribute without a tensor"
                )))
            }
        },
        Some(T::Floats) => Attr::Floats(a.floats.clone()),
        Some(T::Ints) => Attr::Ints(a.ints.clone()),
        Some(T::Strings) => Attr::Strings(
            a.strings
                .iter()
                .map(|s| string(s))
                .collect::<Result<_, _>>()?,
        ),
        Some(T::Graph) | Some(T::Graphs) => Attr::Other("GRAPH"),
        Some(T::SparseTensor) | Some(T::SparseTensors) => Attr::Other("SPARSE_TENSOR"),
        Some(T::TypeProto) | Some(T::TypeProtos) => Attr::Other("TYPE_PROTO"),
        Some(T::Tensors) => Attr::Other("TENSORS"),
        Some(T::Undefined) | None => {
            if let Some(f) = a.f {
                Attr::Float(f)
            } else if let Some(i) = a.i {
                Attr::Int(i)
            } else if let Some(s) = &a.s {
                Attr::String(string(s)?)
            } else if let Some(t) = &a.t {
                Attr::Tensor(tensor_from_proto(t)?)
            } else if !a.floats.is_empty() {
                Attr::Floats(a.floats.clone())
            } else if !a.ints.is_empty() {
                Attr::Ints(a.ints.clone())
            } else {
                Attr::Other("UNDEFINED")
            }
        }
    })
}

/// Appends `node` to `out`, replacing a call of a model-local function by its body with values
/// renamed under the call's name and attribute references resolved from the call site.
fn inline_into(
    out: &mut Vec<Node>,
    node: Node,
    functions: &HashMap<(String, String), &proto::FunctionProto>,
    depth: usize,
) -> Result<(), Error> {
    let Some(f) = functions.get(&(node.domain.clone(), node.op.clone())) else {
        out.push(node);
        return Ok(());
    };
    if depth >= MAX_FUNCTION_DEPTH {
        return Err(Error::Model(format!(
            "function calls nest deeper than {MAX_FUNCTION_DEPTH} at node '{}'",
            node.name
        )));
    }
    let mut rename: HashMap<String, String> = HashMap::new();
    for (i, formal) in f.input.iter().enumerate() {
        rename.insert(
            formal.clone(),
            node.inputs.get(i).cloned().unwrap_or_default(),
        );
    }
    for (i, formal) in f.output.iter().enumerate() {
        rename.insert(
            formal.clone(),
            node.outputs.get(i).cloned().unwrap_or_default(),
        );
    }
    let attrs: HashMap<String, Attr> = node.attrs.iter().cloned().collect();
    let prefix = node.name.clone();
    for (j, inner) in f.node.iter().enumerate() {
        let mut n = node_from_proto(inner, j)?;
        n.name = format!("{prefix}/{}", n.name);
        let map = |s: &String| -> String {
            if s.is_empty() {
                return String::new();
            }
            rename
                .get(s)
                .cloned()
                .unwrap_or_else(|| format!("{prefix}/{s}"))
        };
        n.inputs = n.inputs.iter().map(map).collect();
        n.outputs = n.outputs.iter().map(map).collect();
        // Attribute references: `ref_attr_name` takes the caller's value or, if absent, the
        // attribute is dropped so the op's default applies.
        let mut resolved = Vec::new();
        for a in &inner.attribute {
            let an = a.name.clone().unwrap_or_default();
            match a.ref_attr_name.as_deref() {
                Some(r) if !r.is_empty() => {
                    if let Some(v) = attrs.get(r) {
                        resolved.push((an, v.clone()));
                    }
                }
                _ => {
                    if let Some((_, v)) = n.attrs.iter().find(|(x, _)| *x == an) {
                        resolved.push((an, v.clone()));
                    }
                }
            }
        }
        n.attrs = resolved;
        inline_into(out, n, functions, depth + 1)?;
    }
    Ok(())
}

/// A `TensorProto` → [`Tensor`]: dims checked for sign and overflow, the element count checked
/// against the data actually present, so nothing is allocated beyond the file's own bytes.
pub fn tensor_from_proto(t: &proto::TensorProto) -> Result<Tensor, Error> {
    let name = t.name.clone().unwrap_or_default();
    let bad = |detail: String| Error::InvalidTensor {
        name: name.clone(),
        detail,
    };
    let unsupported = |detail: String| Error::UnsupportedTensor {
        name: name.clone(),
        detail,
    };
    if t.data_location == Some(proto::tensor_proto::DataLocation::External as i32)
        || !t.external_data.is_empty()
    {
        return Err(unsupported(
            "external data (save the model with its weights inside)".into(),
        ));
    }
    if t.segment.is_some() {
        return Err(unsupported("segmented tensors".into()));
    }
    let code = t.data_type.unwrap_or(0);
    let dtype = DType::from_onnx(code)
        .ok_or_else(|| unsupported(format!("element type {}", onnx_type_name(code))))?;
    let mut shape = Vec::with_capacity(t.dims.len());
    for &d in &t.dims {
        if d < 0 {
            return Err(bad(format!("negative dimension {d}")));
        }
        shape.push(usize::try_from(d).map_err(|_| bad(format!("dimension {d} too large")))?);
    }
    let n = element_count(&shape).ok_or_else(|| bad("element count overflows".into()))?;
    let data = match &t.raw_data {
        Some(raw) if !raw.is_empty() || n == 0 => {
            let want = n
                .checked_mul(dtype.size())
                .ok_or_else(|| bad("byte size overflows".into()))?;
            if raw.len() != want {
                return Err(bad(format!(
                    "raw_data has {} bytes, the shape {:?} of {dtype} needs {want}",
                    raw.len(),
                    shape
                )));
            }
            data_from_le_bytes(dtype, raw)
        }
        _ => {
            let data = typed_fields(t, dtype);
            if data.len() != n {
                return Err(bad(format!(
                    "holds {} elements, the shape {:?} needs {n}",
                    data.len(),
                    shape
                )));
            }
            data
        }
    };
    Ok(Tensor { shape, data })
}

fn data_from_le_bytes(dtype: DType, raw: &[u8]) -> Data {
    macro_rules! le {
        ($t:ty, $n:expr) => {
            raw.chunks_exact($n)
                .map(|c| <$t>::from_le_bytes(c.try_into().expect("chunk size")))
                .collect()
        };
    }
    match dtype {
        DType::F32 => Data::F32(le!(f32, 4)),
        DType::F64 => Data::F64(le!(f64, 8)),
        DType::F16 => Data::F16(
            raw.chunks_exact(2)
                .map(|c| half::f16::from_bits(u16::from_le_bytes([c[0], c[1]])))
                .collect(),
        ),
        DType::BF16 => Data::BF16(
            raw.chunks_exact(2)
                .map(|c| half::bf16::from_bits(u16::from_le_bytes([c[0], c[1]])))
                .collect(),
        ),
        DType::I8 => Data::I8(raw.iter().map(|&b| b as i8).collect()),
        DType::U8 => Data::U8(raw.to_vec()),
        DType::Bool => Data::Bool(raw.iter().map(|&b| b != 0).collect()),
        DType::I16 => Data::I16(le!(i16, 2)),
        DType::U16 => Data::U16(le!(u16, 2)),
        DType::I32 => Data::I32(le!(i32, 4)),
        DType::U32 => Data::U32(le!(u32, 4)),
        DType::I64 => Data::I64(le!(i64, 8)),
        DType::U64 => Data::U64(le!(u64, 8)),
    }
}

/// The typed repeated fields, as the spec assigns them: small ints, bool and 16-bit floats
/// (as bit patterns) live in `int32_data`, u32/u64 in `uint64_data`.
fn typed_fields(t: &proto::TensorProto, dtype: DType) -> Data {
    let i32s = &t.int32_data;
    match dtype {
        DType::F32 => Data::F32(t.float_data.clone()),
        DType::F64 => Data::F64(t.double_data.clone()),
        DType::I64 => Data::I64(t.int64_data.clone()),
        DType::U64 => Data::U64(t.uint64_data.clone()),
        DType::U32 => Data::U32(t.uint64_data.iter().map(|&v| v as u32).collect()),
        DType::I32 => Data::I32(i32s.clone()),
        DType::I16 => Data::I16(i32s.iter().map(|&v| v as i16).collect()),
        DType::U16 => Data::U16(i32s.iter().map(|&v| v as u16).collect()),
        DType::I8 => Data::I8(i32s.iter().map(|&v| v as i8).collect()),
        DType::U8 => Data::U8(i32s.iter().map(|&v| v as u8).collect()),
        DType::Bool => Data::Bool(i32s.iter().map(|&v| v != 0).collect()),
        DType::F16 => Data::F16(
            i32s.iter()
                .map(|&v| half::f16::from_bits(v as u16))
                .collect(),
        ),
        DType::BF16 => Data::BF16(
            i32s.iter()
                .map(|&v| half::bf16::from_bits(v as u16))
                .collect(),
        ),
    }
}

/// A [`Tensor`] → `TensorProto` with little-endian `raw_data` (how onnx.numpy_helper writes).
pub fn tensor_to_proto(name: &str, t: &Tensor) -> proto::TensorProto {
    let mut raw = Vec::with_capacity(t.len() * t.dtype().size());
    match &t.data {
        Data::F32(v) => v
            .iter()
            .for_each(|x| raw.extend_from_slice(&x.to_le_bytes())),
        Data::F64(v) => v
            .iter()
            .for_each(|x| raw.extend_from_slice(&x.to_le_bytes())),
        Data::F16(v) => v
            .iter()
            .for_each(|x| raw.extend_from_slice(&x.to_bits().to_le_bytes())),
        Data::BF16(v) => v
            .iter()
            .for_each(|x| raw.extend_from_slice(&x.to_bits().to_le_bytes())),
        Data::I8(v) => v.iter().for_each(|x| raw.push(*x as u8)),
        Data::U8(v) => raw.extend_from_slice(v),
        Data::Bool(v) => v.iter().for_each(|x| raw.push(*x as u8)),
        Data::I16(v) => v
            .iter()
            .for_each(|x| raw.extend_from_slice(&x.to_le_bytes())),
        Data::U16(v) => v
            .iter()
            .for_each(|x| raw.extend_from_slice(&x.to_le_bytes())),
        Data::I32(v) => v
            .iter()
            .for_each(|x| raw.extend_from_slice(&x.to_le_bytes())),
        Data::U32(v) => v
            .iter()
            .for_each(|x| raw.extend_from_slice(&x.to_le_bytes())),
        Data::I64(v) => v
            .iter()
            .for_each(|x| raw.extend_from_slice(&x.to_le_bytes())),
        Data::U64(v) => v
            .iter()
            .for_each(|x| raw.extend_from_slice(&x.to_le_bytes())),
    }
    proto::TensorProto {
        dims: t.shape.iter().map(|&d| d as i64).collect(),
        data_type: Some(t.dtype().onnx_code()),
        name: Some(name.to_string()),
        raw_data: Some(raw),
        ..Default::default()
    }
}

/// Decodes one serialized `TensorProto` (a backend test's `input_K.pb`).
pub fn tensor_from_bytes(bytes: &[u8]) -> Result<(String, Tensor), Error> {
    let t = proto::TensorProto::decode(bytes).map_err(|e| Error::Decode(e.to_string()))?;
    let name = t.name.clone().unwrap_or_default();
    Ok((name, tensor_from_proto(&t)?))
}

/// Serializes a tensor as a `TensorProto`.
pub fn tensor_to_bytes(name: &str, t: &Tensor) -> Vec<u8> {
    tensor_to_proto(name, t).encode_to_vec()
}
