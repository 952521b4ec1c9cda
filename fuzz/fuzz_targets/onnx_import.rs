//! Any bytes as an ONNX model through the importer and shape inference.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(g) = xalign_cli::onnx::load_bytes(data) {
        let _ = xalign_cli::onnx::passes::infer_shapes(&g, &Default::default());
    }
});
