//! The AMX tile path of the core's convs (`xalign_core::kernels::conv::amx`), which the core
//! cannot switch on itself: Linux hands out the AMX tile state per process on request
//! (`arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA)`), and a `no_std` core makes no system
//! calls. [`request`] asks for it and, granted, enables the core's path. The CLI, the benches
//! and the AMX conformance tests call it; `XALIGN_NO_AMX=1` in the environment keeps it off (to
//! time the AVX-512 VNNI path on the same machine).

/// Asks the OS for the AMX tile state and, granted and the CPU has AMX, turns the core's AMX
/// path on; whether it is on. Idempotent. Off on builds without the core's AVX-512 VNNI path,
/// off the Linux x86-64 target, and where `XALIGN_NO_AMX` is set to anything but `0`.
pub fn request() -> bool {
    if std::env::var("XALIGN_NO_AMX").is_ok_and(|v| v != "0") {
        xalign_core::kernels::conv::amx::disable();
        return false;
    }
    if !permission() {
        return false;
    }
    // SAFETY: `permission` returned true: the OS granted this process the AMX tile state.
    #[allow(unused_unsafe)]
    unsafe {
        xalign_core::kernels::conv::amx::enable()
    }
}

/// Linux x86-64: `arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA)` returned 0.
#[cfg(all(target_os = "linux", target_arch = "x86_64"))]
fn permission() -> bool {
    const ARCH_REQ_XCOMP_PERM: libc::c_long = 0x1023;
    const XFEATURE_XTILEDATA: libc::c_long = 18;
    // SAFETY: a system call with two integer arguments; it reads and writes no memory of ours.
    unsafe {
        libc::syscall(
            libc::SYS_arch_prctl,
            ARCH_REQ_XCOMP_PERM,
            XFEATURE_XTILEDATA,
        ) == 0
    }
}

#[cfg(not(all(target_os = "linux", target_arch = "x86_64")))]
fn permission() -> bool {
    false
}
