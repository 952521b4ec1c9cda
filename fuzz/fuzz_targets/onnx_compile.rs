//! Any bytes as an ONNX model through the int8 compiler: import, then, when every graph input
//! has a fixed f32 shape of at most 8 192 values, `xalign compile` on one ramp sample (fold,
//! calibrate on the f32 engine, lower, plan, write). A model that compiles must parse and run
//! in the core. Never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;
use xalign_cli::onnx::Dim;
use xalign_cli::tensor::{DType, Tensor};
use xalign_cli::xam::builder::AlignedBytes;
use xalign_core::model::{Interpreter, Model};

fuzz_target!(|data: &[u8]| {
    let Ok(g) = xalign_cli::onnx::load_bytes(data) else { return };
    let mut sample = Vec::new();
    for v in &g.inputs {
        let (Some(DType::F32), Some(shape)) = (v.dtype, &v.shape) else { return };
        let dims: Option<Vec<usize>> = shape
            .iter()
            .map(|d| match d {
                Dim::Fixed(n) => Some(*n),
                _ => None,
            })
            .collect();
        let Some(dims) = dims else { return };
        let n: usize = dims.iter().product();
        if n == 0 || n > 8192 {
            return;
        }
        let ramp = (0..n).map(|k| (k % 17) as f32 / 4.0 - 2.0).collect();
        sample.push((v.name.clone(), Tensor::f32(dims, ramp)));
    }
    let Ok(c) = xalign_cli::xam::compile::compile(&g, &[sample]) else { return };
    let owned = AlignedBytes::new(&c.bytes);
    let m = Model::parse(owned.as_slice()).expect("a compiled model parses");
    if m.arena_bytes() <= 64 << 20 {
        let mut arena = AlignedBytes::zeroed(m.arena_bytes());
        let mut it = Interpreter::new(m, arena.as_mut_slice()).expect("arena sized by the model");
        it.invoke().expect("a compiled model runs");
    }
});
