//! The host process's allocator settings for the f32 reference engine.
//!
//! The engine allocates each op's output (and its f64 working copy) afresh: megabytes per op, a
//! few hundred ops per frame. glibc serves blocks above its mmap threshold (128 KiB, adapting
//! upwards) with a fresh `mmap` and unmaps them on free, so every such block is page-faulted in
//! again on the next op, and on a virtual machine a page fault costs microseconds. Raising the
//! threshold to glibc's ceiling (32 MiB on 64-bit) and the trim threshold above it keeps freed
//! blocks in the heap for the next op. The resident set then stays at the engine's high-water
//! mark instead of returning to the OS between ops; nothing else changes (the values computed
//! are the same bits). The CLI and the benches call [`retain_freed_blocks`] once at start.

/// Blocks up to this size come from the heap and stay there when freed (glibc's ceiling for
/// `M_MMAP_THRESHOLD` on 64-bit: half its 64 MiB heap size).
pub const MMAP_THRESHOLD: usize = 32 << 20;

/// Free memory at the top of the heap up to this size is kept rather than returned to the OS.
pub const TRIM_THRESHOLD: usize = 512 << 20;

/// Applies [`MMAP_THRESHOLD`] and [`TRIM_THRESHOLD`] to this process's glibc allocator; whether
/// both were taken. A no-op (false) off glibc.
pub fn retain_freed_blocks() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallopt only sets allocator parameters; it takes plain integers and is
        // documented as safe to call at any time (it takes the arena lock itself).
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD as libc::c_int) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD as libc::c_int) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn glibc_takes_both_settings() {
        #[cfg(all(target_os = "linux", target_env = "gnu"))]
        assert!(super::retain_freed_blocks());
    }
}
