//! The host side of the `.xam` model: the writer ([`builder`]), the memory planner
//! ([`planner`]), the ONNX compiler ([`compile`]) and the report of `xalign inspect`
//! ([`inspect`]).

pub mod builder;
pub mod compile;
pub mod inspect;
pub mod planner;
pub mod samples;
