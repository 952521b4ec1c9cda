//! Any bytes as the `xalign.meta` of the shipped concat model, through the runner's check
//! against the graph: a typed error or metadata whose every size agrees with the tensor it
//! describes, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::sync::OnceLock;
use xalign_cli::xam::builder::AlignedBytes;

static MODEL: &[u8] = include_bytes!("../../weights/concat/model.xam");

fn model() -> &'static AlignedBytes {
    static M: OnceLock<AlignedBytes> = OnceLock::new();
    M.get_or_init(|| AlignedBytes::new(MODEL))
}

fuzz_target!(|data: &[u8]| {
    let bytes = model();
    let m = xalign_core::model::Model::parse(bytes.as_slice()).expect("the shipped model");
    let mut arena = AlignedBytes::zeroed(m.arena_bytes());
    if let Ok(meta) = xalign_cli::runner::meta_checked(m, arena.as_mut_slice(), data) {
        let m = xalign_core::model::Model::parse(bytes.as_slice()).unwrap();
        let interp = xalign_core::model::Interpreter::new(m, arena.as_mut_slice()).unwrap();
        let cells = meta.output_cells * meta.output_cells * meta.classes.len();
        assert_eq!(interp.output_info(0).unwrap().bytes, cells);
        assert_eq!(
            interp.input_info(1).unwrap().bytes,
            meta.lidar_capacity * xalign_core::kernels::pillars::POINT_BYTES
        );
        assert!(!meta.classes.is_empty() && meta.classes.len() <= xalign_cli::runner::MAX_CLASSES);
    }
});
