//! What a model file or an interpreter can reject: small, `Copy`, with a hand-written `Display`.

use core::fmt;

/// What is wrong with one tensor or node record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// Unknown element type, or one the op does not take.
    DType,
    /// Rank outside 1..=4, or not the op's.
    Rank,
    /// Unknown storage, or constant where the op needs an arena tensor (or the reverse).
    Storage,
    /// Quantization missing, invalid or not the op's.
    Quant,
    /// Data outside its section or the arena.
    Bounds,
    /// Offset not 16-byte aligned.
    Alignment,
    /// Byte length differs from the shape's.
    Size,
    /// A zero dimension, unused dimensions not 1, or a shape that disagrees along an edge.
    Shape,
    /// Unknown op code.
    Op,
    /// Wrong number of inputs or outputs for the op.
    Arity,
    /// Parameters out of range, or reserved fields not zero.
    Params,
    /// A tensor id past the tensor table.
    TensorId,
    /// An input read before any node writes it (the nodes are not in topological order).
    Order,
    /// A tensor written twice, or a graph input or constant written.
    Redefined,
}

impl Fault {
    fn describe(self) -> &'static str {
        match self {
            Fault::DType => "element type invalid for the op",
            Fault::Rank => "rank invalid for the op",
            Fault::Storage => "storage invalid (constant vs arena)",
            Fault::Quant => "quantization missing or invalid",
            Fault::Bounds => "data outside its section or the arena",
            Fault::Alignment => "offset not 16-byte aligned",
            Fault::Size => "byte length does not match the shape",
            Fault::Shape => "shape invalid or inconsistent along an edge",
            Fault::Op => "unknown op",
            Fault::Arity => "wrong number of inputs or outputs",
            Fault::Params => "parameters out of range",
            Fault::TensorId => "tensor id out of range",
            Fault::Order => "input read before it is written (not topological)",
            Fault::Redefined => "tensor written twice, or a graph input / constant written",
        }
    }
}

/// Everything `Model::parse` and the interpreter can reject. A model that parses runs every
/// node without error on any input bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum ModelError {
    /// The model bytes do not start on a 16-byte boundary (constants are read in place).
    Misaligned,
    /// Fewer bytes than the header or its `file_len` says.
    Truncated {
        /// Bytes needed.
        needed: usize,
        /// Bytes given.
        actual: usize,
    },
    /// Not an `.xam` file.
    BadMagic,
    /// A version this reader does not know.
    UnsupportedVersion {
        /// Major.
        major: u16,
        /// Minor.
        minor: u16,
    },
    /// The CRC-32 of the payload does not match.
    Checksum {
        /// CRC in the header.
        stored: u32,
        /// CRC of the bytes.
        computed: u32,
    },
    /// A header field is out of range (counts, arena or scratch layout, reserved bits).
    Header,
    /// A section lies outside the file, is misaligned, overlaps another or has the wrong length.
    Section {
        /// Section index (docs/model-format.md).
        section: u8,
    },
    /// A tensor record is invalid.
    Tensor {
        /// Tensor id.
        tensor: u16,
        /// What.
        fault: Fault,
    },
    /// A node record is invalid.
    Node {
        /// Node index.
        node: u16,
        /// What.
        fault: Fault,
    },
    /// A graph input or output entry is invalid.
    GraphIo {
        /// Position in the graph-io list (inputs first).
        index: u16,
    },
    /// The op's kernel plan rejected the node's shapes, quantization or parameters.
    Kernel {
        /// Node index.
        node: u16,
        /// The kernel's error.
        error: crate::Error,
    },
    /// Two tensors that are live at the same time share arena bytes (or one overlaps the
    /// scratch, `b == u16::MAX`).
    Overlap {
        /// First tensor.
        a: u16,
        /// Second tensor.
        b: u16,
    },
    /// The node's kernel needs more scratch than the model reserves.
    ScratchTooSmall {
        /// Node index.
        node: u16,
        /// Bytes needed.
        needed: usize,
    },
    /// The arena is smaller than the memory plan.
    ArenaTooSmall {
        /// Bytes needed.
        needed: usize,
        /// Bytes given.
        actual: usize,
    },
    /// The arena does not start on a 16-byte boundary.
    ArenaMisaligned,
    /// An input or output index past the graph's.
    NoSuchTensor {
        /// The index asked for.
        index: usize,
    },
    /// Big-endian targets cannot read the constants in place.
    BigEndian,
}

impl fmt::Display for ModelError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            ModelError::Misaligned => f.write_str("model bytes must start on a 16-byte boundary"),
            ModelError::Truncated { needed, actual } => {
                write!(f, "model truncated: {actual} bytes, needs {needed}")
            }
            ModelError::BadMagic => f.write_str("not an .xam model (bad magic)"),
            ModelError::UnsupportedVersion { major, minor } => {
                write!(f, "unsupported .xam version {major}.{minor}")
            }
            ModelError::Checksum { stored, computed } => write!(
                f,
                "model corrupt: CRC-32 {computed:08x}, header says {stored:08x}"
            ),
            ModelError::Header => f.write_str("header field out of range"),
            ModelError::Section { section } => {
                write!(
                    f,
                    "section {section} out of bounds, misaligned or overlapping"
                )
            }
            ModelError::Tensor { tensor, fault } => {
                write!(f, "tensor {tensor}: {}", fault.describe())
            }
            ModelError::Node { node, fault } => write!(f, "node {node}: {}", fault.describe()),
            ModelError::GraphIo { index } => write!(f, "graph input/output entry {index} invalid"),
            ModelError::Kernel { node, error } => write!(f, "node {node}: {error}"),
            ModelError::Overlap { a, b } if b == u16::MAX => {
                write!(f, "memory plan: tensor {a} overlaps the scratch")
            }
            ModelError::Overlap { a, b } => {
                write!(f, "memory plan: live tensors {a} and {b} overlap")
            }
            ModelError::ScratchTooSmall { node, needed } => {
                write!(
                    f,
                    "node {node} needs {needed} scratch bytes, more than reserved"
                )
            }
            ModelError::ArenaTooSmall { needed, actual } => {
                write!(f, "arena is {actual} bytes, the model needs {needed}")
            }
            ModelError::ArenaMisaligned => f.write_str("arena must start on a 16-byte boundary"),
            ModelError::NoSuchTensor { index } => write!(f, "no graph input/output {index}"),
            ModelError::BigEndian => f.write_str("big-endian targets are not supported"),
        }
    }
}
