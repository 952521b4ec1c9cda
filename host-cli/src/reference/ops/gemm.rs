//! The engine's one dense product: `dst (+)= lhs · rhs` in f64 through faer's GEMM.
//!
//! Conv, ConvTranspose, DeformConv, MatMul, Gemm and Einsum contractions all end here, after
//! packing their operands into row-major matrices (im2col in bounded tiles for the convs). The
//! products stay in f64, and each op rounds once to its output type, as every other op of the
//! engine does.
//!
//! Numerics: faer sums each dot product in its own blocked order with fused multiply-adds, so a
//! result can differ from a left-to-right f64 sum in the last f64 bits, about 1e-16 relative for
//! the depths here; after the one rounding to f32 this changes an output only when it lies
//! within that distance of an f32 rounding boundary. faer splits work across threads by blocks
//! of the output, never along the depth, so the bytes do not depend on the thread count (tested
//! below and in `tests/tests/reference_threads.rs`). They can depend on the CPU: faer picks its
//! microkernel at run time (AVX-512 or AVX2 + FMA) and its depth blocking from the cache sizes,
//! which can regroup the f64 sums. The shipped models recompile byte for byte on the AVX2 and
//! the AVX-512 hosts measured in docs/performance.md; CI checks it on whichever it runs on.

use crate::onnx::Error;
use faer::{Accum, MatMut, MatRef, Par};
use std::sync::atomic::{AtomicUsize, Ordering};

static THREADS: AtomicUsize = AtomicUsize::new(1);

/// Sets the threads every later product of the reference engine may use (1 = the calling thread
/// only; 0 = rayon's default, one per core). The results are the same bytes for every count.
pub fn set_threads(n: usize) {
    THREADS.store(n, Ordering::Relaxed);
}

/// The thread count [`set_threads`] last set (1 by default).
pub fn threads() -> usize {
    THREADS.load(Ordering::Relaxed)
}

fn par() -> Par {
    match threads() {
        1 => Par::Seq,
        n => Par::rayon(n),
    }
}

/// A row-major `rows × cols` matrix over `data`, whose rows start `stride` elements apart.
#[derive(Clone, Copy)]
pub struct RowMajor<'a> {
    pub data: &'a [f64],
    pub rows: usize,
    pub cols: usize,
    pub stride: usize,
}

impl<'a> RowMajor<'a> {
    /// A dense matrix (`stride == cols`).
    pub fn dense(data: &'a [f64], rows: usize, cols: usize) -> Self {
        RowMajor {
            data,
            rows,
            cols,
            stride: cols,
        }
    }

    /// The elements the view reads end inside `data` (faer would panic otherwise).
    fn fits(&self) -> bool {
        self.stride >= self.cols
            && match self.rows.checked_sub(1) {
                None => true,
                Some(last) => last
                    .checked_mul(self.stride)
                    .and_then(|s| s.checked_add(self.cols))
                    .is_some_and(|end| end <= self.data.len()),
            }
    }

    fn view(&self) -> MatRef<'a, f64> {
        let len = match self.rows {
            0 => 0,
            r => (r - 1) * self.stride + self.cols,
        };
        MatRef::from_row_major_slice_with_stride(
            &self.data[..len],
            self.rows,
            self.cols,
            self.stride,
        )
    }
}

/// Which operand of a product is read transposed (`Gemm`'s `transA` / `transB`).
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum Form {
    AsIs,
    Transposed,
}

/// `dst = lhs · rhs` (or `dst += lhs · rhs` when `accumulate`), where `dst` is row-major
/// `m × n` with rows `dst_stride` apart, and `lhs` / `rhs` are read in `forms`.
///
/// Every shape is checked here, so a caller's slip is an [`Error::Model`], never a panic in faer.
pub fn product(
    dst: &mut [f64],
    dst_stride: usize,
    lhs: RowMajor,
    rhs: RowMajor,
    forms: (Form, Form),
    accumulate: bool,
) -> Result<(), Error> {
    let (m, k) = match forms.0 {
        Form::AsIs => (lhs.rows, lhs.cols),
        Form::Transposed => (lhs.cols, lhs.rows),
    };
    let (kb, n) = match forms.1 {
        Form::AsIs => (rhs.rows, rhs.cols),
        Form::Transposed => (rhs.cols, rhs.rows),
    };
    let out = RowMajor {
        data: dst,
        rows: m,
        cols: n,
        stride: dst_stride,
    };
    if k != kb || !lhs.fits() || !rhs.fits() || !out.fits() {
        return Err(Error::Model(format!(
            "internal: product of {}×{} and {}×{} into {m}×{n} (stride {dst_stride}, {} values)",
            lhs.rows,
            lhs.cols,
            rhs.rows,
            rhs.cols,
            dst.len()
        )));
    }
    if m == 0 || n == 0 {
        return Ok(());
    }
    let beta = if accumulate {
        Accum::Add
    } else {
        Accum::Replace
    };
    let len = (m - 1) * dst_stride + n;
    // The transposed column-major view, not faer 0.24's `from_row_major_slice_with_stride_mut`:
    // that one builds the view with the two strides swapped and writes past its slice (seen as
    // heap corruption in this file's tests).
    let d = MatMut::from_column_major_slice_with_stride_mut(&mut dst[..len], n, m, dst_stride)
        .transpose_mut();
    let (l, r) = (lhs.view(), rhs.view());
    let l = if forms.0 == Form::Transposed {
        l.transpose()
    } else {
        l
    };
    let r = if forms.1 == Form::Transposed {
        r.transpose()
    } else {
        r
    };
    faer::linalg::matmul::matmul(d, beta, l, r, 1.0, par());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The definition: left-to-right f64 sums.
    fn naive(a: &[f64], b: &[f64], m: usize, k: usize, n: usize) -> Vec<f64> {
        let mut out = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                out[i * n + j] = (0..k).map(|p| a[i * k + p] * b[p * n + j]).sum();
            }
        }
        out
    }

    fn values(len: usize, seed: u64) -> Vec<f64> {
        let mut s = seed;
        (0..len)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
            })
            .collect()
    }

    #[test]
    fn products_match_the_definition_at_odd_sizes_and_both_forms() {
        for &(m, k, n) in &[(1, 1, 1), (3, 5, 7), (17, 33, 9), (64, 1, 130), (5, 300, 2)] {
            let a = values(m * k, 1);
            let b = values(k * n, 2);
            let want = naive(&a, &b, m, k, n);
            let mut got = vec![0.0; m * n];
            product(
                &mut got,
                n,
                RowMajor::dense(&a, m, k),
                RowMajor::dense(&b, k, n),
                (Form::AsIs, Form::AsIs),
                false,
            )
            .unwrap();
            for (g, w) in got.iter().zip(&want) {
                assert!((g - w).abs() <= 1e-13 * k as f64, "{m}×{k}×{n}: {g} vs {w}");
            }
            // Transposed operands, accumulated on top of a first product: twice the product.
            let at: Vec<f64> = (0..k * m).map(|i| a[(i % m) * k + i / m]).collect();
            let bt: Vec<f64> = (0..n * k).map(|i| b[(i % k) * n + i / k]).collect();
            product(
                &mut got,
                n,
                RowMajor::dense(&at, k, m),
                RowMajor::dense(&bt, n, k),
                (Form::Transposed, Form::Transposed),
                true,
            )
            .unwrap();
            for (g, w) in got.iter().zip(&want) {
                assert!((g - 2.0 * w).abs() <= 2e-13 * k as f64, "{g} vs 2·{w}");
            }
        }
    }

    #[test]
    fn a_strided_destination_leaves_the_gaps_alone() {
        let (m, k, n, stride) = (4, 3, 5, 8);
        let a = values(m * k, 3);
        let b = values(k * n, 4);
        let mut dst = vec![7.0; (m - 1) * stride + n + 2];
        product(
            &mut dst,
            stride,
            RowMajor::dense(&a, m, k),
            RowMajor::dense(&b, k, n),
            (Form::AsIs, Form::AsIs),
            false,
        )
        .unwrap();
        let want = naive(&a, &b, m, k, n);
        for i in 0..m {
            for j in 0..stride {
                let v = dst.get(i * stride + j).copied();
                if j < n {
                    assert!((v.unwrap() - want[i * n + j]).abs() < 1e-14);
                } else if let Some(v) = v {
                    assert_eq!(v, 7.0, "row {i} gap {j}");
                }
            }
        }
    }

    #[test]
    fn mismatched_shapes_are_errors_not_panics() {
        let a = values(6, 5);
        let mut dst = vec![0.0; 4];
        let ok = |r: Result<(), Error>| r.is_ok();
        // Inner dimensions differ.
        assert!(!ok(product(
            &mut dst,
            2,
            RowMajor::dense(&a, 2, 3),
            RowMajor::dense(&a, 2, 3),
            (Form::AsIs, Form::AsIs),
            false
        )));
        // The destination is too short.
        assert!(!ok(product(
            &mut dst[..3],
            2,
            RowMajor::dense(&a, 2, 3),
            RowMajor::dense(&a, 3, 2),
            (Form::AsIs, Form::AsIs),
            false
        )));
        // A view past its data.
        assert!(!ok(product(
            &mut dst,
            2,
            RowMajor {
                data: &a,
                rows: 2,
                cols: 3,
                stride: 4
            },
            RowMajor::dense(&a, 3, 2),
            (Form::AsIs, Form::AsIs),
            false
        )));
        assert!(ok(product(
            &mut dst,
            2,
            RowMajor::dense(&a, 2, 3),
            RowMajor::dense(&a, 3, 2),
            (Form::AsIs, Form::AsIs),
            false
        )));
    }

    #[test]
    fn the_bytes_do_not_depend_on_the_thread_count() {
        let (m, k, n) = (96, 700, 300);
        let a = values(m * k, 6);
        let b = values(k * n, 7);
        let run = |threads: usize| {
            set_threads(threads);
            let mut d = vec![0.0; m * n];
            product(
                &mut d,
                n,
                RowMajor::dense(&a, m, k),
                RowMajor::dense(&b, k, n),
                (Form::AsIs, Form::AsIs),
                false,
            )
            .unwrap();
            set_threads(1);
            d
        };
        let one = run(1);
        for t in [2, 3, 0] {
            assert!(
                one.iter()
                    .zip(run(t))
                    .all(|(x, y)| x.to_bits() == y.to_bits()),
                "{t} threads"
            );
        }
    }
}
