//! Application-core ECU image: Cortex-A72 on QEMU `virt` (aarch64-unknown-none, EL1, MMU off,
//! strict alignment as the target requires). Runs the shipped whole reference model and the
//! whole model with the SDTA fuser on one recorded frame, and the small models that hold the
//! slice, L2-norm and deformable-conv ops, table chains, and the pose-driven DCN and SDTA
//! fusers; prints each output's checksum, the generic-timer ticks of `invoke` and the
//! stack it used; exits through semihosting.
//!
//! Run: `qemu-system-aarch64 -M virt -cpu cortex-a72 -m 256M -nographic -semihosting -kernel a72`
#![no_std]
#![no_main]

use core::arch::{asm, global_asm};
use core::fmt::Write;
use xalign_firmware::{paint_stack, run_case, stack_used, Aligned16, Line};

global_asm!(
    r#"
.section .text.boot, "ax"
.global _start
_start:
    mrs x0, mpidr_el1
    and x0, x0, #0xff
    cbnz x0, 9f
    ldr x0, =__stack_top
    mov sp, x0
    // FP / Advanced SIMD at EL1: CPACR_EL1.FPEN = 0b11.
    mrs x0, cpacr_el1
    orr x0, x0, #(3 << 20)
    msr cpacr_el1, x0
    isb
    ldr x0, =__bss_start
    ldr x1, =__bss_end
1:  cmp x0, x1
    b.hs 2f
    str xzr, [x0], #8
    b 1b
2:  bl main
9:  wfe
    b 9b
"#
);

macro_rules! case {
    ($name:literal, $file:literal) => {
        include_bytes!(concat!(env!("XALIGN_FW_CASES"), "/", $name, "/", $file))
    };
}

static MODEL: &Aligned16<[u8]> = &Aligned16(*case!("reference", "model.xam"));
static SDTA_MODEL: &Aligned16<[u8]> = &Aligned16(*case!("sdta_model", "model.xam"));
static SMALL_SPLIT: &Aligned16<[u8]> = &Aligned16(*case!("small_split", "model.xam"));
static SMALL_STEM: &Aligned16<[u8]> = &Aligned16(*case!("small_stem", "model.xam"));
static SMALL_NORMALIZE: &Aligned16<[u8]> = &Aligned16(*case!("small_normalize", "model.xam"));
static SMALL_DEFORM: &Aligned16<[u8]> = &Aligned16(*case!("small_deform", "model.xam"));
static POSE_DCN: &Aligned16<[u8]> = &Aligned16(*case!("pose_dcn_fuser", "model.xam"));
static SDTA: &Aligned16<[u8]> = &Aligned16(*case!("sdta_fuser", "model.xam"));

const ARENA_BYTES: usize = 16 << 20;
#[repr(C, align(16))]
struct Arena([u8; ARENA_BYTES]);
static mut ARENA: Arena = Arena([0; ARENA_BYTES]);

extern "C" {
    static __stack_bottom: u8;
}

/// Semihosting call (`HLT #0xF000`, the AArch64 trap QEMU's `-semihosting` serves).
fn semihost(op: u64, arg: u64) -> u64 {
    let r: u64;
    // SAFETY: the semihosting trap reads only the block `arg` points to (valid for the call).
    unsafe { asm!("hlt #0xf000", inout("x0") op => r, in("x1") arg, options(nostack)) };
    r
}

fn print(line: &mut Line) {
    let _ = line.write_str("\n");
    semihost(0x04, line.as_cstr().as_ptr() as u64);
}

fn exit(code: u64) -> ! {
    // SYS_EXIT with ADP_Stopped_ApplicationExit and the status.
    let block = [0x20026u64, code];
    semihost(0x18, block.as_ptr() as u64);
    loop {
        core::hint::spin_loop();
    }
}

fn ticks() -> u64 {
    let t: u64;
    // SAFETY: reading the virtual count register has no side effects.
    unsafe { asm!("isb", "mrs {}, cntvct_el0", out(reg) t, options(nomem, nostack)) };
    t
}

fn frequency() -> u64 {
    let f: u64;
    // SAFETY: as above.
    unsafe { asm!("mrs {}, cntfrq_el0", out(reg) f, options(nomem, nostack)) };
    f
}

fn sp() -> usize {
    let s: usize;
    // SAFETY: reads the stack pointer.
    unsafe { asm!("mov {}, sp", out(reg) s, options(nomem, nostack)) };
    s
}

#[no_mangle]
extern "C" fn main() -> ! {
    // SAFETY: the only reference to the arena, made once, single core, no interrupts.
    let arena: &mut [u8] = unsafe { &mut (*core::ptr::addr_of_mut!(ARENA)).0 };
    let here = sp();
    let bottom = core::ptr::addr_of!(__stack_bottom) as usize;
    // Leave 4 KiB under this frame for the calls that paint and measure.
    let words = (here - bottom - 4096) / 4 - 1024;
    let cases: [(&str, &[u8], &[u8]); 8] = [
        ("reference", &MODEL.0, case!("reference", "input.bin")),
        (
            "sdta_model",
            &SDTA_MODEL.0,
            case!("sdta_model", "input.bin"),
        ),
        (
            "small_split",
            &SMALL_SPLIT.0,
            case!("small_split", "input.bin"),
        ),
        ("small_stem", &SMALL_STEM.0, case!("small_stem", "input.bin")),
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
        let result = run_case(name, model, input, arena, &mut print, &mut |invoke| {
            let start_sp = sp();
            // SAFETY: the window ends 4 KiB below this frame and starts above the stack's bottom.
            unsafe { paint_stack(start_sp - 4096, words) };
            let t0 = ticks();
            let r = invoke();
            elapsed = ticks() - t0;
            // SAFETY: the same window.
            used = unsafe { stack_used(start_sp - 4096, words) } + 4096;
            r
        });
        let mut line = Line::new();
        match result {
            Ok(_) => {
                let f = frequency().max(1);
                let _ = write!(
                    line,
                    "a72 {name} invoke: {elapsed} ticks at {f} Hz ({} us QEMU virtual time); stack <= {used} bytes",
                    elapsed * 1_000_000 / f
                );
            }
            Err(e) => {
                let _ = write!(line, "a72 {name} error: {e}");
                failed = true;
            }
        }
        print(&mut line);
    }
    exit(failed as u64)
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    let mut line = Line::new();
    let _ = line.write_str("a72 panic");
    print(&mut line);
    exit(101)
}
