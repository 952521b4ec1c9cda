//! The host-side graph IR: what the reader makes of a `ModelProto`, what the reference engine
//! runs and what the passes rewrite. Plain owned data, no protobuf types.

use super::Error;
use crate::tensor::{DType, Tensor};
use std::collections::HashMap;

/// One dimension of a declared graph input or output.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Dim {
    Fixed(usize),
    /// A named free dimension (`dim_param`), e.g. a batch size.
    Param(String),
    /// Neither value nor name given.
    Unknown,
}

/// A declared graph input or output.
#[derive(Clone, Debug, PartialEq)]
pub struct ValueInfo {
    pub name: String,
    /// `None` when the type is not a tensor type this host knows.
    pub dtype: Option<DType>,
    /// `None` when the shape is not declared at all (any rank).
    pub shape: Option<Vec<Dim>>,
}

impl ValueInfo {
    /// The shape if every dim is fixed.
    pub fn static_shape(&self) -> Option<Vec<usize>> {
        self.shape
            .as_ref()?
            .iter()
            .map(|d| match d {
                Dim::Fixed(n) => Some(*n),
                _ => None,
            })
            .collect()
    }
}

/// A node attribute.
#[derive(Clone, Debug, PartialEq)]
pub enum Attr {
    Float(f32),
    Int(i64),
    String(String),
    Tensor(Tensor),
    Floats(Vec<f32>),
    Ints(Vec<i64>),
    Strings(Vec<String>),
    /// A kind of attribute that no supported op takes (graphs, sparse tensors, type protos);
    /// kept so that the op reports it by name.
    Other(&'static str),
}

impl Attr {
    pub fn kind(&self) -> &'static str {
        match self {
            Attr::Float(_) => "FLOAT",
            Attr::Int(_) => "INT",
            Attr::String(_) => "STRING",
            Attr::Tensor(_) => "TENSOR",
            Attr::Floats(_) => "FLOATS",
            Attr::Ints(_) => "INTS",
            Attr::Strings(_) => "STRINGS",
            Attr::Other(k) => k,
        }
    }
}

/// One node. An empty input name is an omitted optional input.
#[derive(Clone, Debug, PartialEq)]
pub struct Node {
    /// The node's name, or `#index:op` when the file gives none.
    pub name: String,
    pub op: String,
    pub domain: String,
    pub inputs: Vec<String>,
    pub outputs: Vec<String>,
    pub attrs: Vec<(String, Attr)>,
}

impl Node {
    pub fn attr(&self, name: &str) -> Option<&Attr> {
        self.attrs.iter().find(|(n, _)| n == name).map(|(_, a)| a)
    }

    pub fn op_error(&self, detail: impl Into<String>) -> Error {
        Error::Op {
            node: self.name.clone(),
            op: self.op.clone(),
            detail: detail.into(),
        }
    }

    pub fn invalid_attr(&self, attr: &str, detail: impl Into<String>) -> Error {
        Error::InvalidAttribute {
            node: self.name.clone(),
            op: self.op.clone(),
            attr: attr.into(),
            detail: detail.into(),
        }
    }

    pub fn unsupported_attr(&self, attr: &str, detail: impl Into<String>) -> Error {
        Error::UnsupportedAttribute {
            node: self.name.clone(),
            op: self.op.clone(),
            attr: attr.into(),
            detail: detail.into(),
        }
    }

    /// Errors on the first attribute not in `known` (an attribute we would otherwise ignore and
    /// so answer wrongly).
    pub fn check_attrs(&self, known: &[&str]) -> Result<(), Error> {
        match self
            .attrs
            .iter()
            .find(|(n, _)| !known.contains(&n.as_str()))
        {
            Some((n, a)) => Err(self.unsupported_attr(
                n,
                format!("not implemented for this op ({} attribute)", a.kind()),
            )),
            None => Ok(()),
        }
    }

    pub fn int(&self, name: &str, default: i64) -> Result<i64, Error> {
        match self.attr(name) {
            None => Ok(default),
            Some(Attr::Int(v)) => Ok(*v),
            Some(a) => Err(self.invalid_attr(name, format!("expected INT, got {}", a.kind()))),
        }
    }

    pub fn float(&self, name: &str, default: f32) -> Result<f32, Error> {
        match self.attr(name) {
            None => Ok(default),
            Some(Attr::Float(v)) => Ok(*v),
            Some(a) => Err(self.invalid_attr(name, format!("expected FLOAT, got {}", a.kind()))),
        }
    }

    pub fn string(&self, name: &str, default: &str) -> Result<String, Error> {
        match self.attr(name) {
            None => Ok(default.to_string()),
            Some(Attr::String(v)) => Ok(v.clone()),
            Some(a) => Err(self.invalid_attr(name, format!("expected STRING, got {}", a.kind()))),
        }
    }

    pub fn ints(&self, name: &str) -> Result<Option<Vec<i64>>, Error> {
        match self.attr(name) {
            None => Ok(None),
            Some(Attr::Ints(v)) => Ok(Some(v.clone())),
            Some(a) => Err(self.invalid_attr(name, format!("expected INTS, got {}", a.kind()))),
        }
    }

    pub fn floats(&self, name: &str) -> Result<Option<Vec<f32>>, Error> {
        match self.attr(name) {
            None => Ok(None),
            Some(Attr::Floats(v)) => Ok(Some(v.clone())),
            Some(a) => Err(self.invalid_attr(name, format!("expected FLOATS, got {}", a.kind()))),
        }
    }
}

/// A whole model: its declared interface, its constants and its nodes in topological order.
#[derive(Clone, Debug, PartialEq)]
pub struct Graph {
    pub name: String,
    /// Version of the default (`ai.onnx`) opset.
    pub opset: i64,
    /// Graph inputs that are not initializers (what a caller feeds).
    pub inputs: Vec<ValueInfo>,
    pub outputs: Vec<ValueInfo>,
    pub initializers: HashMap<String, Tensor>,
    pub nodes: Vec<Node>,
}

impl Graph {
    /// How many nodes read each value (graph outputs count as one more reader).
    pub fn use_counts(&self) -> HashMap<&str, usize> {
        let mut uses: HashMap<&str, usize> = HashMap::new();
        for n in &self.nodes {
            for i in n.inputs.iter().filter(|i| !i.is_empty()) {
                *uses.entry(i.as_str()).or_default() += 1;
            }
        }
        for o in &self.outputs {
            *uses.entry(o.name.as_str()).or_default() += 1;
        }
        uses
    }
}
