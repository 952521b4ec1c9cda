//! The slice kernel: the row-copy eval equals the element-by-element reference on every box of
//! odd-sized tensors, boxes that leave the input (or overflow) are refused when the plan is
//! made, and wrong buffer lengths are typed errors.

use xalign_core::kernels::slice::{self, SlicePlan};
use xalign_core::{Error, Shape4};

fn values(n: usize) -> Vec<i8> {
    (0..n).map(|k| (k * 37 % 256) as u8 as i8).collect()
}

#[test]
fn every_box_of_an_odd_tensor_equals_the_reference() {
    let input = Shape4::new(2, 3, 5, 7);
    let x = values(2 * 3 * 5 * 7);
    let mut boxes = 0;
    for (bn, on) in [(0, 2), (1, 1), (0, 1)] {
        for bh in 0..3 {
            for oh in 1..=3 - bh {
                for bw in [0, 2, 4] {
                    for ow in [1, 5 - bw] {
                        for bc in [0, 3, 6] {
                            for oc in [1, 7 - bc] {
                                let out = Shape4::new(on, oh, ow, oc);
                                let plan = SlicePlan::new(input, [bn, bh, bw, bc], out).unwrap();
                                let n = on * oh * ow * oc;
                                let (mut fast, mut spec) = (vec![0i8; n], vec![1i8; n]);
                                slice::eval(&plan, &x, &mut fast).unwrap();
                                slice::reference::eval(&plan, &x, &mut spec).unwrap();
                                assert_eq!(fast, spec, "begin {:?} out {out:?}", plan.begin);
                                boxes += 1;
                            }
                        }
                    }
                }
            }
        }
    }
    assert!(boxes > 300);
}

#[test]
fn the_reference_reads_the_box() {
    // [1, 2, 2, 3] → channels 1..3 of row 1: x[0, 1, w, 1..3].
    let x: Vec<i8> = (0..12).collect();
    let plan = SlicePlan::new(
        Shape4::new(1, 2, 2, 3),
        [0, 1, 0, 1],
        Shape4::new(1, 1, 2, 2),
    )
    .unwrap();
    let mut y = [0i8; 4];
    slice::reference::eval(&plan, &x, &mut y).unwrap();
    assert_eq!(y, [7, 8, 10, 11]);
    slice::eval(&plan, &x, &mut y).unwrap();
    assert_eq!(y, [7, 8, 10, 11]);
}

#[test]
fn boxes_outside_the_input_are_refused() {
    let input = Shape4::new(1, 4, 4, 8);
    let one = Shape4::new(1, 1, 1, 1);
    for (begin, out) in [
        ([0, 0, 0, 8], one),                     // starts past the last channel
        ([0, 3, 0, 0], Shape4::new(1, 2, 1, 1)), // runs past the last row
        ([1, 0, 0, 0], one),                     // a second image that is not there
        ([0, 0, 0, 0], Shape4::new(1, 1, 1, 9)), // wider than the input
        ([0, 0, usize::MAX, 0], one),            // begin + extent overflows
    ] {
        assert_eq!(
            SlicePlan::new(input, begin, out),
            Err(Error::ShapeMismatch),
            "{begin:?} {out:?}"
        );
    }
    assert_eq!(
        SlicePlan::new(input, [0; 4], Shape4::new(1, 0, 1, 1)),
        Err(Error::ZeroDimension)
    );
    assert!(SlicePlan::new(Shape4::new(usize::MAX, 2, 2, 2), [0; 4], one).is_err());
}

#[test]
fn wrong_buffer_lengths_are_typed_errors() {
    let plan = SlicePlan::new(
        Shape4::new(1, 2, 2, 2),
        [0, 0, 0, 1],
        Shape4::new(1, 2, 2, 1),
    )
    .unwrap();
    let mut y = [0i8; 4];
    for eval in [slice::eval, slice::reference::eval] {
        assert!(matches!(
            eval(&plan, &[0; 7], &mut y),
            Err(Error::BufferLength {
                expected: 8,
                actual: 7
            })
        ));
        assert!(matches!(
            eval(&plan, &[0; 8], &mut y[..3]),
            Err(Error::BufferLength {
                expected: 4,
                actual: 3
            })
        ));
    }
}
