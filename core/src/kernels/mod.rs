//! int8 kernels, one folder per op family. Each has `plan` (checks and precomputes, states its
//! scratch), `eval` (the public entry: the `wide` fast path, or the reference under
//! `force-scalar`), `reference::eval` (the specification) and `simd::eval`.

pub mod attention;
#[cfg(all(target_arch = "x86_64", target_feature = "avx2", not(vnni512)))]
mod avx2_util;
// Also under `vnni512` alone: rustdoc sees build.rs's cfg but not RUSTFLAGS' target features.
#[cfg(any(vnni512, all(target_arch = "x86_64", target_feature = "avx512f")))]
mod avx512_util;
pub mod channel_attention;
pub mod concat;
pub mod conv;
pub mod deform;
pub mod elementwise;
pub mod fully_connected;
pub mod grid_sample;
pub mod l2_norm;
pub mod layer_norm;
pub mod lut;
pub mod pad;
pub mod pillars;
pub mod pool;
pub mod resize;
pub mod slice;
pub mod softmax;
pub mod transpose_conv;
pub mod voxel_pool;

pub(crate) mod simd_util;

/// The deepest accumulation any int8 kernel accepts: with `|x − zp| ≤ 255` and `|w| ≤ 128`, one
/// product is at most 32 640 in magnitude, and 65 536 of them sum to at most 2 139 095 040 <
/// 2^31 − 1, so the i32 accumulator cannot overflow before the bias is added (the bias add wraps,
/// as TFLite's int32 add does).
pub const MAX_ACCUMULATION_DEPTH: usize = 65_536;
