//! xalign host library: ONNX import, the f32 reference engine, the ONNX backend-test runner and
//! the built-in int8 pipeline. Everything here is `std`; the int8 core stays in `xalign-core`.

pub mod amx;
pub mod app;
pub mod firmware;
pub mod frames;
pub mod heap;
pub mod int8;
pub mod npy;
pub mod onnx;
pub mod onnx_test;
pub mod outputs;
pub mod pipeline;
pub mod reference;
pub mod runner;
pub mod synth;
pub mod tensor;
pub mod xam;
