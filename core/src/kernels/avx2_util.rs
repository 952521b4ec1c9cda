//! Small AVX2 helpers shared by the kernels' `avx2.rs` paths (voxel pooling, deformable-conv
//! sampling); compiled only when the whole build enables `avx2` and not AVX-512 VNNI (whose
//! builds run those kernels' `vnni.rs` forms instead). Every function is
//! `#[target_feature(enable = "avx2")]` and reads memory only through bounds-checked slices,
//! so callers with the feature call them without `unsafe`.

use crate::kernels::simd_util::chunk_at;
use core::arch::x86_64::*;

/// The sixteen int8 of `s` from `at`, sign-extended to sixteen i16 lanes; zero if they are not
/// all inside `s`.
#[inline]
#[target_feature(enable = "avx2")]
pub(crate) fn widen16_at(s: &[i8], at: usize) -> __m256i {
    match chunk_at::<16, i8>(s, at) {
        Some(c) => _mm256_cvtepi8_epi16(bytemuck::cast::<[i8; 16], __m128i>(*c)),
        None => _mm256_setzero_si256(),
    }
}

/// The i16 pair `(lo, hi)` in every dword, `lo` in the low half: the broadcast operand of a
/// `vpmaddwd` that weights the even i16 lanes by `lo` and the odd ones by `hi`.
#[inline]
#[target_feature(enable = "avx2")]
pub(crate) fn pair_dword(lo: i16, hi: i16) -> __m256i {
    _mm256_set1_epi32(((hi as i32) << 16) | (lo as u16 as i32))
}
