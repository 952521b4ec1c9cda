//! The pad kernel: the fill-and-copy eval equals the element-by-element reference for every
//! placement of an odd-sized tensor in larger boxes, at the extreme fills; a pad undone by the
//! slice at the same offset gives the input back; placements that leave the output (or
//! overflow) are refused when the plan is made, and wrong buffer lengths are typed errors.

use xalign_core::kernels::pad::{self, PadPlan};
use xalign_core::kernels::slice::{self, SlicePlan};
use xalign_core::{Error, Shape4};

fn values(n: usize) -> Vec<i8> {
    (0..n).map(|k| (k * 37 % 256) as u8 as i8).collect()
}

#[test]
fn every_placement_equals_the_reference_and_slices_back() {
    let input = Shape4::new(1, 3, 5, 7);
    let x = values(3 * 5 * 7);
    let mut cases = 0;
    for (bn, an) in [(0, 0), (1, 0), (0, 2)] {
        for bh in 0..3 {
            for ah in [0, 1, 4] {
                for (bw, aw) in [(0, 0), (2, 1), (0, 3)] {
                    for (bc, ac) in [(0, 0), (1, 0), (3, 5)] {
                        for fill in [-128i8, 0, 127] {
                            let out =
                                Shape4::new(1 + bn + an, 3 + bh + ah, 5 + bw + aw, 7 + bc + ac);
                            let before = [bn, bh, bw, bc];
                            let plan = PadPlan::new(input, before, out, fill).unwrap();
                            let n = out.elements().unwrap();
                            let (mut fast, mut spec) = (vec![5i8; n], vec![9i8; n]);
                            pad::eval(&plan, &x, &mut fast).unwrap();
                            pad::reference::eval(&plan, &x, &mut spec).unwrap();
                            assert_eq!(fast, spec, "before {before:?} out {out:?}");
                            // Every padded element is the fill, and the slice gives x back.
                            let pads = n - x.len();
                            let fills = fast.iter().filter(|&&v| v == fill).count();
                            assert!(fills >= pads);
                            let back = SlicePlan::new(out, before, input).unwrap();
                            let mut y = vec![0i8; x.len()];
                            slice::eval(&back, &fast, &mut y).unwrap();
                            assert_eq!(y, x);
                            cases += 1;
                        }
                    }
                }
            }
        }
    }
    assert!(cases > 700);
}

#[test]
fn placements_outside_the_output_and_bad_buffers_are_errors() {
    let input = Shape4::new(1, 3, 5, 7);
    let out = Shape4::new(1, 4, 5, 9);
    assert!(PadPlan::new(input, [0, 1, 0, 2], out, 0).is_ok());
    assert_eq!(
        PadPlan::new(input, [0, 2, 0, 0], out, 0),
        Err(Error::ShapeMismatch)
    );
    assert_eq!(
        PadPlan::new(input, [0, 0, 1, 0], out, 0),
        Err(Error::ShapeMismatch)
    );
    assert_eq!(
        PadPlan::new(input, [0, 0, 0, usize::MAX], out, 0),
        Err(Error::ShapeMismatch)
    );
    // The output smaller than the input: a crop is not a pad.
    assert!(PadPlan::new(out, [0; 4], input, 0).is_err());
    assert_eq!(
        PadPlan::new(Shape4::new(1, 0, 5, 7), [0; 4], out, 0),
        Err(Error::ZeroDimension)
    );
    let plan = PadPlan::new(input, [0, 1, 0, 2], out, 3).unwrap();
    let x = values(105);
    let mut y = vec![0i8; 180];
    assert!(pad::eval(&plan, &x[..104], &mut y).is_err());
    assert!(pad::eval(&plan, &x, &mut y[..179]).is_err());
    assert!(pad::reference::eval(&plan, &x, &mut y[..179]).is_err());
    pad::eval(&plan, &x, &mut y).unwrap();
}
