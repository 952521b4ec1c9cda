//! x86-64 VNNI path of the dense and grouped convolution, compiled only when the build enables
//! AVX-512 VNNI (`avx512f`, `avx512bw`, `avx512vnni`: 64-byte `zmm` steps, e.g. `-C
//! target-cpu=native` on this machine) or, without AVX-512, AVX-VNNI (`avx2`, `avxvnni`: the
//! same `vpdpbusd` on 32-byte `ymm`); `core/build.rs` picks one (`cfg(vnni512)` /
//! `cfg(vnni256)`, both setting `cfg(vnni_conv)`). The portable `wide` path in [`super::simd`]
//! is always there. Bit-identical to [`super::reference`].
//!
//! `vpdpbusd` multiplies unsigned by signed bytes, four pairs per i32 lane, 64 multiply-adds
//! per instruction. The patch therefore holds `u = x + 128` (`x ^ 0x80`) and, for taps outside
//! the input, `zp + 128` (so that `u − (zp + 128) = x − zp` is 0 there, "skip the tap"). Then
//!
//! `Σ (x − zp)·w = Σ u·w − (zp + 128)·Σ w`
//!
//! over the whole weight row, with `Σ w` computed once per call. Every product is at most
//! 255·128 and a row has at most `MAX_ACCUMULATION_DEPTH` = 65 536 of them, so `Σ u·w`,
//! `(zp + 128)·Σ w` and their difference — the reference's accumulator — all fit i32: the
//! wrapping arithmetic is exact.
//!
//! Two micro-kernels, both four output pixels wide:
//! - the **broadcast tile** (AVX-512, one group, int8 out, packed weights within 128 KiB;
//!   [`packed`]): weights packed once per call, one `vpdpbusd` of a pixel's broadcast patch
//!   dword advances sixteen channels, no horizontal reduction; where the caller gave the plan's
//!   `window_bytes`, the patches are read in place from row windows (`build_windows`, see
//!   `conv::RowWindows`) instead of gathered per pixel;
//! - the **four-channel tile** otherwise: 16 accumulators (4 pixels × 4 channels), four patch
//!   and four weight loads per vector of the row, the last `k mod 64` bytes by masked loads
//!   (nothing past the row is read), the sixteen sums reduced in one vector (a 4 × 4 block
//!   transpose, `lanes::reduce16`).
//!
//! Both end in the same epilogue: per-call contiguous tables ([`Epilogue`]: the bias with the
//! correction `−(zp + 128)·Σw` folded in, the multipliers and shifts) and, on AVX-512, sixteen
//! lanes of requantization at once (`kernels/avx512_util.rs`). Output rows whose width is not a
//! multiple of four end with one more tile over their last four pixels (overlapping the one
//! before, the same bytes written twice); rows narrower than four run on the portable path.

use super::{Conv2dPlan, ConvOut};
use crate::kernels::simd_util::{chunk_at, part, part_mut, take_scratch};

/// Largest output channel count this path takes: the epilogue tables live on the stack (12 KiB,
/// plus 128 KiB of packed weights on AVX-512 builds: the 3×3 96→96 camera convs' 83 KiB fit, which
/// took the shipped model's node 11 from 1.31 to 1.05 ms).
pub(super) const MAX_CHANNELS: usize = 1024;

/// Pixels per micro-kernel tile.
pub(super) const PIXELS: usize = 4;

/// Per-channel epilogue tables of one call, contiguous so that a tile's four channels are
/// vector loads (not per-lane look-ups): the bias with the tile's correction folded in,
/// `bias[c] − (zp + 128)·Σw[c]` (wrapping, as the reference's bias add: exact, see the module
/// comment), and the channel's multiplier and shift. On a cache-line boundary, as the packed
/// weights: the tables are read sixteen lanes (64 bytes) at a time, and an unaligned stack slot
/// (its address moves with the randomised stack base) split every such load in two.
///
/// Not zeroed: [`prepare`] writes the first `len` entries of every table (the channels, then
/// zeros up to a whole 16-channel block) and only those are read. Zeroing all 32 KiB of tables
/// and 128 KiB of packed weights per call was 10 % of the model's transposed conv (sixteen
/// small 1×1 calls) and a few % of every small conv.
#[repr(C, align(64))]
pub(super) struct Epilogue<'s> {
    bias: Table,
    mult: Table,
    shift: Table,
    /// Entries written in every table.
    len: usize,
    /// The weights packed for the broadcast tile, when they fit (AVX-512 builds; the tile's
    /// epilogue rounds once per lane the double-rounding way, so `single-rounding` builds
    /// leave it unused).
    #[cfg(vnni512)]
    #[cfg_attr(feature = "single-rounding", allow(dead_code))]
    packed: packed::Weights<'s>,
    /// (Only AVX-512 builds pack weights, into the caller's scratch where they are large.)
    #[cfg(not(vnni512))]
    scratch: core::marker::PhantomData<&'s mut [u8]>,
    /// The multipliers and shifts in the form the sixteen-lane epilogue reads
    /// (`avx512_util::requantize_prepared`), on AVX-512 builds.
    #[cfg(vnni512)]
    #[cfg_attr(feature = "single-rounding", allow(dead_code))]
    lanes: LaneTables,
}

/// Per-channel tables of `avx512_util::requantize_prepared`: `mult_odd[c]` is channel
/// `c ^ 1`'s multiplier (lane `2i` of a load from an even channel then holds lane `2i + 1`'s,
/// as `vpmuldq` wants it: the broadcast tile's 16-channel blocks), the rest are
/// `avx512_util::ShiftParts` of each channel's shift.
#[cfg(vnni512)]
#[cfg_attr(feature = "single-rounding", allow(dead_code))]
#[repr(C, align(64))]
struct LaneTables {
    mult_odd: Table,
    left: Table,
    right: Table,
    mask: Table,
    half: Table,
}

#[cfg(vnni512)]
impl LaneTables {
    #[inline(always)]
    fn uninit() -> Self {
        LaneTables {
            mult_odd: Table::uninit(),
            left: Table::uninit(),
            right: Table::uninit(),
            mask: Table::uninit(),
            half: Table::uninit(),
        }
    }

    /// Channel `c`'s entries from its multiplier and shift (and its odd partner's multiplier).
    fn set(&mut self, c: usize, shift: i32, partner_mult: i32) {
        let parts = crate::kernels::avx512_util::ShiftParts::of(shift);
        let entries = [
            (&mut self.mult_odd, partner_mult),
            (&mut self.left, parts.left),
            (&mut self.right, parts.right),
            (&mut self.mask, parts.mask),
            (&mut self.half, parts.half),
        ];
        for (table, v) in entries {
            table.set(c, v);
        }
    }
}

/// One per-channel i32 table of [`Epilogue`], written entry by entry; [`Epilogue`] tracks how
/// far (`len`), and reads only that prefix ([`Table::prefix`]).
#[repr(C, align(64))]
struct Table([core::mem::MaybeUninit<i32>; MAX_CHANNELS]);

impl Table {
    #[inline(always)]
    fn uninit() -> Self {
        Table([const { core::mem::MaybeUninit::uninit() }; MAX_CHANNELS])
    }

    fn set(&mut self, c: usize, v: i32) {
        if let Some(d) = self.0.get_mut(c) {
            d.write(v);
        }
    }

    /// The first `len` entries (capped at the table).
    ///
    /// The caller must have written entries `0 .. len` ([`Table::set`]); [`Epilogue`]'s
    /// accessors pass its `len`, which [`prepare`] sets only after writing them.
    fn prefix(&self, len: usize) -> &[i32] {
        let len = len.min(MAX_CHANNELS);
        // SAFETY: entries `0 .. len` are initialized (above: `prepare` wrote them before
        // setting `len`), `MaybeUninit<i32>` has `i32`'s layout, and the slice borrows `self`.
        unsafe { core::slice::from_raw_parts(self.0.as_ptr().cast::<i32>(), len) }
    }
}

impl<'s> Epilogue<'s> {
    fn bias(&self) -> &[i32] {
        self.bias.prefix(self.len)
    }

    fn mult(&self) -> &[i32] {
        self.mult.prefix(self.len)
    }

    fn shift(&self) -> &[i32] {
        self.shift.prefix(self.len)
    }

    /// One of the sixteen-lane epilogue's tables (`LaneTables`), its written prefix.
    #[cfg(vnni512)]
    #[cfg_attr(feature = "single-rounding", allow(dead_code))]
    fn lanes(&self, pick: impl Fn(&LaneTables) -> &Table) -> &[i32] {
        pick(&self.lanes).prefix(self.len)
    }

    /// The four `ShiftParts` tables (left, right, mask, half), as
    /// `avx512_util::requantize_prepared` takes them.
    #[cfg(vnni512)]
    #[cfg_attr(feature = "single-rounding", allow(dead_code))]
    fn shift_parts(&self) -> [&[i32]; 4] {
        [
            self.lanes(|t| &t.left),
            self.lanes(|t| &t.right),
            self.lanes(|t| &t.mask),
            self.lanes(|t| &t.half),
        ]
    }

    /// The packed weights (for the AMX tile, `conv/amx.rs`).
    #[cfg(all(vnni512, not(feature = "single-rounding")))]
    pub(super) fn packed(&self) -> &packed::Weights<'s> {
        &self.packed
    }

    /// Gives [`prepare`] the caller's scratch for packed weights larger than the stack's
    /// (`Conv2dPlan::packed_bytes`; only AVX-512 builds pack).
    #[cfg_attr(not(vnni512), allow(unused_variables))]
    pub(super) fn use_scratch(&mut self, scratch: &'s mut [u8]) {
        #[cfg(vnni512)]
        self.packed.use_scratch(scratch);
    }

    /// Unwritten tables (nothing readable yet), for [`prepare`] to fill where they lie: the
    /// caller's frame. Built and returned by value (140 KiB with the packed weights) they were
    /// copied twice per call, 14 % of the samples of the model's 4×4 transposed conv (sixteen
    /// small 1×1 calls).
    #[inline(always)]
    pub(super) fn uninit() -> Self {
        Epilogue {
            bias: Table::uninit(),
            mult: Table::uninit(),
            shift: Table::uninit(),
            len: 0,
            #[cfg(vnni512)]
            packed: packed::Weights::uninit(),
            #[cfg(not(vnni512))]
            scratch: core::marker::PhantomData,
            #[cfg(vnni512)]
            lanes: LaneTables::uninit(),
        }
    }
}

/// Fills a call's epilogue tables in place (`k` weights per row, `e` as from
/// [`Epilogue::uninit`]); `false` (the tile does not run) past [`MAX_CHANNELS`] output channels
/// or where a multiplier is negative (never from a valid plan, see
/// `avx512_util::requantize_prepared`, whose exactness needs it).
/// `windows`: the call may read the broadcast tile's patches from row windows (the caller has
/// their scratch; see `simd::grouped`). The weights are packed for the broadcast tile only for
/// int8 outputs (`int8_out`: the tile it feeds writes int8), their first pass of output
/// channels ([`next_pass`]).
#[cfg_attr(not(vnni512), allow(unused_variables))]
pub(super) fn prepare(
    e: &mut Epilogue,
    plan: &Conv2dPlan<'_>,
    k: usize,
    windows: bool,
    int8_out: bool,
) -> bool {
    let n = plan.filter.n;
    if n > MAX_CHANNELS || (0..n).any(|c| plan.requant.channel(c).0 < 0) {
        return false;
    }
    let offset = plan.input_zero_point + 128;
    #[cfg(vnni512)]
    if int8_out {
        e.packed.fill(plan, k, windows, 0);
    } else {
        e.packed.fill(plan, 0, false, 0);
    }
    // Every channel, then zeros to the end of the last 16-channel block (lanes the tiles load
    // and compute but never store).
    let len = n.next_multiple_of(16).min(MAX_CHANNELS);
    for c in 0..len {
        let row = (c < n)
            .then(|| plan.weights.get(c * k..(c + 1) * k))
            .flatten();
        let (bias, m, s) = match row {
            Some(row) => {
                let sum: i32 = row.iter().map(|&w| w as i32).sum();
                let bias = plan.bias.and_then(|b| b.get(c)).copied().unwrap_or(0);
                let (m, s) = plan.requant.channel(c);
                (bias.wrapping_sub(offset.wrapping_mul(sum)), m, s)
            }
            None => (0, 0, 0),
        };
        e.bias.set(c, bias);
        e.mult.set(c, m);
        e.shift.set(c, s);
        // The odd partner's multiplier (0 past the last channel: its lane is never stored).
        #[cfg(vnni512)]
        e.lanes.set(
            c,
            s,
            if c ^ 1 < n {
                plan.requant.channel(c ^ 1).0
            } else {
                0
            },
        );
    }
    // Only now readable: `Table::prefix` relies on entries `0 .. len` being written.
    e.len = len;
    true
}

/// Packs the weights of the call's next group of output channels where [`prepare`]'s did not
/// hold them all (`packed::Weights::fill`), and says whether there is one: the caller then runs
/// every output row again, the tiles writing that group's channels. `k` as for `prepare`.
#[cfg_attr(not(vnni512), allow(unused_variables))]
pub(super) fn next_pass(e: &mut Epilogue, plan: &Conv2dPlan<'_>, k: usize) -> bool {
    #[cfg(vnni512)]
    if let Some(first) = e.packed.next() {
        let windows = e.packed.windows;
        e.packed.fill(plan, k, windows, first);
        return e.packed.ready;
    }
    false
}

/// Pixels of output row (b, oy) the tile wrote ([`row_quads`], from code built without
/// `#[target_feature]`): 0 without row sums or scratch. Its u8 patches reuse the conv's i16
/// scratch (`PIXELS · span` bytes, the same as two i16 patches); the row windows, when used,
/// lie past the plan's `scratch_bytes`.
#[allow(clippy::too_many_arguments)]
pub(super) fn row<T: ConvOut>(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    b: usize,
    oy: usize,
    out_row: &mut [T],
    scratch: &mut [u8],
    k_pad: usize,
    epilogue: Option<&Epilogue>,
) -> usize {
    let Some(ep) = epilogue else { return 0 };
    // The plan's scratch holds the portable path's two i16 patches (the u8 patches reuse
    // them); the row windows, where the caller gave `window_bytes` more, come after it.
    let head = plan.scratch_bytes.min(scratch.len());
    let Some((scratch, tail)) = scratch.split_at_mut_checked(head) else {
        return 0;
    };
    let span = PIXELS * plan.params.groups * k_pad;
    let Some((patches, _)) = take_scratch::<u8>(scratch, span) else {
        return 0;
    };
    let windows = windows_for(plan, ep, tail);
    // SAFETY: this module is compiled only under `cfg(vnni_conv)`, which core/build.rs sets only
    // when the whole build enables the features of the selected tile (avx512f, avx512bw and
    // avx512vnni for `vnni512`; avx2 and avxvnni for `vnni256`): the target CPU has them.
    unsafe { row_quads(plan, input, b, oy, out_row, patches, k_pad, ep, windows) }
}

/// The scratch for the broadcast tile's row windows and their stride, where `prepare` chose
/// them for this call (`Weights::windows`: int8 rows of whole tiles, the plan's geometry, and
/// the caller's `window_bytes` past `scratch_bytes`).
#[allow(unused_variables)]
fn windows_for<'s>(
    plan: &Conv2dPlan<'_>,
    ep: &Epilogue,
    tail: &'s mut [u8],
) -> Option<(&'s mut [u8], usize)> {
    #[cfg(all(vnni512, not(feature = "single-rounding")))]
    if ep.packed.windows {
        // `window_bytes` is the stride times the kernel rows (`Conv2dPlan::build`).
        let stride = plan.window_bytes / plan.filter.h.max(1);
        return tail.get_mut(..plan.window_bytes).map(|t| (t, stride));
    }
    None
}

/// Runs output row (b, oy) through the VNNI tile, the last tile overlapping where the width is
/// not a multiple of `PIXELS`, and returns how many pixels it wrote (the whole row, or 0 when
/// it is narrower than a tile). `patches` holds `PIXELS` u8 patches of `span` bytes
/// (every group's taps, each group padded to `k_pad`).
#[allow(clippy::too_many_arguments)]
#[cfg_attr(vnni512, target_feature(enable = "avx512f,avx512bw,avx512vnni"))]
#[cfg_attr(vnni256, target_feature(enable = "avx2,avxvnni"))]
pub(super) fn row_quads<T: ConvOut>(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    b: usize,
    oy: usize,
    out_row: &mut [T],
    patches: &mut [u8],
    k_pad: usize,
    ep: &Epilogue,
    windows: Option<(&mut [u8], usize)>,
) -> usize {
    let (fs, os, p) = (plan.filter, plan.output, plan.params);
    let k = fs.h * fs.w * fs.c;
    let span = p.groups * k_pad;
    let per_group = (fs.n / p.groups.max(1)).max(1);
    let tiles = os.w / PIXELS;
    // A row whose width is not a multiple of four ends with one more tile over its last four
    // pixels, overlapping the previous tile: those pixels are computed twice, to the same
    // bytes, instead of a slower path for the tail (a 22-wide row had 2 of its 22 pixels on the
    // portable i16 path, an 11-wide one 3 of 11).
    let tail = (os.w % PIXELS != 0 && os.w >= PIXELS).then(|| os.w - PIXELS);
    let done = if tiles == 0 { 0 } else { os.w };
    #[cfg(all(vnni512, not(feature = "single-rounding")))]
    if let Some((win, stride)) = windows {
        // Eight pixels per tile where there are at most two 16-channel blocks, six where there
        // are three: four pixels × one to three blocks are only four to twelve accumulator
        // chains, too few to cover `vpdpbusd`'s latency at two per cycle (3×3 24→24, 32→32
        // and the first conv; 48→48 at 100×100 0.93–0.96 → 0.87–0.94 ms). Eight pixels × three
        // blocks spill (24 accumulators and 8 broadcasts: 1.06–1.21 ms).
        if super::amx::enabled()
            && os.w >= super::amx::PIXELS
            && super::amx::window_row(plan, input, b, oy, out_row, ep, win, stride)
        {
            return done;
        }
        if ep.packed.blocks() <= 2 && os.w >= packed::WIDE {
            window_row::<T, { packed::WIDE }>(plan, input, b, oy, out_row, ep, win, stride);
        } else if ep.packed.blocks() == 3 && os.w >= 6 {
            window_row::<T, 6>(plan, input, b, oy, out_row, ep, win, stride);
        } else {
            window_row::<T, PIXELS>(plan, input, b, oy, out_row, ep, win, stride);
        }
        return done;
    }
    #[cfg(not(all(vnni512, not(feature = "single-rounding"))))]
    let _ = windows;
    for first in (0..tiles).map(|t| PIXELS * t).chain(tail) {
        for j in 0..PIXELS {
            gather_u8(
                plan,
                input,
                b,
                oy,
                first + j,
                part_mut(patches, j * span, span),
            );
        }
        let out = part_mut(out_row, first * os.c, PIXELS * os.c);
        #[cfg(all(vnni512, not(feature = "single-rounding")))]
        // (Weights packed with padded kernel rows are for the windows only.)
        if ep.packed.ready && !ep.packed.rows_padded && T::TYPE == super::ConvOutput::I8 {
            let pg: [&[u8]; PIXELS] = core::array::from_fn(|j| part(patches, j * span, k_pad));
            packed::pixels(plan, &ep.packed, pg, out, ep);
            continue;
        }
        let mut px = out.chunks_exact_mut(os.c.max(1));
        let (Some(o0), Some(o1), Some(o2), Some(o3)) = (px.next(), px.next(), px.next(), px.next())
        else {
            return first;
        };
        let mut outs = [o0, o1, o2, o3];
        for g in 0..p.groups {
            let pg: [&[u8]; PIXELS] =
                core::array::from_fn(|j| part(patches, j * span + g * k_pad, k_pad));
            let w = part(plan.weights, g * per_group * k, per_group * k);
            let mut rows = w.chunks_exact(k.max(1));
            let mut co = g * per_group;
            let end = co + per_group;
            // Four channels at a time, then one at a time.
            while co + 4 <= end {
                let (Some(r0), Some(r1), Some(r2), Some(r3)) =
                    (rows.next(), rows.next(), rows.next(), rows.next())
                else {
                    break;
                };
                let acc = tile::<4>(pg, [r0, r1, r2, r3], k);
                store(plan, &mut outs, co, &acc, ep);
                co += 4;
            }
            for r in rows.take(end - co) {
                store(plan, &mut outs, co, &tile::<1>(pg, [r], k), ep);
                co += 1;
            }
        }
    }
    done
}

/// Output row (b, oy) through the broadcast tile of `P` pixels reading each pixel's patch in
/// place from the row windows ([`window_tiles`]; the caller checked `os.w ≥ P`).
#[cfg(all(vnni512, not(feature = "single-rounding")))]
#[allow(clippy::too_many_arguments)]
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn window_row<T: ConvOut, const P: usize>(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    b: usize,
    oy: usize,
    out_row: &mut [T],
    ep: &Epilogue,
    win: &mut [u8],
    stride: usize,
) {
    let c = plan.output.c;
    window_tiles(plan, input, (b, oy), (win, stride), P, |win, ox0, first| {
        let out = part_mut(out_row, first * c, P * c);
        packed::pixels_windows::<T, P>(plan, &ep.packed, win, stride, ox0, out, ep);
    });
}

/// Output row (b, oy) in segments of up to `WINDOW_PIXELS` output pixels: whole tiles of
/// `pixels`, and where the width is not a multiple of it an overlapping last tile as its own
/// segment (the caller checked `os.w ≥ pixels`). Builds each segment's windows in `win`
/// (`stride` bytes per kernel row), then calls `tile(win, ox0, first)` for each of its tiles:
/// `ox0` the tile's first pixel relative to the windows, `first` its output pixel in the row.
/// The VNNI broadcast tile's and the AMX tile's row loop.
#[cfg(all(vnni512, not(feature = "single-rounding")))]
#[inline]
pub(super) fn window_tiles(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    (b, oy): (usize, usize),
    (win, stride): (&mut [u8], usize),
    pixels: usize,
    mut tile: impl FnMut(&[u8], usize, usize),
) {
    let (fs, os, p) = (plan.filter, plan.output, plan.params);
    let px = pixels.max(1);
    let tiles = os.w / px;
    let tail = (os.w % px != 0 && os.w >= px).then(|| os.w - px);
    let per_segment = (super::WINDOW_PIXELS / px).max(1);
    let segments = (0..tiles)
        .step_by(per_segment)
        .map(|t| (px * t, per_segment.min(tiles - t)))
        .chain(tail.map(|first| (first, 1)));
    for (first, count) in segments {
        let cols = (px * count - 1) * p.stride_w + fs.w;
        build_windows(plan, input, b, oy, first * p.stride_w, cols, win, stride);
        for i in 0..count {
            tile(win, px * i, first + px * i);
        }
    }
}

/// Corrects, biases and requantizes `acc[pixel][r]` into channel `co + r` of each pixel from
/// the epilogue tables: four channels × two pixels per eight-lane requantization when `R = 4`,
/// one by one otherwise.
#[inline]
#[cfg_attr(vnni512, target_feature(enable = "avx512f,avx512bw,avx512vnni"))]
#[cfg_attr(vnni256, target_feature(enable = "avx2,avxvnni"))]
fn store<T: ConvOut, const R: usize>(
    plan: &Conv2dPlan<'_>,
    outs: &mut [&mut [T]; PIXELS],
    co: usize,
    acc: &[[i32; R]; PIXELS],
    ep: &Epilogue,
) {
    // AVX-512: the tile's sixteen sums (pixel-major) in one vector, requantized at once.
    #[cfg(all(vnni512, not(feature = "single-rounding")))]
    if R == 4 && T::TYPE == super::ConvOutput::I8 {
        use crate::kernels::avx512_util::{requantize_prepared, Lanes};
        use core::arch::x86_64::{_mm512_add_epi32, _mm512_cvtepi32_epi8};
        let sums: [i32; 16] = core::array::from_fn(|l| {
            acc.get(l / 4)
                .and_then(|a| a.get(l % 4))
                .copied()
                .unwrap_or(0)
        });
        let rep = |t: &[i32]| -> Lanes {
            let q = chunk_at::<4, i32>(t, co).copied().unwrap_or([0; 4]);
            bytemuck::cast::<[i32; 16], Lanes>(core::array::from_fn(|l| q[l % 4]))
        };
        let rq = &plan.requant;
        let biased = _mm512_add_epi32(bytemuck::cast(sums), rep(ep.bias()));
        let (zp, lo, hi) = (rq.output_zero_point, rq.act_min, rq.act_max);
        let parts = ep.shift_parts().map(rep);
        // The odd lanes' multipliers from `mult` itself: `co` need not be even here (a group
        // of eleven channels starts at channel 11), so `mult_odd`'s pairs do not line up.
        let q = chunk_at::<4, i32>(ep.mult(), co).copied().unwrap_or([0; 4]);
        let m_odd = bytemuck::cast::<[i32; 16], Lanes>(core::array::from_fn(|l| q[(l ^ 1) % 4]));
        let y = requantize_prepared(biased, rep(ep.mult()), m_odd, parts, zp, lo, hi);
        // In the int8 range already: `vpmovdb` truncates to the same bytes.
        let bytes: [i8; 16] = bytemuck::cast(_mm512_cvtepi32_epi8(y));
        for (p, o) in outs.iter_mut().enumerate() {
            let o: &mut [i8] = bytemuck::try_cast_slice_mut(o).unwrap_or(&mut []);
            if let (Some(d), Some(v)) = (o.get_mut(co..co + 4), bytes.get(4 * p..4 * p + 4)) {
                d.copy_from_slice(v);
            }
        }
        return;
    }
    if R == 4 {
        // The four channels' table entries, twice (two pixels per eight lanes).
        let twice = |t: &[i32]| -> [i32; 8] {
            let q = chunk_at::<4, i32>(t, co).copied().unwrap_or([0; 4]);
            core::array::from_fn(|l| q[l % 4])
        };
        let (bias, m, s) = (twice(ep.bias()), twice(ep.mult()), twice(ep.shift()));
        let (first, second) = outs.split_at_mut(2);
        for (pair, a) in [first, second].into_iter().zip(acc.chunks_exact(2)) {
            let lanes: [i32; 8] = core::array::from_fn(|l| {
                a.get(l / 4)
                    .and_then(|row| row.get(l % 4))
                    .copied()
                    .unwrap_or(0)
            });
            let biased = wide::i32x8::from(lanes) + wide::i32x8::from(bias);
            let y = T::finish_prepared(plan, biased, m, s);
            for (j, o) in pair.iter_mut().enumerate() {
                if let (Some(d), Some(v)) = (o.get_mut(co..co + 4), y.get(4 * j..4 * j + 4)) {
                    d.copy_from_slice(v);
                }
            }
        }
        return;
    }
    let rq = &plan.requant;
    for (o, a) in outs.iter_mut().zip(acc) {
        for (r, &v) in a.iter().enumerate() {
            let c = co + r;
            let at = |t: &[i32]| t.get(c).copied().unwrap_or(0);
            if let Some(d) = o.get_mut(c) {
                let biased = v.wrapping_add(at(ep.bias()));
                let (zp, lo, hi) = (rq.output_zero_point, rq.act_min, rq.act_max);
                let q = crate::fixed::requantize(biased, at(ep.mult()), at(ep.shift()), zp, lo, hi);
                *d = T::from_requantized(q);
            }
        }
    }
}

/// Gathers output pixel (b, oy, ox)'s receptive field as `x + 128` bytes (`zp + 128` where the
/// window leaves the input), in the layout of [`super::simd`]'s i16 patch (its walk).
#[inline]
fn gather_u8(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    b: usize,
    oy: usize,
    ox: usize,
    patch: &mut [u8],
) {
    let outside = (plan.input_zero_point + 128) as u8;
    super::simd::gather_into(plan, input, b, oy, ox, patch, outside, flip_sign);
}

/// The row windows of output row (b, oy), padded input columns `x0 .. x0 + cols` (see
/// `super::RowWindows`): kernel row `ky`'s input row as `x + 128` bytes from `ky·stride`, the
/// columns in the padding and rows outside the input as `zp + 128`. (The slack past
/// `cols·cin` is never multiplied by a non-zero weight, so it is left as it is.)
#[cfg(all(vnni512, not(feature = "single-rounding")))]
#[allow(clippy::too_many_arguments)]
#[inline]
pub(super) fn build_windows(
    plan: &Conv2dPlan<'_>,
    input: &[i8],
    b: usize,
    oy: usize,
    x0: usize,
    cols: usize,
    win: &mut [u8],
    stride: usize,
) {
    let (is, fs, p) = (plan.input, plan.filter, plan.params);
    let outside = (plan.input_zero_point + 128) as u8;
    let c = is.c;
    // The columns of the input proper: padded columns `left .. left + w`.
    let (left, end) = (p.padding.left, p.padding.left + is.w);
    // The window's columns inside the input: `lo .. hi`, with `x0 ≤ lo ≤ hi ≤ x0 + cols`
    // (empty where the window lies in the padding; then `lo` may be below `left`, and the
    // source offset saturates: nothing is read).
    let lo = x0.max(left).min(x0 + cols);
    let hi = (x0 + cols).min(end).max(lo);
    for ky in 0..fs.h {
        let buf = part_mut(win, ky * stride, cols * c);
        let iy = (oy * p.stride_h + ky * p.dilation_h) as isize - p.padding.top as isize;
        if iy < 0 || iy >= is.h as isize {
            buf.fill(outside);
            continue;
        }
        let (pad_left, rest) = buf.split_at_mut(((lo - x0) * c).min(buf.len()));
        pad_left.fill(outside);
        let (mid, pad_right) = rest.split_at_mut(((hi - lo) * c).min(rest.len()));
        let src = is.offset(b, iy as usize, lo.saturating_sub(left), 0);
        flip_sign(mid, part(input, src, (hi - lo) * c));
        pad_right.fill(outside);
    }
}

/// `dst[i] = src[i] + 128` as u8 (`x ^ 0x80`): 32 bytes per vector op (`wide`, AVX2 here), then
/// 8 per u64 word, then bytes (kernel rows are `kw·cin` bytes: 144, 72, 9 on the shipped model,
/// so most of a tail is words, not bytes).
#[inline]
fn flip_sign(dst: &mut [u8], src: &[i8]) {
    let (d32, d_tail) = dst.as_chunks_mut::<32>();
    let (s32, s_tail) = src.as_chunks::<32>();
    let flip = wide::u8x32::splat(0x80);
    for (d, s) in d32.iter_mut().zip(s32) {
        let s: [u8; 32] = bytemuck::cast(*s);
        *d = (wide::u8x32::from(s) ^ flip).to_array();
    }
    let (d8, d_tail) = d_tail.as_chunks_mut::<8>();
    let (s8, s_tail) = s_tail.as_chunks::<8>();
    for (d, s) in d8.iter_mut().zip(s8) {
        let s: [u8; 8] = bytemuck::cast(*s);
        *d = (u64::from_ne_bytes(s) ^ 0x8080_8080_8080_8080).to_ne_bytes();
    }
    for (d, &s) in d_tail.iter_mut().zip(s_tail) {
        *d = s as u8 ^ 0x80;
    }
}

/// `acc[p][r] = Σ_i patch_p[i] · row_r[i]` over the `k` bytes of each row (u8 × i8), one
/// vector of [`lanes::BYTES`] bytes per step.
#[inline]
#[cfg_attr(vnni512, target_feature(enable = "avx512f,avx512bw,avx512vnni"))]
#[cfg_attr(vnni256, target_feature(enable = "avx2,avxvnni"))]
fn tile<const R: usize>(patch: [&[u8]; PIXELS], rows: [&[i8]; R], k: usize) -> [[i32; R]; PIXELS] {
    let mut acc = [[lanes::zero(); R]; PIXELS];
    let mut at = 0;
    while at < k {
        let len = (k - at).min(lanes::BYTES);
        let w: [lanes::V; R] =
            core::array::from_fn(|r| lanes::load(bytemuck::cast_slice(rows[r]), at, len));
        for (a, p) in acc.iter_mut().zip(&patch) {
            let x = lanes::load(p, at, len);
            for (a, &w) in a.iter_mut().zip(&w) {
                *a = lanes::dpbusd(*a, x, w);
            }
        }
        at += lanes::BYTES;
    }
    if R == 4 {
        let quad = acc.map(|a| [a[0], a[1 % R], a[2 % R], a[3 % R]]);
        let s = lanes::reduce16(quad);
        return core::array::from_fn(|p| core::array::from_fn(|r| s[4 * p + r]));
    }
    acc.map(|a| a.map(|v| lanes::reduce4([v, lanes::zero(), lanes::zero(), lanes::zero()])[0]))
}

/// The broadcast tile (AVX-512, one group, int8 out): weights packed once per call as
/// `[16-channel block][k/4][16 channels × 4 bytes]`, so one `vpdpbusd` of a pixel's broadcast
/// patch dword against one 64-byte weight vector advances sixteen output channels by four
/// taps. Four pixels × up to four blocks (sixteen zmm accumulators) per pass; the sums come out
/// as sixteen consecutive channels of one pixel, so there is no horizontal reduction and the
/// epilogue loads its tables contiguously. Weight bytes past `k` and past the last channel are
/// zero, so the patch bytes past `k` (not cleared) multiply zero.
#[cfg(vnni512)]
#[cfg_attr(feature = "single-rounding", allow(dead_code))] // see `Epilogue::packed`
pub(crate) mod packed {
    use super::{Epilogue, PIXELS};
    use crate::kernels::avx512_util::{load16, requantize_prepared};
    use crate::kernels::conv::{Conv2dPlan, ConvOut};
    use core::arch::x86_64::*;

    /// Bytes of packed weights a call may hold on the stack, inside the epilogue tables
    /// (`conv::INLINE_PACKED_BYTES`; more only in the caller's scratch, see
    /// `Conv2dPlan::packed_bytes`).
    pub const BYTES: usize = crate::kernels::conv::INLINE_PACKED_BYTES;

    /// The packed bytes, on a cache-line boundary: the tile loads them 64 at a time, and
    /// where the frame put them off a line every load split two (1×1 256→256 6.0 → 7.8 ms
    /// when building them in the caller's frame moved them).
    /// Not zeroed up front: [`Weights::fill`] zeroes and writes the `len` bytes a call packs
    /// (a few KiB for most convs), and only those are read.
    #[repr(C, align(64))]
    struct Lines([core::mem::MaybeUninit<u8>; BYTES]);

    /// Packed weights of one call: in `bytes`, or where they are larger than it and the
    /// caller's scratch has `Conv2dPlan::packed_bytes` for them, all at once in `scratch`.
    pub struct Weights<'s> {
        bytes: Lines,
        /// The caller's scratch for packed weights larger than `bytes` (at least
        /// `packed_bytes`: 64 more than they take, for a cache-line boundary).
        scratch: Option<&'s mut [u8]>,
        /// The packed weights are in `scratch` (from its first cache-line boundary).
        in_scratch: bool,
        /// Bytes written (by [`Weights::fill`]).
        len: usize,
        /// Dwords per weight row (`⌈k/4⌉`).
        k4: usize,
        /// Blocks of sixteen output channels packed (this pass's).
        blocks: usize,
        /// The first of them (the pass's first output channel over 16).
        first: usize,
        /// Blocks of the whole plan (`⌈cout/16⌉`).
        total: usize,
        /// Packed (one block fits and the plan has one group).
        pub ready: bool,
        /// The call reads its patches from row windows (`conv::RowWindows`).
        pub windows: bool,
        /// Each kernel row padded to whole dwords (`⌈kw·cin/4⌉`, zero weights in the padding),
        /// for the windows, where `kw·cin` is not a multiple of 4 and there are several rows:
        /// a row window's dwords then line up with the weights' (k = 27 first conv: 9-byte rows
        /// as 12). The im2col patches do not fit this layout.
        pub rows_padded: bool,
    }

    impl<'s> Weights<'s> {
        /// Nothing packed yet (`ready` false, no byte readable).
        #[inline(always)]
        pub fn uninit() -> Self {
            Weights {
                bytes: Lines([const { core::mem::MaybeUninit::uninit() }; BYTES]),
                scratch: None,
                in_scratch: false,
                len: 0,
                k4: 0,
                blocks: 0,
                first: 0,
                total: 0,
                ready: false,
                windows: false,
                rows_padded: false,
            }
        }

        /// Blocks of sixteen output channels packed (this pass's).
        pub fn blocks(&self) -> usize {
            self.blocks
        }

        /// The first packed block: the tiles write channels from `16·first`.
        pub fn first(&self) -> usize {
            self.first
        }

        /// The block the next pass starts from, where the plan's blocks did not all fit this
        /// one (see [`Weights::fill`]).
        pub fn next(&self) -> Option<usize> {
            let next = self.first + self.blocks;
            (self.ready && next < self.total).then_some(next)
        }

        /// Dwords per weight row.
        pub fn k4(&self) -> usize {
            self.k4
        }

        /// Gives the packing the caller's scratch for weights larger than the stack buffer
        /// (before [`Weights::fill`]; see `Conv2dPlan::packed_bytes`).
        pub fn use_scratch(&mut self, scratch: &'s mut [u8]) {
            self.scratch = Some(scratch);
        }

        /// The caller's scratch from its first cache-line boundary (the tiles load 64 bytes
        /// at a time; a load across two lines is two).
        fn aligned_scratch(&mut self) -> &mut [u8] {
            let s = self.scratch.as_deref_mut().unwrap_or(&mut []);
            let skip = s.as_ptr().align_offset(64).min(s.len());
            s.get_mut(skip..).unwrap_or(&mut [])
        }

        /// The packed bytes: block `b`'s dword `d` of its sixteen channels at `(b·k4 + d)·64`
        /// (`blocks·k4·64` of them once packed, none before).
        pub fn bytes(&self) -> &[u8] {
            if self.in_scratch {
                let s = self.scratch.as_deref().unwrap_or(&[]);
                let skip = s.as_ptr().align_offset(64).min(s.len());
                return s.get(skip..skip + self.len).unwrap_or(&[]);
            }
            let len = self.len.min(BYTES);
            // SAFETY: `fill` wrote bytes `0 .. len` before setting `len`; `MaybeUninit<u8>` has
            // `u8`'s layout, and the slice borrows `self`.
            unsafe { core::slice::from_raw_parts(self.bytes.0.as_ptr().cast::<u8>(), len) }
        }

        /// Packs the plan's weights from block `first` on: all of them where they fit
        /// [`BYTES`] or the caller's scratch ([`Weights::use_scratch`]), otherwise as many
        /// whole blocks as fit `BYTES` (a multiple of four where at least four fit: the
        /// tiles' passes). The `blocks·k4·64` bytes are zeroed, then each weight written
        /// (every byte not written is a zero weight). Where they do not all fit, the call runs
        /// in passes over groups of output channels, each packed in turn ([`Weights::next`]),
        /// and every pass builds the row windows again: the paper's 3×3 336→256 fuser is
        /// 774 KB of packed weights, two blocks (96 KiB) per pass, 13.5 ms in one pass from
        /// the scratch against 21 ms in eight (`build_windows` 23 % of those samples).
        /// `windows`: the caller's decision (`simd::grouped`: the plan has `window_bytes`,
        /// the scratch holds them, int8 rows of whole tiles).
        pub fn fill(&mut self, plan: &Conv2dPlan<'_>, k: usize, windows: bool, first: usize) {
            let fs = plan.filter;
            let row = fs.w * fs.c;
            let rows_padded = windows && fs.h > 1 && !row.is_multiple_of(4);
            let k4 = if rows_padded {
                fs.h * row.div_ceil(4)
            } else {
                k.div_ceil(4)
            };
            let total = fs.n.div_ceil(16);
            let all = (total - first.min(total)) * k4 * 64;
            let in_scratch = all > BYTES && self.aligned_scratch().len() >= all;
            let fit = match BYTES / (k4 * 64).max(1) {
                _ if in_scratch => total,
                fit if fit >= 4 => fit - fit % 4,
                fit => fit,
            };
            let blocks = fit.min(total.saturating_sub(first));
            (self.k4, self.blocks, self.rows_padded) = (k4, blocks, rows_padded);
            (self.first, self.total, self.in_scratch) = (first, total, false);
            (self.ready, self.windows, self.len) = (false, false, 0);
            // A partial last block leaves lanes idle, but since the tile's loop lost its bounds
            // checks the broadcast tile is faster even so: 3×3 24→24 at 48×88 (one block and
            // a half) 0.31 ms against the four-channel tile's 0.35 (it was 0.41 vs 0.37).
            if plan.params.groups != 1 || blocks == 0 || k == 0 {
                return;
            }
            let len = k4 * 64 * blocks;
            let layout = Layout {
                k,
                k4,
                row,
                rows_padded,
                first,
                blocks,
            };
            if in_scratch {
                let Some(dst) = self.aligned_scratch().get_mut(..len) else {
                    return;
                };
                layout.pack(plan.weights, dst, |o, x| *o = x);
            } else {
                let Some(dst) = self.bytes.0.get_mut(..len) else {
                    return;
                };
                layout.pack(plan.weights, dst, |o, x| {
                    o.write(x);
                });
            }
            (self.len, self.in_scratch) = (len, in_scratch);
            self.ready = true;
            self.windows = windows;
        }
    }

    /// Where [`Weights::fill`] puts each weight: `k` per row, packed as `k4` dwords (kernel
    /// rows of `row` bytes each padded to whole dwords where `rows_padded`), blocks `first ..
    /// first + blocks`.
    struct Layout {
        k: usize,
        k4: usize,
        row: usize,
        rows_padded: bool,
        first: usize,
        blocks: usize,
    }

    impl Layout {
        /// Writes the packed bytes into `dst` (`blocks·k4·64` of them) with `set` (the stack
        /// buffer is `MaybeUninit`, the caller's scratch plain bytes), one 64-byte line — one
        /// dword of sixteen channels — at a time: each channel's dword read as one `u32` where
        /// its four bytes are weights (zeros past its kernel row, its `k`, or the plan's
        /// channels). Every byte of those lines is written once. (Byte by byte after zeroing the whole
        /// buffer, the packing was 3 % of the shipped model's samples: it runs every call.)
        fn pack<E>(&self, weights: &[i8], dst: &mut [E], set: impl Fn(&mut E, u8)) {
            let (k, k4, row) = (self.k, self.k4.max(1), self.row.max(1));
            // Dwords per kernel row where each row starts a dword.
            let per_row = row.div_ceil(4);
            // (`dst` is `blocks·k4` lines: the callers cut it so.)
            for (i, line) in dst.chunks_mut(64).take(self.blocks * k4).enumerate() {
                let (b, d) = (i / k4, i % k4);
                // Dword `d`'s bytes `start .. end` of a channel's `k` weights (empty past them).
                let (start, end) = if self.rows_padded {
                    let (ky, dd) = (d / per_row, d % per_row);
                    (ky * row + 4 * dd, ky * row + (4 * dd + 4).min(row))
                } else {
                    (4 * d, 4 * d + 4)
                };
                let end = end.min(k).max(start);
                let mut dwords = [0u32; 16];
                for (lane, dw) in dwords.iter_mut().enumerate() {
                    let co = 16 * (self.first + b) + lane;
                    let at = co * k;
                    *dw = match weights.get(at + start..at + end) {
                        Some(&[a, b, c, e]) => {
                            u32::from_le_bytes([a as u8, b as u8, c as u8, e as u8])
                        }
                        Some(part) => part
                            .iter()
                            .rev()
                            .fold(0u32, |v, &x| (v << 8) | x as u8 as u32),
                        None => 0,
                    };
                }
                let bytes: [u8; 64] = bytemuck::cast(dwords.map(u32::to_le));
                for (o, &x) in line.iter_mut().zip(&bytes) {
                    set(o, x);
                }
            }
        }
    }

    /// `weights` (rows of `k`) packed into `dst` as the tiles read them, every row `k4` dwords
    /// (`k4 ≥ ⌈k/4⌉`; zero weights past `k`), all `blocks` blocks of sixteen rows: for the
    /// deformable conv's AMX tile (`deform/amx.rs`), whose samples are not row windows.
    pub(crate) fn pack_rows(weights: &[i8], k: usize, k4: usize, blocks: usize, dst: &mut [u8]) {
        let layout = Layout {
            k,
            k4,
            row: k,
            rows_padded: false,
            first: 0,
            blocks,
        };
        layout.pack(weights, dst, |o, x| *o = x);
    }

    /// Pixels of the wide broadcast tile (at most two blocks, see `window_row`).
    pub const WIDE: usize = 8;

    /// All output channels of four pixels from their u8 patches, into `out` (the four pixels'
    /// channels, contiguous).
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    pub(in crate::kernels::conv) fn pixels<T: ConvOut>(
        plan: &Conv2dPlan<'_>,
        w: &Weights,
        patches: [&[u8]; PIXELS],
        out: &mut [T],
        ep: &Epilogue,
    ) {
        let mut b0 = 0;
        while b0 < w.blocks {
            let all = (0, w.k4);
            match w.blocks - b0 {
                1 => finish(
                    plan,
                    out,
                    w.first + b0,
                    &kernel_into(zeros::<1, PIXELS>(), w, patches, b0, all),
                    ep,
                ),
                2 => finish(
                    plan,
                    out,
                    w.first + b0,
                    &kernel_into(zeros::<2, PIXELS>(), w, patches, b0, all),
                    ep,
                ),
                3 => finish(
                    plan,
                    out,
                    w.first + b0,
                    &kernel_into(zeros::<3, PIXELS>(), w, patches, b0, all),
                    ep,
                ),
                _ => finish(
                    plan,
                    out,
                    w.first + b0,
                    &kernel_into(zeros::<4, PIXELS>(), w, patches, b0, all),
                    ep,
                ),
            }
            b0 += 4;
        }
    }

    /// All output channels of the `P` pixels from `ox0` of an output row, into `out` (their
    /// channels, contiguous), their patches read in place from the row windows `win` (`stride`
    /// bytes per kernel row, see `conv::RowWindows`): per block pass, kernel row `ky` of pixel
    /// `j` is the run of `⌈kw·cin/4⌉` dwords at `ky·stride + (ox0 + j)·stride_w·cin`, against
    /// weight dwords from `ky·⌈kw·cin/4⌉` — the im2col patch's dwords exactly, because kernel
    /// rows are whole dwords (or there is one); a last partial dword's extra bytes meet zero
    /// weights.
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    pub(in crate::kernels::conv) fn pixels_windows<T: ConvOut, const P: usize>(
        plan: &Conv2dPlan<'_>,
        w: &Weights,
        win: &[u8],
        stride: usize,
        ox0: usize,
        out: &mut [T],
        ep: &Epilogue,
    ) {
        let mut b0 = 0;
        while b0 < w.blocks {
            let at = (win, stride, ox0, b0);
            match w.blocks - b0 {
                1 => finish(
                    plan,
                    out,
                    w.first + b0,
                    &window_pass::<1, P>(plan, w, at),
                    ep,
                ),
                2 => finish(
                    plan,
                    out,
                    w.first + b0,
                    &window_pass::<2, P>(plan, w, at),
                    ep,
                ),
                3 => finish(
                    plan,
                    out,
                    w.first + b0,
                    &window_pass::<3, P>(plan, w, at),
                    ep,
                ),
                _ => finish(
                    plan,
                    out,
                    w.first + b0,
                    &window_pass::<4, P>(plan, w, at),
                    ep,
                ),
            }
            b0 += 4;
        }
    }

    /// Blocks `b0 .. b0 + B` of the `P` pixels from `ox0` (`at = (win, stride, ox0, b0)`),
    /// over every kernel row's window (accumulators passed by value, so they stay in
    /// registers).
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    fn window_pass<const B: usize, const P: usize>(
        plan: &Conv2dPlan<'_>,
        w: &Weights,
        (win, stride, ox0, b0): (&[u8], usize, usize, usize),
    ) -> [[__m512i; B]; P] {
        let (fs, p) = (plan.filter, plan.params);
        let r4 = (fs.w * fs.c).div_ceil(4);
        let step = p.stride_w * fs.c;
        let mut acc = zeros::<B, P>();
        for ky in 0..fs.h {
            let src: [&[u8]; P] = core::array::from_fn(|j| {
                let at = ky * stride + (ox0 + j) * step;
                win.get(at..at + 4 * r4).unwrap_or(&[])
            });
            acc = kernel_into::<B, P>(acc, w, src, b0, (ky * r4, r4));
        }
        acc
    }

    /// Zeroed accumulators of `P` pixels × `B` blocks.
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn zeros<const B: usize, const P: usize>() -> [[__m512i; B]; P] {
        [[_mm512_setzero_si512(); B]; P]
    }

    /// `acc[p][b]` plus the products of pixel `p`'s patch dwords (`patches[p]`, up to `n`)
    /// with weight dwords `kd0 .. kd0 + n` of blocks `b0 .. b0 + B` (`(kd0, n) = dwords`).
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    fn kernel_into<const B: usize, const P: usize>(
        mut acc: [[__m512i; B]; P],
        w: &Weights,
        patches: [&[u8]; P],
        b0: usize,
        (kd0, n): (usize, usize),
    ) -> [[__m512i; B]; P] {
        let k4 = w.k4;
        // Each pixel's patch as dwords and each block's weight rows as 64-byte chunks, all cut
        // to one length `n` up front: the loop below then has no bounds checks or branches, and
        // the broadcasts stay `vpbroadcastd` loads (with a branch between the patch load and
        // its use, LLVM split them into `vmovd` + a shuffle-port `vpbroadcastd`, which
        // competes with `vpdpbusd` for port 5).
        let px = patches.map(|p| p.as_chunks::<4>().0);
        let (chunks, _) = w.bytes().as_chunks::<64>();
        let n = n.min(k4.saturating_sub(kd0));
        let rows: [&[[u8; 64]]; B] = core::array::from_fn(|b| {
            let at = (b0 + b) * k4 + kd0;
            chunks.get(at..at + n).unwrap_or(&[])
        });
        let n = px
            .iter()
            .map(|p| p.len())
            .chain(rows.iter().map(|r| r.len()))
            .fold(n, usize::min);
        // n ≤ every length. Indexed checked, the loop kept a compare and branch per pixel
        // and dword (LLVM does not carry the slices' lengths through the arrays), and the
        // branches split each broadcast into `vmovd` + a port-5 `vpbroadcastd`: the 8-pixel
        // tile ran 3×3 24→24 in 255 µs against the 4-pixel tile's 190.
        for kd in 0..n {
            // SAFETY: `kd < n` and `n` is at most every `px[j].len()` and `rows[b].len()`
            // (the fold above), so both reads are in bounds.
            let x: [__m512i; P] = core::array::from_fn(|j| {
                let d = unsafe { *px[j].get_unchecked(kd) };
                _mm512_set1_epi32(i32::from_ne_bytes(d))
            });
            for (b, row) in rows.iter().enumerate() {
                // SAFETY: as above.
                let wv: __m512i = bytemuck::cast(unsafe { *row.get_unchecked(kd) });
                for (a, &x) in acc.iter_mut().zip(&x) {
                    a[b] = _mm512_dpbusd_epi32(a[b], x, wv);
                }
            }
        }
        acc
    }

    /// Requantizes `acc` into each pixel's output channels from block `b0` (of the plan's:
    /// channels from `16·b0`).
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    pub(in crate::kernels::conv) fn finish<T: ConvOut, const B: usize, const P: usize>(
        plan: &Conv2dPlan<'_>,
        out: &mut [T],
        b0: usize,
        acc: &[[__m512i; B]; P],
        ep: &Epilogue,
    ) {
        let rq = &plan.requant;
        let (zp, lo, hi) = (rq.output_zero_point, rq.act_min, rq.act_max);
        let cout = plan.filter.n;
        for b in 0..B {
            let co = (b0 + b) * 16;
            let table = |t: &[i32]| -> __m512i { load16(t, co) };
            let (bias, m) = (table(ep.bias()), table(ep.mult()));
            let m_odd = table(ep.lanes(|t| &t.mult_odd));
            let parts = ep.shift_parts().map(table);
            let n = cout.saturating_sub(co).min(16);
            let out: &mut [i8] = bytemuck::try_cast_slice_mut(&mut *out).unwrap_or(&mut []);
            let mut rows = out.chunks_exact_mut(cout.max(1));
            let mut sums = acc.as_slice();
            // A block of at most eight channels (the last of 24, 40 or 6 outputs) is requantized
            // two pixels per vector: lanes 0..8 the first pixel's channels, 8..16 the next's,
            // the tables' first eight lanes doubled to match (both halves are the same
            // channels, and each 64-bit lane keeps its even/odd pair). Half the vectors for
            // that block. (AMX tiles only, sixteen pixels: on the 8-pixel VNNI tile of the first
            // conv, 3 → 24 channels, it measured 88 → 93 µs, against 139–141 → 94 µs for the AMX
            // 1×1 48 → 6 head.)
            if n <= 8 && P >= 16 {
                let dup = |v: __m512i| _mm512_shuffle_i64x2::<0b01_00_01_00>(v, v);
                let (bias2, m2, m_odd2, parts2) = (dup(bias), dup(m), dup(m_odd), parts.map(dup));
                let (pairs, rest) = acc.as_chunks::<2>();
                for [a0, a1] in pairs {
                    let (Some(o0), Some(o1)) = (rows.next(), rows.next()) else {
                        break;
                    };
                    let both = _mm512_shuffle_i64x2::<0b01_00_01_00>(a0[b], a1[b]);
                    let biased = _mm512_add_epi32(both, bias2);
                    let y = requantize_prepared(biased, m2, m_odd2, parts2, zp, lo, hi);
                    let bytes: [i8; 16] = bytemuck::cast(_mm512_cvtepi32_epi8(y));
                    let second: [i8; 16] = core::array::from_fn(|i| bytes[(i + 8) % 16]);
                    super::store_partial(o0.get_mut(co..).unwrap_or(&mut []), &bytes, n);
                    super::store_partial(o1.get_mut(co..).unwrap_or(&mut []), &second, n);
                }
                sums = rest;
            }
            for (o, a) in rows.zip(sums) {
                let biased = _mm512_add_epi32(a[b], bias);
                let y = requantize_prepared(biased, m, m_odd, parts, zp, lo, hi);
                let bytes: [i8; 16] = bytemuck::cast(_mm512_cvtepi32_epi8(y));
                // A whole block is one 16-byte store; a partial one 8, 4 and 1 bytes at a time
                // (a variable-length `copy_from_slice` was a `memmove` call, 7 % of the 3×3
                // 24→24 samples; byte by byte, its 8-channel half block was 5 %).
                match o
                    .get_mut(co..co + 16)
                    .and_then(|d| <&mut [i8; 16]>::try_from(d).ok())
                {
                    Some(d) if n == 16 => *d = bytes,
                    _ => super::store_partial(o.get_mut(co..).unwrap_or(&mut []), &bytes, n),
                }
            }
        }
    }
}

/// The first `n` (< 16) of `bytes` into `dst` (as far as it reaches): at most one copy each of
/// 8, 4, 2 and 1 bytes, each of a fixed size. (Loops over 8- and 4-byte chunks were turned
/// into a `memcpy` call: 6 % of the first conv's samples, whose 24 channels end in a block of
/// 8.)
#[cfg(vnni512)]
#[cfg_attr(feature = "single-rounding", allow(dead_code))]
#[inline(always)]
fn store_partial(dst: &mut [i8], bytes: &[i8; 16], n: usize) {
    let len = n.min(dst.len()).min(16);
    let mut at = 0;
    copy_fixed::<8>(dst, bytes, len, &mut at);
    copy_fixed::<4>(dst, bytes, len, &mut at);
    copy_fixed::<2>(dst, bytes, len, &mut at);
    copy_fixed::<1>(dst, bytes, len, &mut at);
}

/// `dst[*at .. *at + W] = bytes[*at .. *at + W]` and `*at += W` where `*at + W ≤ len` (and both
/// reach); nothing otherwise.
#[cfg(vnni512)]
#[cfg_attr(feature = "single-rounding", allow(dead_code))]
#[inline(always)]
fn copy_fixed<const W: usize>(dst: &mut [i8], bytes: &[i8; 16], len: usize, at: &mut usize) {
    if *at + W > len {
        return;
    }
    let d = dst
        .get_mut(*at..*at + W)
        .and_then(|d| <&mut [i8; W]>::try_from(d).ok());
    let s = bytes
        .get(*at..*at + W)
        .and_then(|s| <&[i8; W]>::try_from(s).ok());
    if let (Some(d), Some(s)) = (d, s) {
        *d = *s;
        *at += W;
    }
}

/// AVX-512 VNNI: 64-byte `zmm` steps, masked loads for the row tail.
#[cfg(vnni512)]
pub(crate) mod lanes {
    use core::arch::x86_64::*;

    /// One vector.
    pub type V = __m512i;
    /// Bytes per vector (u8 × i8 products per `dpbusd`).
    pub const BYTES: usize = 64;

    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    pub fn zero() -> V {
        _mm512_setzero_si512()
    }

    /// 64 bytes of `s` from `at`, or the first `len < 64` of them with the rest zero (a masked
    /// load: the bytes past `len` are not read). Zero if `s` is shorter (never: the plan sized it).
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    pub fn load(s: &[u8], at: usize, len: usize) -> V {
        match s.get(at..at + len) {
            // SAFETY: `full` is 64 readable bytes (`get` checked the range).
            Some(full) if len == BYTES => unsafe { _mm512_loadu_si512(full.as_ptr().cast()) },
            // SAFETY: the mask selects the first `len < 64` bytes, all inside `part` (checked
            // by `get`); masked-off bytes are not accessed (AVX-512 fault suppression).
            Some(part) => unsafe {
                _mm512_maskz_loadu_epi8((1u64 << len) - 1, part.as_ptr().cast())
            },
            None => _mm512_setzero_si512(),
        }
    }

    /// `acc + Σ_4 u8·i8` per i32 lane.
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    pub fn dpbusd(acc: V, x: V, w: V) -> V {
        _mm512_dpbusd_epi32(acc, x, w)
    }

    /// The unpack stage of a four-vector reduction: lane `r` of every 128-bit block holds a
    /// partial sum of `a[r]` (the four blocks together sum to its horizontal sum).
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    fn blocks(a: [V; 4]) -> V {
        let t0 = _mm512_add_epi32(
            _mm512_unpacklo_epi32(a[0], a[1]),
            _mm512_unpackhi_epi32(a[0], a[1]),
        );
        let t1 = _mm512_add_epi32(
            _mm512_unpacklo_epi32(a[2], a[3]),
            _mm512_unpackhi_epi32(a[2], a[3]),
        );
        _mm512_add_epi32(_mm512_unpacklo_epi64(t0, t1), _mm512_unpackhi_epi64(t0, t1))
    }

    /// The four horizontal sums of four vectors: [`blocks`], then the four blocks are added.
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    pub fn reduce4(a: [V; 4]) -> [i32; 4] {
        let u = blocks(a);
        let h = _mm256_add_epi32(_mm512_castsi512_si256(u), _mm512_extracti64x4_epi64::<1>(u));
        let q = _mm_add_epi32(_mm256_castsi256_si128(h), _mm256_extracti128_si256::<1>(h));
        [
            _mm_extract_epi32::<0>(q),
            _mm_extract_epi32::<1>(q),
            _mm_extract_epi32::<2>(q),
            _mm_extract_epi32::<3>(q),
        ]
    }

    /// The horizontal sums of a 4 × 4 tile of vectors, `out[4p + r] = Σ a[p][r]`: per pixel
    /// [`blocks`] leaves four 128-bit blocks of partial sums; a 4 × 4 transpose of blocks
    /// (`vshufi32x4`) and two adds finish all sixteen in one vector, without extracting lanes
    /// one by one.
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    pub fn reduce16(a: [[V; 4]; 4]) -> [i32; 16] {
        let [u0, u1, u2, u3] = [blocks(a[0]), blocks(a[1]), blocks(a[2]), blocks(a[3])];
        // [u0.b0 + u0.b2, u0.b1 + u0.b3, u1.b0 + u1.b2, u1.b1 + u1.b3], and for u2, u3.
        let pair = |x: V, y: V| {
            _mm512_add_epi32(
                _mm512_shuffle_i32x4::<0b01_00_01_00>(x, y),
                _mm512_shuffle_i32x4::<0b11_10_11_10>(x, y),
            )
        };
        let (s01, s23) = (pair(u0, u1), pair(u2, u3));
        let r = _mm512_add_epi32(
            _mm512_shuffle_i32x4::<0b10_00_10_00>(s01, s23),
            _mm512_shuffle_i32x4::<0b11_01_11_01>(s01, s23),
        );
        bytemuck::cast(r)
    }
}

/// AVX-VNNI (VEX `vpdpbusd` on `ymm`, e.g. Alder Lake and later client cores without AVX-512):
/// 32-byte steps; AVX2 has no byte-masked load, so a row tail is copied into a zeroed buffer.
#[cfg(vnni256)]
mod lanes {
    use core::arch::x86_64::*;

    /// One vector.
    pub type V = __m256i;
    /// Bytes per vector.
    pub const BYTES: usize = 32;

    #[inline]
    #[target_feature(enable = "avx2,avxvnni")]
    pub fn zero() -> V {
        _mm256_setzero_si256()
    }

    /// 32 bytes of `s` from `at`, or the first `len < 32` of them with the rest zero.
    #[inline]
    #[target_feature(enable = "avx2,avxvnni")]
    pub fn load(s: &[u8], at: usize, len: usize) -> V {
        let mut tail = [0u8; BYTES];
        let bytes: &[u8; BYTES] = match s.get(at..at + len) {
            Some(full) if len == BYTES => full.first_chunk().unwrap_or(&tail),
            Some(part) => {
                tail.iter_mut().zip(part).for_each(|(d, &b)| *d = b);
                &tail
            }
            None => &tail,
        };
        // SAFETY: `bytes` is 32 readable bytes.
        unsafe { _mm256_loadu_si256(bytes.as_ptr().cast()) }
    }

    /// `acc + Σ_4 u8·i8` per i32 lane.
    #[inline]
    #[target_feature(enable = "avx2,avxvnni")]
    pub fn dpbusd(acc: V, x: V, w: V) -> V {
        _mm256_dpbusd_avx_epi32(acc, x, w)
    }

    /// The four horizontal sums of four vectors (unpacks within the 128-bit halves, then the
    /// halves added).
    #[inline]
    #[target_feature(enable = "avx2,avxvnni")]
    pub fn reduce4(a: [V; 4]) -> [i32; 4] {
        let t0 = _mm256_add_epi32(
            _mm256_unpacklo_epi32(a[0], a[1]),
            _mm256_unpackhi_epi32(a[0], a[1]),
        );
        let t1 = _mm256_add_epi32(
            _mm256_unpacklo_epi32(a[2], a[3]),
            _mm256_unpackhi_epi32(a[2], a[3]),
        );
        let u = _mm256_add_epi32(_mm256_unpacklo_epi64(t0, t1), _mm256_unpackhi_epi64(t0, t1));
        let q = _mm_add_epi32(_mm256_castsi256_si128(u), _mm256_extracti128_si256::<1>(u));
        [
            _mm_extract_epi32::<0>(q),
            _mm_extract_epi32::<1>(q),
            _mm_extract_epi32::<2>(q),
            _mm_extract_epi32::<3>(q),
        ]
    }

    /// `out[4p + r] = Σ a[p][r]`: [`reduce4`] per pixel.
    #[inline]
    #[target_feature(enable = "avx2,avxvnni")]
    pub fn reduce16(a: [[V; 4]; 4]) -> [i32; 16] {
        let [p0, p1, p2, p3] = [reduce4(a[0]), reduce4(a[1]), reduce4(a[2]), reduce4(a[3])];
        core::array::from_fn(|l| [p0, p1, p2, p3][l / 4][l % 4])
    }
}
