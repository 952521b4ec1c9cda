//! The one error type of the core: small, `Copy`, with a hand-written `Display`.

use core::fmt;

/// Result alias used throughout the core.
pub type Result<T> = core::result::Result<T, Error>;

/// Everything a plan or an entry point can reject. Evaluation of a valid plan with correctly
/// sized buffers never fails.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Error {
    /// A tensor dimension is zero.
    ZeroDimension,
    /// An element count or byte size does not fit in `usize`/`i32`.
    SizeOverflow,
    /// Two shapes that must agree do not (e.g. conv input channels vs filter channels).
    ShapeMismatch,
    /// A data slice has a different length than its shape requires.
    BufferLength {
        /// Elements required by the shape.
        expected: usize,
        /// Elements provided.
        actual: usize,
    },
    /// The scratch buffer is smaller than the plan requires.
    ScratchTooSmall {
        /// Bytes required.
        needed: usize,
        /// Bytes provided.
        actual: usize,
    },
    /// A per-channel quantization array has the wrong length.
    QuantArrayLength {
        /// Entries required (output channels, or 1 for per-tensor).
        expected: usize,
        /// Entries provided.
        actual: usize,
    },
    /// A scale is zero, negative, NaN or infinite.
    InvalidScale,
    /// A zero point is outside the range of its integer type.
    InvalidZeroPoint,
    /// A requantization shift is outside -31..=30 or a multiplier is negative.
    InvalidMultiplier,
    /// The activation clamp is empty or outside the output type's range.
    InvalidActivationRange,
    /// Stride, dilation or kernel size is zero.
    InvalidStride,
    /// Groups do not divide the channel counts.
    InvalidGroups,
    /// Padding is so large that a kernel window covers no input at all, or the output is empty.
    InvalidPadding,
    /// The accumulation depth could overflow the i32 accumulator (see docs/quantization.md).
    AccumulationTooDeep,
    /// Broadcasting between two shapes is not possible.
    IncompatibleBroadcast,
    /// The output buffer's element type is not the one the plan was built for (int8 vs i16).
    OutputTypeMismatch,
    /// Too many inputs for a fixed-capacity op (e.g. concat).
    TooManyInputs,
    /// A lookup table or coordinate table buffer is too small.
    TableTooSmall {
        /// Entries required.
        needed: usize,
        /// Entries provided.
        actual: usize,
    },
    /// A coordinate (grid sample, resize) is NaN or infinite.
    NonFiniteCoordinate,
    /// A calibration matrix of one camera holds a NaN or an infinity.
    NonFiniteCalibration {
        /// Camera index (0-based, in the order the cameras were given).
        camera: usize,
        /// Which matrix.
        matrix: CalibMatrix,
    },
    /// A calibration matrix that must be inverted is singular (or too close to it).
    SingularCalibration {
        /// Camera index.
        camera: usize,
        /// Which matrix.
        matrix: CalibMatrix,
    },
    /// A BEV grid axis or the depth bins are not finite, have a step ≤ 0 or hold no cell.
    InvalidGridAxis(GridAxis),
    /// Entry `index` of a caller-supplied voxel-pool geometry table is out of range, or its
    /// intervals are not sorted, disjoint and inside the entry list.
    CorruptGeometryTable {
        /// Index of the first bad entry or interval.
        index: usize,
    },
}

/// The calibration matrices of one camera (for [`Error::NonFiniteCalibration`] and
/// [`Error::SingularCalibration`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CalibMatrix {
    /// The 3×3 intrinsics `K`.
    Intrinsics,
    /// The camera→LiDAR rotation.
    CameraToLidarRotation,
    /// The camera→LiDAR translation.
    CameraToLidarTranslation,
    /// The image-augmentation (resize / crop) 3×3 matrix.
    PostRotation,
    /// The image-augmentation translation.
    PostTranslation,
}

impl CalibMatrix {
    /// The name used in error messages (BEVFusion's tensor names).
    pub const fn name(self) -> &'static str {
        match self {
            CalibMatrix::Intrinsics => "intrinsics",
            CalibMatrix::CameraToLidarRotation => "camera2lidar rotation",
            CalibMatrix::CameraToLidarTranslation => "camera2lidar translation",
            CalibMatrix::PostRotation => "image-augmentation rotation (post_rots)",
            CalibMatrix::PostTranslation => "image-augmentation translation (post_trans)",
        }
    }
}

/// An axis of the BEV grid, or the depth bins (for [`Error::InvalidGridAxis`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GridAxis {
    /// BEV x (forward in nuScenes LiDAR coordinates).
    X,
    /// BEV y.
    Y,
    /// Height.
    Z,
    /// The camera depth bins.
    Depth,
}

impl GridAxis {
    /// Lower-case name for messages.
    pub const fn name(self) -> &'static str {
        match self {
            GridAxis::X => "x",
            GridAxis::Y => "y",
            GridAxis::Z => "z",
            GridAxis::Depth => "depth",
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Error::ZeroDimension => f.write_str("a tensor dimension is zero"),
            Error::SizeOverflow => f.write_str("tensor size overflows the index type"),
            Error::ShapeMismatch => f.write_str("tensor shapes do not agree"),
            Error::BufferLength { expected, actual } => {
                write!(f, "buffer holds {actual} elements, shape needs {expected}")
            }
            Error::ScratchTooSmall { needed, actual } => {
                write!(f, "scratch buffer is {actual} bytes, plan needs {needed}")
            }
            Error::QuantArrayLength { expected, actual } => write!(
                f,
                "quantization array has {actual} entries, expected {expected}"
            ),
            Error::InvalidScale => f.write_str("scale must be finite and > 0"),
            Error::InvalidZeroPoint => f.write_str("zero point outside the integer type's range"),
            Error::InvalidMultiplier => {
                f.write_str("requantization multiplier negative or shift outside -31..=30")
            }
            Error::InvalidActivationRange => {
                f.write_str("activation clamp empty or outside the output range")
            }
            Error::InvalidStride => f.write_str("stride, dilation and kernel size must be >= 1"),
            Error::InvalidGroups => f.write_str("groups must divide input and output channels"),
            Error::InvalidPadding => f.write_str("padding leaves an empty output or empty window"),
            Error::AccumulationTooDeep => {
                f.write_str("accumulation depth could overflow the i32 accumulator")
            }
            Error::IncompatibleBroadcast => f.write_str("shapes cannot be broadcast together"),
            Error::OutputTypeMismatch => {
                f.write_str("output element type differs from the plan's (int8 vs i16)")
            }
            Error::TooManyInputs => f.write_str("more inputs than the op's fixed capacity"),
            Error::TableTooSmall { needed, actual } => {
                write!(f, "table holds {actual} entries, plan needs {needed}")
            }
            Error::NonFiniteCoordinate => f.write_str("a sampling coordinate is NaN or infinite"),
            Error::NonFiniteCalibration { camera, matrix } => write!(
                f,
                "camera {camera}: the {} holds NaN or infinity",
                matrix.name()
            ),
            Error::SingularCalibration { camera, matrix } => write!(
                f,
                "camera {camera}: the {} is singular and cannot be inverted",
                matrix.name()
            ),
            Error::InvalidGridAxis(axis) => write!(
                f,
                "the {} bounds must be finite with step > 0 and hold at least one cell",
                axis.name()
            ),
            Error::CorruptGeometryTable { index } => write!(
                f,
                "voxel-pool geometry table is corrupt at entry or interval {index}"
            ),
        }
    }
}
