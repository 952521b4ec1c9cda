//! AVX-512 VBMI table look-ups for a requantized concat input (compiled only when the whole
//! build enables `avx512bw` and `avx512vbmi`), bit-identical to [`super::reference`].
//!
//! Why: an input whose quantization differs from the output's goes through its 256-entry table
//! one byte at a time, 0.31 ns per byte on the model's 1.12 MB BEV concat. `vpermi2b` looks up
//! 64 bytes in a 128-entry table at once: the table's two halves are two such look-ups, and the
//! index's top bit (`vpmovb2m`) picks between them. Runs of 64 bytes take whole registers, then
//! runs of 16 the low lanes of one; fewer than 16 left go byte by byte.
//!
//! Every intrinsic is a value operation (vectors come from and go to arrays by `bytemuck`
//! casts; no pointer is read), safe inside `#[target_feature]` functions. The one `unsafe` is
//! the call into them from [`translate`], compiled without the attribute.

use core::arch::x86_64::*;

/// A 256-entry table as four registers: entries 0–63, 64–127, 128–191, 192–255.
type Table = [__m512i; 4];

/// `table[x as u8]` for 64 bytes.
#[inline]
#[target_feature(enable = "avx512bw,avx512vbmi")]
fn look_up64(t: &Table, x: __m512i) -> __m512i {
    // Bits 0–6 pick one of 128 entries from a register pair; bit 7 picks the pair.
    let low = _mm512_permutex2var_epi8(t[0], x, t[1]);
    let high = _mm512_permutex2var_epi8(t[2], x, t[3]);
    _mm512_mask_blend_epi8(_mm512_movepi8_mask(x), low, high)
}

/// `dst[i] = table[src[i] as u8]` over the shorter of the two.
#[target_feature(enable = "avx512bw,avx512vbmi")]
fn translate_lanes(table: &[i8; 256], src: &[i8], dst: &mut [i8]) {
    let quarters: [[i8; 64]; 4] = bytemuck::cast(*table);
    let t: Table = quarters.map(bytemuck::cast);
    let (s64, s_rest) = src.as_chunks::<64>();
    let (d64, d_rest) = dst.as_chunks_mut::<64>();
    for (d, &s) in d64.iter_mut().zip(s64) {
        *d = bytemuck::cast(look_up64(&t, bytemuck::cast(s)));
    }
    // Only when both sides had the same number of 64-byte runs are the rests aligned.
    if s64.len() != d64.len() {
        return;
    }
    let (s16, s_tail) = s_rest.as_chunks::<16>();
    let (d16, d_tail) = d_rest.as_chunks_mut::<16>();
    for (d, &s) in d16.iter_mut().zip(s16) {
        let v = _mm512_castsi128_si512(bytemuck::cast(s));
        *d = bytemuck::cast(_mm512_castsi512_si128(look_up64(&t, v)));
    }
    if s16.len() != d16.len() {
        return;
    }
    for (d, &s) in d_tail.iter_mut().zip(s_tail) {
        *d = table[usize::from(s as u8)];
    }
}

/// [`translate_lanes`]; `src` and `dst` have the same length at every call.
pub(super) fn translate(table: &[i8; 256], src: &[i8], dst: &mut [i8]) {
    // SAFETY: this module is compiled only when the build enables `avx512bw` and `avx512vbmi`
    // (`cfg` in `concat/mod.rs`), so the CPU running it has both; `translate_lanes` reads its
    // slices through safe indexing only.
    unsafe { translate_lanes(table, src, dst) }
}
