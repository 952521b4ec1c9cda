//! The panic-free proof (the `panic-never` technique): the core's whole interpreter path —
//! `Model::parse` (full validation), `Interpreter::new`, input and output access, `invoke` —
//! on bytes the optimizer cannot see, linked with a panic handler that calls a symbol that does
//! not exist. If any panic path survives optimization, this image does not link.
//!
//! Build: `cargo build --release --bin panic_never --target thumbv7em-none-eabihf`
//! (`firmware/panic_never.sh` runs it in CI; when the link fails it lists every remaining call to
//! a panic entry point with its source chain.)
#![no_std]
#![no_main]

use core::ptr::{addr_of, addr_of_mut, read_volatile, write_volatile};
use cortex_m_rt::entry;
use xalign_core::model::{Interpreter, Model, ModelError};

/// Where a loader would put the model and the arena; written by nobody the compiler knows.
static mut MODEL_PTR: usize = 0;
static mut MODEL_LEN: usize = 0;
static mut ARENA_PTR: usize = 0;
static mut ARENA_LEN: usize = 0;
static mut RESULT: u32 = 0;

fn run(model: &[u8], arena: &mut [u8]) -> Result<usize, ModelError> {
    let m = Model::parse(model)?;
    let (inputs, outputs) = (m.header().input_count, m.header().output_count);
    let needed = m.arena_bytes();
    let mut it = Interpreter::new(m, arena)?;
    for i in 0..inputs {
        let _ = it.input_info(i)?;
        let x = it.input_mut(i)?;
        if let Some(b) = x.first_mut() {
            *b = 1;
        }
    }
    it.invoke()?;
    let mut sum = needed;
    for o in 0..outputs {
        sum += it.output(o)?.len();
        let _ = it.output_info(o)?;
    }
    Ok(sum)
}

#[entry]
fn main() -> ! {
    // SAFETY: volatile reads of plain integers; the slices are only formed when a loader has
    // stored a valid region (here nobody does, and the lengths are 0).
    let (mp, ml, ap, al) = unsafe {
        (
            read_volatile(addr_of!(MODEL_PTR)),
            read_volatile(addr_of!(MODEL_LEN)),
            read_volatile(addr_of!(ARENA_PTR)),
            read_volatile(addr_of!(ARENA_LEN)),
        )
    };
    let ok = if mp != 0 && ap != 0 {
        // SAFETY: a loader stored a valid model region and a disjoint writable arena region.
        let model = unsafe { core::slice::from_raw_parts(mp as *const u8, ml) };
        // SAFETY: as above.
        let arena = unsafe { core::slice::from_raw_parts_mut(ap as *mut u8, al) };
        run(model, arena).map_or(0, |n| n as u32)
    } else {
        0
    };
    // SAFETY: a volatile store of a plain integer nobody else touches.
    unsafe { write_volatile(addr_of_mut!(RESULT), ok) };
    loop {
        cortex_m::asm::wfi();
    }
}

#[cfg(not(feature = "panic-report"))]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    extern "Rust" {
        /// Defined nowhere: referencing it fails the link.
        fn xalign_core_has_a_reachable_panic() -> !;
    }
    // SAFETY: never runs; the image only links if this call was optimized away.
    unsafe { xalign_core_has_a_reachable_panic() }
}

/// `--features panic-report`: a handler that links, so `panic_never.sh` can list the call sites
/// that still reach a panic entry point.
#[cfg(feature = "panic-report")]
#[panic_handler]
#[inline(never)]
fn panic(_: &core::panic::PanicInfo) -> ! {
    loop {
        cortex_m::asm::udf();
    }
}
