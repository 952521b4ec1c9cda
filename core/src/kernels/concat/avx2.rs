//! AVX2 table look-ups for a requantized concat input (compiled only when the whole build
//! enables `avx2` and not AVX-512 VBMI, which has `avx512.rs`), bit-identical to
//! [`super::reference`].
//!
//! Why: an input whose quantization differs from the output's goes through its 256-entry
//! table, one byte at a time on the portable path: 392 µs (0.35 ns per byte) for the shipped
//! model's 1.12 MB BEV concat on an AMD EPYC Zen 3, where copies take 152 µs. `vpshufb` looks up
//! 32 bytes in a 16-entry table (one per 128-bit lane, so each table row is broadcast to both):
//! the low nibble indexes all sixteen rows of the table, and the high nibble's four bits pick
//! among the sixteen results in a tree of fifteen `vpblendvb` (bit 4 between neighbours, then
//! bit 5, 6, 7; each bit is brought to its byte's sign bit by a 16-bit shift, which moves no bit
//! across a byte boundary into the sign position). 35 vector operations per 32 bytes. Runs of
//! 32 bytes take whole registers, then one run of 16 the low lanes of one; fewer than 16 left go
//! byte by byte. One call takes all of an input's runs (one per pixel along channels), so that
//! the sixteen rows are set up once: per 48-byte run, setting them up cost more than the
//! look-ups.
//!
//! Every intrinsic is a value operation (vectors come from and go to arrays by `bytemuck`
//! casts; no pointer is read), safe inside `#[target_feature]` functions. The one `unsafe` is
//! the call into them from [`translate`], compiled without the attribute.

use super::simd::Runs;
use crate::kernels::simd_util::{part, part_mut};
use core::arch::x86_64::*;

/// The sixteen rows of a 256-entry table, row `j` holding entries `16j .. 16j + 16`.
type Rows = [[i8; 16]; 16];

/// `table[x as u8]` for 32 bytes.
#[inline]
#[target_feature(enable = "avx2")]
fn look_up32(rows: &Rows, x: __m256i) -> __m256i {
    let low = _mm256_and_si256(x, _mm256_set1_epi8(0x0F));
    let row = |j: usize| -> __m256i {
        let r: __m128i = bytemuck::cast(rows[j & 15]);
        _mm256_shuffle_epi8(_mm256_broadcastsi128_si256(r), low)
    };
    // Bit `b` of every byte in its sign bit: a left shift by 7 − b of the 16-bit lanes (bit 7 of
    // each byte comes from bit `b` of the same byte).
    let bit4 = _mm256_slli_epi16::<3>(x);
    let bit5 = _mm256_slli_epi16::<2>(x);
    let bit6 = _mm256_slli_epi16::<1>(x);
    let pick = |a: __m256i, b: __m256i, m: __m256i| _mm256_blendv_epi8(a, b, m);
    let quarter = |q: usize| {
        let a = pick(row(4 * q), row(4 * q + 1), bit4);
        let b = pick(row(4 * q + 2), row(4 * q + 3), bit4);
        pick(a, b, bit5)
    };
    let lower = pick(quarter(0), quarter(1), bit6);
    let upper = pick(quarter(2), quarter(3), bit6);
    pick(lower, upper, x)
}

/// [`look_up32`] for 16 bytes, in the low lane (the high lane's results are dropped).
#[inline]
#[target_feature(enable = "avx2")]
fn look_up16(rows: &Rows, x: __m128i) -> __m128i {
    _mm256_castsi256_si128(look_up32(rows, _mm256_castsi128_si256(x)))
}

/// `dst[i] = table[src[i] as u8]` over the shorter of the two, `rows` being `table`'s.
#[inline]
#[target_feature(enable = "avx2")]
fn translate_lanes(table: &[i8; 256], rows: &Rows, src: &[i8], dst: &mut [i8]) {
    let (s32, s_rest) = src.as_chunks::<32>();
    let (d32, d_rest) = dst.as_chunks_mut::<32>();
    for (d, &s) in d32.iter_mut().zip(s32) {
        *d = bytemuck::cast(look_up32(rows, bytemuck::cast(s)));
    }
    // Only when both sides had the same number of 32-byte runs are the rests aligned.
    if s32.len() != d32.len() {
        return;
    }
    let (s16, s_tail) = s_rest.as_chunks::<16>();
    let (d16, d_tail) = d_rest.as_chunks_mut::<16>();
    for (d, &s) in d16.iter_mut().zip(s16) {
        *d = bytemuck::cast(look_up16(rows, bytemuck::cast(s)));
    }
    if s16.len() != d16.len() {
        return;
    }
    for (d, &s) in d_tail.iter_mut().zip(s_tail) {
        *d = table[usize::from(s as u8)];
    }
}

/// Every run of one input (`super::simd::Runs`) through [`translate_lanes`], in one
/// `target_feature` function so that the table's rows are set up once per input, not per run.
#[target_feature(enable = "avx2")]
fn runs_lanes(table: &[i8; 256], src: &[i8], output: &mut [i8], r: Runs) {
    let rows: Rows = bytemuck::cast(*table);
    for o in 0..r.outer {
        // In bounds by the plan's `check_io`; `part` keeps the look-ups panic-free.
        let dst = part_mut(output, o * r.row + r.col, r.inner);
        translate_lanes(table, &rows, part(src, o * r.inner, r.inner), dst);
    }
}

/// [`runs_lanes`].
pub(super) fn translate_runs(table: &[i8; 256], src: &[i8], output: &mut [i8], r: Runs) {
    // SAFETY: this module is compiled only when the build enables `avx2` (`cfg` in
    // `concat/mod.rs`), so the CPU running it has it; `runs_lanes` reads and writes its
    // slices through safe indexing only.
    unsafe { runs_lanes(table, src, output, r) }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every byte value through tables that tell every entry apart (the identity, its reverse,
    /// a scramble), at every length 0..=100 (whole 32-byte runs, the 16-byte run, the tail)
    /// and from every offset of the value sequence.
    #[test]
    fn translate_equals_table() {
        let identity: [i8; 256] = core::array::from_fn(|i| i as u8 as i8);
        let reverse: [i8; 256] = core::array::from_fn(|i| (255 - i) as u8 as i8);
        let scramble: [i8; 256] = core::array::from_fn(|i| (i * 167 + 91) as u8 as i8);
        for table in [identity, reverse, scramble] {
            let values: Vec<i8> = (0..356).map(|i| (i * 37 + 11) as u8 as i8).collect();
            for start in [0, 1, 5, 31] {
                for len in 0..=100 {
                    let src = &values[start..start + len];
                    let mut dst = vec![0i8; len];
                    translate_runs(&table, src, &mut dst, one_run(len));
                    let want: Vec<i8> = src.iter().map(|&x| table[usize::from(x as u8)]).collect();
                    assert_eq!(dst, want, "start {start} len {len}");
                }
            }
            // All 256 values in one call (eight whole runs).
            let all: Vec<i8> = (0..256).map(|i| i as u8 as i8).collect();
            let mut dst = vec![0i8; 256];
            translate_runs(&table, &all, &mut dst, one_run(256));
            assert_eq!(dst, table.to_vec());
            // Runs of 5 bytes into every other 5 of a 10-byte row, from column 5.
            let runs = Runs {
                outer: 40,
                inner: 5,
                row: 10,
                col: 5,
            };
            let mut dst = vec![0i8; 400];
            translate_runs(&table, &all[..200], &mut dst, runs);
            for (o, d) in dst.chunks(10).enumerate() {
                assert!(d[..5].iter().all(|&v| v == 0), "run {o}");
                let want: Vec<i8> = (0..5).map(|j| table[5 * o + j]).collect();
                assert_eq!(d[5..], want[..], "run {o}");
            }
        }
    }

    fn one_run(len: usize) -> Runs {
        Runs {
            outer: 1,
            inner: len,
            row: len,
            col: 0,
        }
    }
}
