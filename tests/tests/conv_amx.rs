//! The conv edge cases (`conv_cases`) on the AMX tile (`xalign_core::kernels::conv::amx`):
//! every test turns it on first (`xalign_cli::amx::request`; the switch is process-wide and
//! this binary never turns it off, so each case runs on AMX wherever the CPU and OS allow it).
//! Where they do not, the cases run on the build's other tile, and say so.

mod conv_cases;

/// Turns the AMX path on where it can be and says which tile the cases run on (CI's AVX-512
/// VNNI step prints it).
fn amx() {
    if xalign_cli::amx::request() {
        eprintln!("AMX on: the cases run on the AMX tile");
    } else {
        eprintln!("AMX not available here: the cases run on the build's other tile");
    }
}

macro_rules! on_amx {
    ($($name:ident),* $(,)?) => {
        $(
            #[test]
            fn $name() {
                amx();
                conv_cases::$name();
            }
        )*
    };
}

on_amx!(
    conv_fast_path_edges_equal_reference,
    conv_epilogue_extremes_equal_reference,
    conv_row_windows_equal_reference,
    fully_connected_entry_equals_reference,
    transpose_conv_phases_equal_reference,
);
