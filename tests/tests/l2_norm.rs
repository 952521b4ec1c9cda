//! int8 L2 normalization: fast path == reference (column counts that are not multiples of 8);
//! within 1 LSB of `127·a/‖a‖` in f64; zero columns; plan errors.

use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use xalign_core::kernels::l2_norm::{self, L2NormPlan};

#[test]
fn simd_equals_reference_and_f64_within_1_lsb() {
    let strat =
        (1usize..=3, 1usize..=300, 1usize..=21, any::<i8>()).prop_flat_map(|(o, l, i, zp)| {
            (
                Just((o, l, i, zp as i32)),
                prop::collection::vec(any::<i8>(), o * l * i),
            )
        });
    let mut runner = TestRunner::new_with_rng(
        Config {
            cases: 200,
            failure_persistence: None,
            ..Config::default()
        },
        TestRng::deterministic_rng(RngAlgorithm::ChaCha),
    );
    runner
        .run(&strat, |((o, l, i, zp), x)| {
            let plan = L2NormPlan::new(o, l, i, zp).unwrap();
            let (mut a, mut b) = (vec![0i8; x.len()], vec![1i8; x.len()]);
            l2_norm::reference::eval(&plan, &x, &mut a).unwrap();
            l2_norm::simd::eval(&plan, &x, &mut b).unwrap();
            prop_assert_eq!(&a, &b);
            for oo in 0..o {
                for ii in 0..i {
                    let at = |k: usize| (oo * l + k) * i + ii;
                    let n = (0..l)
                        .map(|k| ((x[at(k)] as i32 - zp) as f64).powi(2))
                        .sum::<f64>()
                        .sqrt();
                    for k in 0..l {
                        let want = if n > 0.0 {
                            127.0 * (x[at(k)] as i32 - zp) as f64 / n
                        } else {
                            0.0
                        };
                        prop_assert!(
                            (a[at(k)] as f64 - want).abs() <= 1.0,
                            "{} vs {want}",
                            a[at(k)]
                        );
                    }
                }
            }
            Ok(())
        })
        .unwrap();
}

#[test]
fn zero_columns_and_errors() {
    let plan = L2NormPlan::new(1, 3, 2, 5).unwrap();
    let mut o = [9i8; 6];
    l2_norm::eval(&plan, &[5, 8, 5, 8, 5, 8], &mut o).unwrap();
    assert_eq!(o, [0, 73, 0, 73, 0, 73]); // 3/√27·127 = 73.3
    assert!(L2NormPlan::new(0, 3, 2, 0).is_err());
    assert!(L2NormPlan::new(1, 3, 2, 300).is_err());
    assert!(l2_norm::eval(&plan, &[0; 5], &mut o).is_err());
}
