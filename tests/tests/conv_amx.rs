//! The conv edge cases (`conv_cases`) on the AMX tile (`xalign_core::kernels::conv::amx`):
//! every test turns it on first (`xalign_cli::amx::request`; the switch is process-wide and
//! this binary never turns it off, so each case runs on AMX wherever the CPU and OS allow it).
//! Where they do not, the cases run on the build's other tile, and say so.

mod conv_cases;

/// Turns the AMX path on; whether it is. On an AMX CPU under a build with the AVX-512 VNNI tile
/// it must come on (CI's native suite runs on such a machine), unless `XALIGN_NO_AMX` is set.
fn amx() -> bool {
    let on = xalign_cli::amx::request();
    if on {
        eprintln!("AMX on: the cases run on the AMX tile");
    } else {
        eprintln!("AMX not available here: the cases run on the build's other tile");
    }
    on
}

macro_rules! on_amx {
    ($($name:ident),* $(,)?) => {
        $(
            #[test]
            fn $name() {
                let on = amx();
                conv_cases::$name();
                assert_eq!(xalign_core::kernels::conv::amx::enabled(), on);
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
