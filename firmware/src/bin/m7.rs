//! Safety-MCU image: Cortex-M7 on QEMU `mps2-an500` (thumbv7em-none-eabihf). Runs the small
//! committed PyTorch-export models (BEV block, segmentation head, tokens, depth, channel split
//! and slices, a GELU / SiLU / hard-swish stem, L2 normalization, modulated deformable convs, constant padding,
//! the pose-driven DCN and SDTA fusers) from flash over
//! an arena in PSRAM; prints each output's checksum, the SysTick cycles of `invoke` and the
//! stack it used; exits through semihosting.
//!
//! Run: `qemu-system-arm -M mps2-an500 -nographic -semihosting -kernel m7`
#![no_std]
#![no_main]

use core::fmt::Write;
use core::sync::atomic::{AtomicU32, Ordering};
use cortex_m::peripheral::syst::SystClkSource;
use cortex_m_rt::{entry, exception};
use cortex_m_semihosting::{debug, hio};
use xalign_firmware::{paint_stack, run_case, stack_used, Aligned16, Line};

macro_rules! case {
    ($name:literal, $file:literal) => {
        include_bytes!(concat!(env!("XALIGN_FW_CASES"), "/", $name, "/", $file))
    };
}

static SMALL_BEV: &Aligned16<[u8]> = &Aligned16(*case!("small_bev", "model.xam"));
static SMALL_HEAD: &Aligned16<[u8]> = &Aligned16(*case!("small_head", "model.xam"));
static SMALL_TOKENS: &Aligned16<[u8]> = &Aligned16(*case!("small_tokens", "model.xam"));
static SMALL_DEPTH: &Aligned16<[u8]> = &Aligned16(*case!("small_depth", "model.xam"));
static SMALL_SPLIT: &Aligned16<[u8]> = &Aligned16(*case!("small_split", "model.xam"));
static SMALL_STEM: &Aligned16<[u8]> = &Aligned16(*case!("small_stem", "model.xam"));
static SMALL_NORMALIZE: &Aligned16<[u8]> = &Aligned16(*case!("small_normalize", "model.xam"));
static SMALL_DEFORM: &Aligned16<[u8]> = &Aligned16(*case!("small_deform", "model.xam"));
static SMALL_PAD: &Aligned16<[u8]> = &Aligned16(*case!("small_pad", "model.xam"));
static POSE_DCN: &Aligned16<[u8]> = &Aligned16(*case!("pose_dcn_fuser", "model.xam"));
static SDTA: &Aligned16<[u8]> = &Aligned16(*case!("sdta_fuser", "model.xam"));

/// The arena: the first MiB of the board's PSRAM (0x6000_0000, 16 MiB), which the linker script
/// leaves alone.
const ARENA_ADDR: usize = 0x6000_0000;
const ARENA_BYTES: usize = 1 << 20;

/// SysTick wraps (24-bit reload).
static WRAPS: AtomicU32 = AtomicU32::new(0);

#[exception]
fn SysTick() {
    WRAPS.fetch_add(1, Ordering::Relaxed);
}

fn cycles() -> u64 {
    loop {
        let w = WRAPS.load(Ordering::Relaxed);
        let v = cortex_m::peripheral::SYST::get_current();
        if WRAPS.load(Ordering::Relaxed) == w {
            return w as u64 * 0x0100_0000 + (0x00ff_ffff - v) as u64;
        }
    }
}

fn print(line: &mut Line) {
    if let Ok(mut out) = hio::hstdout() {
        let _ = out.write_all(line.as_str().as_bytes());
        let _ = out.write_all(b"\n");
    }
}

fn sp() -> usize {
    cortex_m::register::msp::read() as usize
}

extern "C" {
    static _stack_end: u8;
}

#[entry]
fn main() -> ! {
    let mut p = cortex_m::Peripherals::take().unwrap_or_else(|| debug_exit(1));
    p.SYST.set_clock_source(SystClkSource::Core);
    p.SYST.set_reload(0x00ff_ffff);
    p.SYST.clear_current();
    p.SYST.enable_interrupt();
    p.SYST.enable_counter();
    // SAFETY: PSRAM is RAM on this board, 16-byte aligned, used by nothing else (not in the
    // linker's memory map), and this is the only reference to it; the SysTick handler does not
    // touch it.
    let arena: &mut [u8] =
        unsafe { core::slice::from_raw_parts_mut(ARENA_ADDR as *mut u8, ARENA_BYTES) };
    let bottom = core::ptr::addr_of!(_stack_end) as usize;
    let cases: [(&str, &[u8], &[u8]); 11] = [
        ("small_bev", &SMALL_BEV.0, case!("small_bev", "input.bin")),
        (
            "small_head",
            &SMALL_HEAD.0,
            case!("small_head", "input.bin"),
        ),
        (
            "small_tokens",
            &SMALL_TOKENS.0,
            case!("small_tokens", "input.bin"),
        ),
        (
            "small_depth",
            &SMALL_DEPTH.0,
            case!("small_depth", "input.bin"),
        ),
        (
            "small_split",
            &SMALL_SPLIT.0,
            case!("small_split", "input.bin"),
        ),
        (
            "small_stem",
            &SMALL_STEM.0,
            case!("small_stem", "input.bin"),
        ),
        (
            "small_normalize",
            &SMALL_NORMALIZE.0,
            case!("small_normalize", "input.bin"),
        ),
        (
            "small_deform",
            &SMALL_DEFORM.0,
            case!("small_deform", "input.bin"),
        ),
        ("small_pad", &SMALL_PAD.0, case!("small_pad", "input.bin")),
        (
            "pose_dcn_fuser",
            &POSE_DCN.0,
            case!("pose_dcn_fuser", "input.bin"),
        ),
        ("sdta_fuser", &SDTA.0, case!("sdta_fuser", "input.bin")),
    ];
    let mut failed = false;
    for (name, model, input) in cases {
        let mut elapsed = 0;
        let mut used = 0;
        let r = run_case(name, model, input, arena, &mut print, &mut |invoke| {
            let start = sp() - 1024;
            let words = (start - bottom - 1024) / 4;
            // SAFETY: the window lies between the stack's bottom and 1 KiB below this frame.
            unsafe { paint_stack(start, words) };
            let t0 = cycles();
            let r = invoke();
            elapsed = cycles() - t0;
            // SAFETY: the same window.
            used = unsafe { stack_used(start, words) } + 1024;
            r
        });
        let mut line = Line::new();
        match r {
            Ok(_) => {
                let _ = write!(
                    line,
                    "m7 {name} invoke: {elapsed} cycles (QEMU SysTick); stack <= {used} bytes"
                );
            }
            Err(e) => {
                failed = true;
                let _ = write!(line, "m7 {name} error: {e}");
            }
        }
        print(&mut line);
    }
    debug_exit(failed as u32)
}

fn debug_exit(code: u32) -> ! {
    debug::exit(if code == 0 {
        debug::EXIT_SUCCESS
    } else {
        debug::EXIT_FAILURE
    });
    loop {
        cortex_m::asm::wfi();
    }
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    let mut line = Line::new();
    let _ = line.write_str("m7 panic");
    print(&mut line);
    debug_exit(101)
}
