//! Intel AMX (`amx-tile`, `amx-int8`) form of the conv's windowed broadcast tile: sixteen
//! output pixels × sixteen output channels per `tdpbusd`, the same u8 × s8 products as the
//! AVX-512 VNNI tile ([`super::vnni`]) summed in i32, so the same integers (bit-identical to
//! [`super::reference`]).
//!
//! One `tdpbusd tmmC, tmmA, tmmB` adds `A[m][4d + i] · B[d][4n + i]` (u8 × s8, i32 sums) over
//! up to sixteen dwords `d` into `C[m][n]`: `A` is sixteen pixels' patch bytes, read in place
//! from the row windows (pixel `m` of the tile `step = stride_w·cin` bytes after pixel
//! `m − 1`, the tile's row stride), `B` sixteen dwords of the packed weights of one
//! 16-channel block — exactly the layout the VNNI tile already packs
//! (`[block][dword][16 channels × 4 bytes]`, 64-byte rows). 16 384 multiply-adds per
//! instruction against `vpdpbusd`'s 64.
//!
//! Tiles: `tmm0..tmm3` the accumulators of up to four blocks (16 pixels × 16 channels of i32),
//! `tmm4`/`tmm5` the full sixteen-dword `A`/`B`, `tmm6`/`tmm7` the last partial chunk of a
//! kernel row (its dword count `rem` set once per call in the tile configuration). The
//! accumulators are stored to the stack and leave through the VNNI tile's epilogue.
//!
//! **Enabling.** Stable Rust exposes no `amx` target feature and the instructions need the OS
//! to have granted the tile state (Linux: `arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA)`,
//! per process), which a `no_std` core cannot ask for. So the path is off until the integrator
//! calls [`enable`] after obtaining that permission (the host CLI, benches and tests do, through
//! `xalign_cli::amx::request`); `enable` also checks CPUID. Off, or where a tile would not fit
//! its buffers, the VNNI tile runs. The instructions are written with `asm!` (the intrinsics are
//! unstable); every `unsafe` block states the bounds it relies on.

use super::vnni::{packed, window_tiles, Epilogue};
use super::{Conv2dPlan, ConvOut};
use crate::kernels::simd_util::part_mut;
use core::arch::asm;
use core::arch::x86_64::{__m512i, _mm512_setzero_si512};
use core::sync::atomic::{AtomicBool, Ordering};

/// Set by [`enable`]: the CPU has AMX and the integrator says the OS granted the tile state.
static ENABLED: AtomicBool = AtomicBool::new(false);

/// Pixels per AMX tile (the tile's rows).
pub(super) const PIXELS: usize = 16;

/// Fewest dwords per kernel row (`⌈kw·cin/4⌉`) for which the AMX tile runs: each kernel row is
/// at least one `tdpbusd` per block whatever its length, so short rows leave most of the tile
/// idle. The shipped model's first conv (3 channels: three dwords per row) ran 92 µs on the
/// VNNI tile against 106 on AMX; 24 channels (18 dwords) run 174 → 121 µs.
const MIN_ROW_DWORDS: usize = 8;

/// Turns the AMX paths on (this conv tile, and the deformable conv's and the attention's
/// products, `deform/amx.rs` and `attention/amx.rs`, which read the same switch) where the CPU
/// reports AMX-TILE and AMX-INT8 (CPUID leaf 7, EDX bits 24 and 25) and the OS has enabled
/// their state in XCR0 (bits 17 and 18); returns whether they are on.
///
/// # Safety
/// The caller must have obtained the OS's permission for this process to use the AMX tile data
/// (Linux: `arch_prctl(ARCH_REQ_XCOMP_PERM, 18)` returned 0); without it the first tile
/// instruction faults.
// SAFETY: an `unsafe fn` only for its contract (`# Safety` above); its body is safe code.
pub unsafe fn enable() -> bool {
    let on = cpu_has_amx();
    ENABLED.store(on, Ordering::Relaxed);
    on
}

/// Turns the AMX path off (the VNNI tile runs).
pub fn disable() {
    ENABLED.store(false, Ordering::Relaxed);
}

/// Whether [`enable`] turned the AMX path on.
pub fn enabled() -> bool {
    ENABLED.load(Ordering::Relaxed)
}

fn cpu_has_amx() -> bool {
    use core::arch::x86_64::{__cpuid, __cpuid_count};
    // (`cpuid` is safe on x86-64; leaf 7 is read only where leaf 0 says it exists.)
    if __cpuid(0).eax < 7 {
        return false;
    }
    let leaf7 = __cpuid_count(7, 0);
    let amx = leaf7.edx & (1 << 24) != 0 && leaf7.edx & (1 << 25) != 0;
    let osxsave = __cpuid(1).ecx & (1 << 27) != 0;
    if !amx || !osxsave {
        return false;
    }
    let (lo, hi): (u32, u32);
    // SAFETY: `xgetbv` with ECX = 0 is valid where CPUID reports OSXSAVE (checked above).
    unsafe {
        asm!("xgetbv", in("ecx") 0u32, out("eax") lo, out("edx") hi, options(nomem, nostack));
    }
    let xcr0 = (hi as u64) << 32 | lo as u64;
    xcr0 & (0b11 << 17) == 0b11 << 17
}

/// A 64-byte AMX tile configuration (palette 1); the deformable conv's and the attention's AMX
/// paths (`deform/amx.rs`, `attention/amx.rs`) use it too.
#[repr(C, align(64))]
pub(crate) struct TileConfig([u8; 64]);

impl TileConfig {
    /// Tile `t` of `shape[t] = (rows, bytes per row)` (each at most 16 and 64).
    pub(crate) fn of(shape: [(usize, usize); 8]) -> Self {
        let mut c = [0u8; 64];
        c[0] = 1;
        for (t, (rows, colsb)) in shape.into_iter().enumerate() {
            // Bytes 16 + 2t, 17 + 2t: tile t's bytes per row (u16); byte 48 + t: its rows.
            if let Some(b) = c.get_mut(16 + 2 * t..18 + 2 * t) {
                b.copy_from_slice(&(colsb.min(64) as u16).to_le_bytes());
            }
            if let Some(r) = c.get_mut(48 + t) {
                *r = rows.min(16) as u8;
            }
        }
        TileConfig(c)
    }

    /// This tile's: `tmm0..tmm5` 16 rows × 64 bytes; `tmm6` 16 rows × `4·rem` bytes and `tmm7`
    /// `rem` rows × 64 bytes (the partial chunk; full where `rem` is 0).
    fn conv(rem: usize) -> Self {
        let rem = if rem == 0 { 16 } else { rem.min(16) };
        let full = (16, 64);
        TileConfig::of([full, full, full, full, full, full, (16, 4 * rem), (rem, 64)])
    }

    /// Loads this configuration (`ldtilecfg`; every tile zeroed).
    ///
    /// # Safety
    /// The AMX paths are on ([`enabled`]: the CPU has AMX and the OS granted its state).
    #[inline(always)]
    // SAFETY: an `unsafe fn` for the contract above; the block relies on it, and the
    // configuration is 64 readable bytes.
    pub(crate) unsafe fn load(&self) {
        // SAFETY: AMX is on (the contract); `ldtilecfg` reads the 64 bytes of `self`.
        unsafe { asm!("ldtilecfg [{}]", in(reg) self.0.as_ptr(), options(nostack, readonly)) };
    }
}

/// Releases the tile state a [`TileConfig::load`] configured (`tilerelease`).
///
/// # Safety
/// As [`TileConfig::load`].
#[inline(always)]
// SAFETY: an `unsafe fn` for the contract above, on which the block relies.
pub(crate) unsafe fn release() {
    // SAFETY: AMX is on (the contract); `tilerelease` touches no memory.
    unsafe { asm!("tilerelease", options(nostack, nomem)) };
}

/// Zeroes the accumulator tiles `tmm0..tmm3` (the conv's and the deformable conv's passes).
///
/// # Safety
/// As [`TileConfig::load`], with those tiles configured.
#[inline(always)]
// SAFETY: an `unsafe fn` for the contract above, on which the block relies.
pub(crate) unsafe fn zero_accumulators() {
    // SAFETY: the contract; `tilezero` touches no memory.
    unsafe {
        asm!(
            "tilezero tmm0",
            "tilezero tmm1",
            "tilezero tmm2",
            "tilezero tmm3",
            options(nostack, nomem)
        )
    };
}

/// Sixteen i32 rows of one accumulator tile (pixel-major, 16 channels each), for its
/// `tilestored`.
#[repr(C, align(64))]
pub(crate) struct Sums(pub(crate) [[i32; 16]; 16]);

/// Output row (b, oy) through the AMX tile, reading patches from the row windows: segments of
/// up to `WINDOW_PIXELS` output pixels (whole 16-pixel tiles, and an overlapping last tile
/// where the width is not a multiple of 16; the caller checked `os.w ≥ 16`). `false` where it
/// wrote nothing (a tile would read past its buffers: the caller runs the VNNI tile instead).
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
pub(super) fn window_row<T: ConvOut>(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    b: usize,
    oy: usize,
    out_row: &mut [T],
    ep: &Epilogue,
    win: &mut [u8],
    stride: usize,
) -> bool {
    let (fs, os, p) = (plan.filter, plan.output, plan.params);
    let w = ep.packed();
    let r4 = (fs.w * fs.c).div_ceil(4);
    let step = p.stride_w * fs.c;
    // Every tile's reads, checked once for the whole row before anything is written: the last
    // pixel of a segment reads its kernel rows' `4·r4` bytes (the window holds them and 64
    // bytes of slack), each block's weights `k4` dwords of 64 bytes.
    // (A segment's pixels are window-relative, below `min(WINDOW_PIXELS, os.w)`.)
    let last = super::WINDOW_PIXELS.min(os.w).saturating_sub(1);
    let a_end = (fs.h.max(1) - 1) * stride + last * step + 4 * r4;
    let b_end = w.blocks() * w.k4() * 64;
    // Kernel rows under `MIN_ROW_DWORDS` fill too little of a tile's 16 dwords to pay for its
    // loads (see there).
    if a_end > win.len() || b_end > w.bytes().len() || r4 < MIN_ROW_DWORDS || os.w < PIXELS {
        return false;
    }
    let config = TileConfig::conv(r4 % 16);
    // The accumulator tiles' stores, once per row (zeroed once: each tile's store overwrites
    // the blocks it reads back).
    let mut sums = [const { Sums([[0; 16]; PIXELS]) }; 4];
    // SAFETY: `enabled()` (checked by the caller) means the CPU has AMX and the OS granted its
    // state.
    unsafe { config.load() };
    window_tiles(
        plan,
        input,
        (b, oy),
        (win, stride),
        PIXELS,
        |win, ox0, first| {
            let out = part_mut(out_row, first * os.c, PIXELS * os.c);
            tile16(plan, ep, win, stride, ox0, r4, out, &mut sums);
        },
    );
    // SAFETY: as above; releases the tile state this call configured.
    unsafe { release() };
    true
}

/// All output channels of the sixteen pixels from `ox0` (window-relative) into `out`, in passes
/// of up to four blocks (`sums`: the accumulators' stores).
#[allow(clippy::too_many_arguments)]
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn tile16<T: ConvOut>(
    plan: &Conv2dPlan<'_>,
    ep: &Epilogue,
    win: &[u8],
    stride: usize,
    ox0: usize,
    r4: usize,
    out: &mut [T],
    sums: &mut [Sums; 4],
) {
    let w = ep.packed();
    let (fs, p) = (plan.filter, plan.params);
    let step = p.stride_w * fs.c;
    let (k4, bytes) = (w.k4(), w.bytes());
    let mut b0 = 0;
    while b0 < w.blocks() {
        let nb = (w.blocks() - b0).min(4);
        // SAFETY: tiles configured by `window_row`.
        unsafe { zero_accumulators() };
        for ky in 0..fs.h {
            for t in 0..r4.div_ceil(16) {
                let dwords = (r4 - 16 * t).min(16);
                let full = dwords == 16;
                // Pixel m's bytes at a + m·step: the row check in `window_row` bounds the
                // last pixel's `4·r4` bytes of the last kernel row, which covers these.
                let a = ky * stride + ox0 * step + 64 * t;
                let Some(a_ptr) = win.get(a..a + (PIXELS - 1) * step + 4 * dwords) else {
                    return;
                };
                // SAFETY: the tile reads rows m = 0..16 of `4·dwords` bytes at `a + m·step`,
                // all inside `a_ptr` (just bounds-checked); tiles configured by `window_row`.
                unsafe {
                    if full {
                        asm!("tileloadd tmm4, [{p} + {s}*1]", p = in(reg) a_ptr.as_ptr(), s = in(reg) step, options(nostack, readonly));
                    } else {
                        asm!("tileloadd tmm6, [{p} + {s}*1]", p = in(reg) a_ptr.as_ptr(), s = in(reg) step, options(nostack, readonly));
                    }
                }
                for bb in 0..nb {
                    // Block b0 + bb, dwords ky·r4 + 16t .. + dwords: 64 bytes each.
                    let at = ((b0 + bb) * k4 + ky * r4 + 16 * t) * 64;
                    let Some(b_ptr) = bytes.get(at..at + 64 * dwords) else {
                        return;
                    };
                    // SAFETY: the tile reads `dwords` rows of 64 bytes at stride 64 from
                    // `b_ptr` (bounds-checked); tiles configured by `window_row`.
                    unsafe { dot(bb, full, b_ptr.as_ptr()) };
                }
            }
        }
        for (bb, s) in sums.iter_mut().enumerate().take(nb) {
            // SAFETY: the tile writes 16 rows of 64 bytes at stride 64: exactly `s` (1 KiB).
            unsafe { store(bb, s.0.as_mut_ptr().cast()) };
        }
        let lanes = |bb: usize, m: usize| -> __m512i {
            sums.get(bb)
                .and_then(|s| s.0.get(m))
                .map_or(_mm512_setzero_si512(), |r| bytemuck::cast(*r))
        };
        match nb {
            1 => packed::finish::<T, 1, PIXELS>(
                plan,
                out,
                w.first() + b0,
                &core::array::from_fn(|m| [lanes(0, m)]),
                ep,
            ),
            2 => packed::finish::<T, 2, PIXELS>(
                plan,
                out,
                w.first() + b0,
                &core::array::from_fn(|m| [lanes(0, m), lanes(1, m)]),
                ep,
            ),
            3 => packed::finish::<T, 3, PIXELS>(
                plan,
                out,
                w.first() + b0,
                &core::array::from_fn(|m| [lanes(0, m), lanes(1, m), lanes(2, m)]),
                ep,
            ),
            _ => packed::finish::<T, 4, PIXELS>(
                plan,
                out,
                w.first() + b0,
                &core::array::from_fn(|m| core::array::from_fn(|bb| lanes(bb, m))),
                ep,
            ),
        }
        b0 += 4;
    }
}

/// Loads `B` (16 or the partial chunk's rows of 64 bytes from `b`) and adds `A · B` into
/// accumulator `tmm{acc}`.
///
/// # Safety
/// The tiles are configured (`window_row`), `A` was loaded into `tmm4` (`full`) or `tmm6`, and
/// `b` points at the configured rows of 64 readable bytes.
#[inline(always)]
// SAFETY: the `asm!` below relies on the `# Safety` contract above, which every caller (one,
// `tile16`) states at its call.
unsafe fn dot(acc: usize, full: bool, b: *const u8) {
    macro_rules! dp {
        ($c:literal, $a:literal, $b:literal) => {
            asm!(
                concat!("tileloadd ", $b, ", [{p} + {s}*1]"),
                concat!("tdpbusd ", $c, ", ", $a, ", ", $b),
                p = in(reg) b, s = in(reg) 64usize, options(nostack, readonly)
            )
        };
    }
    match (acc, full) {
        (0, true) => dp!("tmm0", "tmm4", "tmm5"),
        (1, true) => dp!("tmm1", "tmm4", "tmm5"),
        (2, true) => dp!("tmm2", "tmm4", "tmm5"),
        (3, true) => dp!("tmm3", "tmm4", "tmm5"),
        (0, false) => dp!("tmm0", "tmm6", "tmm7"),
        (1, false) => dp!("tmm1", "tmm6", "tmm7"),
        (2, false) => dp!("tmm2", "tmm6", "tmm7"),
        (3, false) => dp!("tmm3", "tmm6", "tmm7"),
        _ => {}
    }
}

/// Stores accumulator `tmm{acc}` as 16 rows of 64 bytes at `dst`.
///
/// # Safety
/// The tiles are configured and `dst` points at 1 KiB of writable bytes.
#[inline(always)]
// SAFETY: as `dot`: the caller (`tile16`) states the contract at its call.
unsafe fn store(acc: usize, dst: *mut u8) {
    macro_rules! st {
        ($c:literal) => {
            asm!(concat!("tilestored [{p} + {s}*1], ", $c), p = in(reg) dst, s = in(reg) 64usize, options(nostack))
        };
    }
    match acc {
        0 => st!("tmm0"),
        1 => st!("tmm1"),
        2 => st!("tmm2"),
        3 => st!("tmm3"),
        _ => {}
    }
}
