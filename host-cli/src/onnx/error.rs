//! The one error type of the ONNX reader and the f32 reference engine. Every variant names where
//! the problem is (file, node, op, attribute) so a user can find it in Netron.

use std::fmt;

#[derive(Clone, Debug, PartialEq)]
pub enum Error {
    /// The bytes are not a valid protobuf `ModelProto` (truncated, flipped, not ONNX).
    Decode(String),
    /// Reading a file failed.
    Io { path: String, message: String },
    /// The model is well-formed protobuf but not a valid ONNX graph.
    Model(String),
    /// An opset this reader does not implement.
    UnsupportedOpset { domain: String, version: i64 },
    /// An op this engine does not implement.
    UnsupportedOp {
        node: String,
        op: String,
        domain: String,
    },
    /// An attribute, or an attribute value, this engine does not implement.
    UnsupportedAttribute {
        node: String,
        op: String,
        attr: String,
        detail: String,
    },
    /// An attribute that the op defines, with a value the spec does not allow.
    InvalidAttribute {
        node: String,
        op: String,
        attr: String,
        detail: String,
    },
    /// A tensor that cannot be read (bad dims, data length, external data, unknown type).
    InvalidTensor { name: String, detail: String },
    /// A tensor in a form this reader does not implement (element type, external data, sparse).
    UnsupportedTensor { name: String, detail: String },
    /// An op's inputs do not fit together (shapes, types, counts, indices).
    Op {
        node: String,
        op: String,
        detail: String,
    },
    /// A graph input that the caller did not give or gave with the wrong type or shape.
    Input { name: String, detail: String },
    /// The values alive after `node` would hold more bytes than the engine's memory limit
    /// (`reference::set_memory_limit`, `--max-memory`).
    Memory {
        node: String,
        op: String,
        live_bytes: usize,
        limit: usize,
    },
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Decode(m) => write!(f, "not a valid ONNX model: {m}"),
            Error::Io { path, message } => write!(f, "{path}: {message}"),
            Error::Model(m) => write!(f, "invalid ONNX graph: {m}"),
            Error::UnsupportedOpset { domain, version } => {
                let d = if domain.is_empty() { "ai.onnx" } else { domain };
                write!(f, "unsupported opset {d} version {version}")
            }
            Error::UnsupportedOp { node, op, domain } => {
                if domain.is_empty() {
                    write!(f, "node '{node}': unsupported op {op}")
                } else {
                    write!(f, "node '{node}': unsupported op {domain}::{op}")
                }
            }
            Error::UnsupportedAttribute {
                node,
                op,
                attr,
                detail,
            } => write!(
                f,
                "node '{node}' ({op}): unsupported attribute {attr}: {detail}"
            ),
            Error::InvalidAttribute {
                node,
                op,
                attr,
                detail,
            } => write!(
                f,
                "node '{node}' ({op}): invalid attribute {attr}: {detail}"
            ),
            Error::InvalidTensor { name, detail } => write!(f, "tensor '{name}': {detail}"),
            Error::UnsupportedTensor { name, detail } => {
                write!(f, "tensor '{name}': unsupported: {detail}")
            }
            Error::Op { node, op, detail } => write!(f, "node '{node}' ({op}): {detail}"),
            Error::Input { name, detail } => write!(f, "graph input '{name}': {detail}"),
            Error::Memory {
                node,
                op,
                live_bytes,
                limit,
            } => write!(
                f,
                "node '{node}' ({op}): the values alive would take {live_bytes} bytes, past the \
                 reference engine's limit of {limit} bytes (--max-memory)"
            ),
        }
    }
}

impl Error {
    /// True when the model is valid ONNX that this engine does not implement (as opposed to a
    /// broken model or a wrong answer).
    pub fn is_unsupported(&self) -> bool {
        matches!(
            self,
            Error::UnsupportedOp { .. }
                | Error::UnsupportedAttribute { .. }
                | Error::UnsupportedOpset { .. }
                | Error::UnsupportedTensor { .. }
        )
    }
}

impl std::error::Error for Error {}
