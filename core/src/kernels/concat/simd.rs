//! Fast path: contiguous block copies (element loops the compiler turns into vector moves) or
//! table look-ups. A `wide` version of a 256-entry look-up needs 16 byte shuffles and 15 blends
//! per 16 bytes, slower than the scalar look-up it would replace where the shuffles run as two
//! 128-bit halves, so the portable path looks up one byte at a time; with AVX2, `avx2.rs` does
//! those shuffles and blends on 32 bytes at once, and with AVX-512 VBMI, `avx512.rs` looks up 64
//! at once. Bit-identical to the reference.

use super::ConcatPlan;
use crate::error::Result;
use crate::kernels::simd_util::{part, part_mut};

/// Fast-path concat.
pub fn eval(plan: &ConcatPlan, inputs: &[&[i8]], output: &mut [i8]) -> Result<()> {
    plan.check_io(inputs, output)?;
    let (outer, _) = plan.blocks(0);
    let row: usize = (0..plan.count).map(|i| plan.blocks(i).1).sum();
    let mut col = 0;
    for (i, x) in inputs.iter().enumerate() {
        let (_, inner) = plan.blocks(i);
        let runs = Runs {
            outer,
            inner,
            row,
            col,
        };
        match plan.tables.get(i) {
            Some(Some(t)) => translate_runs(t, x, output, runs),
            _ => {
                for o in 0..outer {
                    // In bounds by `check_io`; `part` keeps the copies panic-free.
                    let dst = part_mut(output, o * row + col, inner);
                    for (d, &s) in dst.iter_mut().zip(part(x, o * inner, inner)) {
                        *d = s;
                    }
                }
            }
        }
        col += inner;
    }
    Ok(())
}

/// Where one input's runs go: `outer` runs of `inner` bytes, run `o` from `o·inner` in the
/// input to `o·row + col` in the output.
#[derive(Clone, Copy)]
pub(super) struct Runs {
    pub(super) outer: usize,
    pub(super) inner: usize,
    pub(super) row: usize,
    pub(super) col: usize,
}

/// Every run of one input through its table: with AVX2 in one call that prepares the table's
/// rows once for all of them (per run, the preparation cost more than the look-ups of a
/// 48-byte run).
#[cfg(all(target_arch = "x86_64", target_feature = "avx2", not(avx512_vbmi)))]
use super::avx2::translate_runs;

/// Every run of one input through its table, one [`translate`] per run.
#[cfg(not(all(target_arch = "x86_64", target_feature = "avx2", not(avx512_vbmi))))]
fn translate_runs(table: &[i8; 256], src: &[i8], output: &mut [i8], r: Runs) {
    for o in 0..r.outer {
        // In bounds by `check_io`; `part` keeps the look-ups panic-free.
        let dst = part_mut(output, o * r.row + r.col, r.inner);
        translate(table, part(src, o * r.inner, r.inner), dst);
    }
}

/// `dst[i] = table[src[i] as u8]`: 64 bytes at a time with AVX-512 VBMI.
#[cfg(avx512_vbmi)]
use super::avx512::translate;

/// `dst[i] = table[src[i] as u8]`, one byte at a time.
#[cfg(not(any(avx512_vbmi, all(target_arch = "x86_64", target_feature = "avx2"))))]
fn translate(table: &[i8; 256], src: &[i8], dst: &mut [i8]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = table[usize::from(s as u8)];
    }
}
