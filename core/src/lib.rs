//! `xalign-core`: the int8 inference core of xalign.
//!
//! `no_std`, no `alloc`: every kernel takes caller-provided slices, plans check shapes and
//! quantization once, and evaluation allocates nothing. See `docs/quantization.md` for the number
//! formats and rounding rules, and `docs/architecture.md` for the architecture.
//!
//! Every kernel family lives in `kernels/<op>/`: `mod.rs` is the plan and the public entry,
//! `reference.rs` the plain scalar specification, `simd.rs` the `wide` fast path, bit-identical to
//! the reference. The `force-scalar` feature routes every public `eval` to the reference. Builds
//! with AVX-512 VNNI or AVX-VNNI enabled add `kernels/conv/vnni.rs`, with AVX-512 VNNI also
//! `kernels/deform/vnni.rs`, `kernels/voxel_pool/vnni.rs`, `kernels/pillars/vnni.rs` and
//! `kernels/attention/vnni.rs`,
//! with AVX-512 F `kernels/softmax/avx512.rs` and `kernels/elementwise/avx512.rs`, with AVX-512
//! VBMI `kernels/concat/avx512.rs`, bit-identical as well; AVX-512 VNNI builds also carry
//! `kernels/conv/depthwise512.rs` and the Intel AMX paths `kernels/conv/amx.rs`,
//! `kernels/deform/amx.rs` and `kernels/attention/amx.rs`, off until the integrator switches
//! them on ([`kernels::conv::amx::enable`], after the OS granted the tile state).
#![cfg_attr(not(test), no_std)]
// `unsafe` is denied everywhere except the `vnni.rs` files of `kernels/conv`, `kernels/deform`,
// `kernels/voxel_pool`, `kernels/pillars` and `kernels/attention` (x86 vector loads, stores and
// gathers, and the
// calls into `#[target_feature]` code), `kernels/softmax/avx512.rs` (the calls into
// `#[target_feature]` code and the exponential table's bounded gather) and
// `kernels/elementwise/avx512.rs` and `kernels/concat/avx512.rs` (the calls into
// `#[target_feature]` code), `kernels/conv/depthwise512.rs` (the call into its
// `#[target_feature]` code), the three `amx.rs` files of `kernels/conv`, `kernels/deform` and
// `kernels/attention` (AMX tile instructions in `asm!`, and the `unsafe fn` that switches them
// on) and in `kernels/avx512_util.rs` one `asm!` `vpmuldq` and `load16`'s bounds-checked
// vector load (and its tests' calls into `#[target_feature]` code), each block with a
// `// SAFETY:` comment; the portable build has none.
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod error;
pub mod fixed;
pub mod fixed_math;
pub mod kernels;
pub mod model;
pub mod tensor;

pub use error::{Error, Result};
pub use tensor::{Activation, Padding, Shape4};

/// True when the crate was built with `force-scalar`: every public `eval` runs the reference.
pub const FORCE_SCALAR: bool = cfg!(feature = "force-scalar");

/// True when the crate was built with `single-rounding` (TFLite's `TFLITE_SINGLE_ROUNDING`).
pub const SINGLE_ROUNDING: bool = cfg!(feature = "single-rounding");
