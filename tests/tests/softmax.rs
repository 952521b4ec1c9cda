//! Softmax: fast path == reference bit for bit (int8 rows and i32 score rows, tails that are not
//! a multiple of 8, extreme scales); the i32-score variant (u16 probabilities) against an f64
//! softmax within 1/65536; int8 rows long enough that every probability is below 1/512; plan
//! errors. (Bit-exactness with
//! TFLite's reference kernel is tests/tflite_golden.rs.)

use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use xalign_core::kernels::softmax::simd::ExpTable;
use xalign_core::kernels::softmax::{self, SoftmaxPlan, MAX_DEPTH_INT8};
use xalign_core::Error;

/// The table variant of the in-place score softmax (its table filled as the rows reach, from
/// garbage), where the plan's table is small enough to build (true if it ran).
fn eval_with_table(plan: &SoftmaxPlan, s: &[i32], out: &mut [u16]) -> bool {
    if plan.exp_table_len() > softmax::MAX_EXP_TABLE {
        return false;
    }
    let mut entries = vec![0x5A5A_5A5Ai32; plan.exp_table_len()];
    let mut table = ExpTable::new(plan, &mut entries).unwrap();
    let mut s2 = s.to_vec();
    softmax::simd::eval_scores_in_place_with_table(plan, &mut table, &mut s2, out).unwrap();
    true
}

fn runner(cases: u32) -> TestRunner {
    TestRunner::new_with_rng(
        Config {
            cases,
            failure_persistence: None,
            ..Config::default()
        },
        TestRng::deterministic_rng(RngAlgorithm::ChaCha),
    )
}

#[test]
fn int8_simd_equals_reference() {
    let strat =
        (1usize..=4, 1usize..=300, -10i32..=2, 0.25f32..4.0).prop_flat_map(|(r, d, e, beta)| {
            (
                Just((r, d, 2f32.powi(e) / 16.0, beta)),
                prop::collection::vec(any::<i8>(), r * d),
            )
        });
    runner(300)
        .run(&strat, |((r, d, scale, beta), x)| {
            let plan = match SoftmaxPlan::new(r, d, scale, beta) {
                Ok(p) => p,
                Err(_) => return Ok(()), // β·scale·2^26 < 1: refused, as TFLite
            };
            let (mut a, mut b) = (vec![0i8; r * d], vec![1i8; r * d]);
            softmax::reference::eval(&plan, &x, &mut a).unwrap();
            softmax::simd::eval(&plan, &x, &mut b).unwrap();
            prop_assert_eq!(a, b);
            Ok(())
        })
        .unwrap();
}

#[test]
fn scores_simd_equals_reference_and_f64_within_1_lsb() {
    let strat =
        (1usize..=3, 1usize..=200, -14i32..=-4, any::<u64>()).prop_flat_map(|(r, d, e, seed)| {
            (
                Just((r, d, 2f64.powi(e), seed)),
                prop::collection::vec(-200_000i32..200_000, r * d),
            )
        });
    runner(200)
        .run(&strat, |((r, d, scale, _), s)| {
            let beta = 0.125f32;
            let plan = SoftmaxPlan::new_scores(r, d, scale, beta).unwrap();
            let (mut a, mut b) = (vec![0u16; r * d], vec![1u16; r * d]);
            softmax::reference::eval_scores(&plan, &s, &mut a).unwrap();
            softmax::simd::eval_scores(&plan, &s, &mut b).unwrap();
            prop_assert_eq!(&a, &b);
            // The in-place variant attention uses (it overwrites the scores).
            let mut s2 = s.clone();
            b.fill(1);
            softmax::simd::eval_scores_in_place(&plan, &mut s2, &mut b).unwrap();
            prop_assert_eq!(&a, &b);
            b.fill(1);
            if eval_with_table(&plan, &s, &mut b) {
                prop_assert_eq!(&a, &b);
            }
            for (row_s, row_q) in s.chunks(d).zip(a.chunks(d)) {
                let max = *row_s.iter().max().unwrap() as f64;
                let e: Vec<f64> = row_s
                    .iter()
                    .map(|&v| ((v as f64 - max) * scale * beta as f64).exp())
                    .collect();
                let sum: f64 = e.iter().sum();
                for (ev, &q) in e.iter().zip(row_q) {
                    let want = ev / sum * 65536.0;
                    prop_assert!((q as f64 - want).abs() <= 1.0, "{q} vs {want}");
                }
            }
            Ok(())
        })
        .unwrap();
}

/// Score rows at the ends of i32 (differences that overflow i32 are dropped, thresholds below
/// i32::MIN clamp), the largest and smallest units the plan takes, every tail length and a row
/// of the longest depth: both fast variants equal the reference.
#[test]
fn scores_fast_paths_equal_reference_at_the_extremes() {
    let check = |plan: &SoftmaxPlan, s: &[i32]| {
        let n = s.len();
        let (mut a, mut b, mut c) = (vec![0u16; n], vec![1u16; n], vec![2u16; n]);
        softmax::reference::eval_scores(plan, s, &mut a).unwrap();
        softmax::simd::eval_scores(plan, s, &mut b).unwrap();
        let mut s2 = s.to_vec();
        softmax::simd::eval_scores_in_place(plan, &mut s2, &mut c).unwrap();
        assert_eq!(a, b);
        assert_eq!(a, c);
        c.fill(3);
        if eval_with_table(plan, s, &mut c) {
            assert_eq!(a, c);
        }
        a
    };
    let mut seed = 7u64;
    let mut next = || {
        seed = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
        (seed >> 32) as i32
    };
    // 31/2^31 is the smallest unit a plan takes (its radius must fit i32); 0.5 a sharp one.
    for unit in [31.0 / 2147483647.0 * 1.0001, 1e-6, 2e-4, 1e-3, 0.5] {
        for n in 1..=40 {
            let plan = SoftmaxPlan::new_scores(1, n, unit, 1.0).unwrap();
            let edges = [i32::MIN, i32::MAX, 0, -1, i32::MIN + 1, i32::MAX - 1];
            let rows: [Vec<i32>; 4] = [
                (0..n).map(|i| edges[i % edges.len()]).collect(),
                (0..n).map(|_| next()).collect(),
                (0..n).map(|i| i32::MIN + (i as i32) * 3).collect(),
                (0..n).map(|_| next() >> 12).collect(),
            ];
            for row in &rows {
                check(&plan, row);
            }
        }
    }
    // The longest row: 65 535 scores, one sharp maximum among near-uniform ones.
    let n = softmax::MAX_DEPTH_SCORES;
    let plan = SoftmaxPlan::new_scores(1, n, 1e-4, 1.0).unwrap();
    let mut row: Vec<i32> = (0..n).map(|_| next() >> 16).collect();
    row[40_000] = 200_000;
    let p = check(&plan, &row);
    assert!(p[40_000] > 60_000, "{}", p[40_000]);
    let flat = vec![5i32; n];
    let p = check(&plan, &flat);
    assert!(
        p.iter().all(|&v| v == 1),
        "65536/65535 rounds to 1: {:?}",
        &p[..4]
    );
}

/// The exponential table is the reference's exponential of every difference it covers, and a
/// row whose differences sit on either side of `diff_min`, or run far below it, or whose
/// threshold clamps at i32::MIN, gives the reference's probabilities through the table. A
/// table of the wrong length, or for an int8 plan, is refused.
#[test]
fn exp_table_is_the_reference_exponential() {
    use xalign_core::fixed_math::exp_on_negative_values;
    for unit in [31.0 / 262_143.0, 1e-3, 0.037, 0.5, 8.0] {
        let plan = SoftmaxPlan::new_scores(1, 37, unit, 1.0).unwrap();
        let len = plan.exp_table_len();
        assert!(len <= softmax::MAX_EXP_TABLE, "{unit}: {len}");
        assert_eq!(len as i64, 1 - plan.diff_min);
        let mut table = vec![-7; len];
        softmax::simd::fill_exp_table(&plan, &mut table).unwrap();
        for (i, &e) in table.iter().enumerate() {
            let want = exp_on_negative_values(plan.scaled_score_diff(-(i as i64)), 5);
            assert_eq!(e, want, "unit {unit}, difference −{i}");
        }
        assert_eq!(table[0], i32::MAX);
        // A row of equal scores needs one entry: the table fills only its first 256.
        let mut entries = vec![-9; len];
        let mut lazy = ExpTable::new(&plan, &mut entries).unwrap();
        let (mut flat, mut out) = (vec![77i32; 37], vec![0u16; 37]);
        softmax::simd::eval_scores_in_place_with_table(&plan, &mut lazy, &mut flat, &mut out)
            .unwrap();
        assert_eq!(lazy.filled(), len.min(256));
        // Differences at diff_min (kept: the table's last entry), one below (dropped), far
        // below, and maxima at both ends of i32 (the threshold clamps at i32::MIN); one table
        // extended row by row, and a whole one.
        let dm = plan.diff_min as i32;
        for max in [0, 1000, i32::MAX, i32::MIN + 5, i32::MIN - dm] {
            let row: Vec<i32> = (0..37)
                .map(|c| match c % 5 {
                    0 => max,
                    1 => max.saturating_add(dm),
                    2 => max.saturating_add(dm).saturating_sub(1),
                    3 => i32::MIN,
                    _ => max.saturating_sub(c * 3),
                })
                .collect();
            let (mut a, mut b) = (vec![0u16; 37], vec![1u16; 37]);
            softmax::reference::eval_scores(&plan, &row, &mut a).unwrap();
            let mut s2 = row.clone();
            softmax::simd::eval_scores_in_place_with_table(&plan, &mut lazy, &mut s2, &mut b)
                .unwrap();
            assert_eq!(a, b, "unit {unit}, max {max}");
            assert!(lazy.filled() <= len);
            let mut whole = table.clone();
            let mut whole = ExpTable::new(&plan, &mut whole).unwrap();
            assert_eq!(whole.reach(len), &table[..]);
            b.fill(1);
            let mut s2 = row.clone();
            softmax::simd::eval_scores_in_place_with_table(&plan, &mut whole, &mut s2, &mut b)
                .unwrap();
            assert_eq!(a, b, "unit {unit}, max {max}, whole table");
        }
        // The rows reached diff_min: the lazy table is now the whole one.
        assert_eq!(lazy.filled(), len);
        assert_eq!(lazy.reach(1), &table[..]);
        let mut short = vec![0; len - 1];
        assert_eq!(
            softmax::simd::fill_exp_table(&plan, &mut short),
            Err(Error::ShapeMismatch)
        );
        assert!(ExpTable::new(&plan, &mut short).is_err());
    }
    let int8 = SoftmaxPlan::new(1, 8, 0.1, 1.0).unwrap();
    let mut table = vec![0; int8.exp_table_len()];
    assert_eq!(
        softmax::simd::fill_exp_table(&int8, &mut table),
        Err(Error::ShapeMismatch)
    );
    assert!(ExpTable::new(&int8, &mut table).is_err());
}

#[test]
fn rows_whose_probabilities_all_round_to_zero_output_the_minimum() {
    // int8: 1000 equal values, each probability 1/1000 < 1/512, below half an output step.
    let plan = SoftmaxPlan::new(1, 1000, 0.05, 1.0).unwrap();
    let x = vec![-7i8; 1000];
    let (mut a, mut b) = (vec![0i8; 1000], vec![0i8; 1000]);
    softmax::reference::eval(&plan, &x, &mut a).unwrap();
    softmax::simd::eval(&plan, &x, &mut b).unwrap();
    assert!(a.iter().all(|&v| v == -128));
    assert_eq!(a, b);
    // u16 scores: 4096 equal scores keep 16 steps each (what attention over 4096 tokens needs).
    let plan = SoftmaxPlan::new_scores(1, 4096, 1e-3, 1.0).unwrap();
    let s = vec![7i32; 4096];
    let mut p = vec![0u16; 4096];
    softmax::eval_scores(&plan, &s, &mut p).unwrap();
    assert!(p.iter().all(|&v| v == 16), "{:?}", &p[..4]);
    // 200 equal values: 1/200 = 1.28 steps, rounds to −127.
    let plan = SoftmaxPlan::new(1, 200, 0.05, 1.0).unwrap();
    let x = vec![3i8; 200];
    let mut o = vec![0i8; 200];
    softmax::eval(&plan, &x, &mut o).unwrap();
    assert!(o.iter().all(|&v| v == -127), "{o:?}");
    // One dominant element takes (almost) everything.
    let mut x = vec![-128i8; 50];
    x[17] = 127;
    let plan50 = SoftmaxPlan::new(1, 50, 0.05, 1.0).unwrap();
    softmax::eval(&plan50, &x, &mut o[..50]).unwrap();
    assert_eq!(o[17], 127);
    assert!(o[..50]
        .iter()
        .enumerate()
        .all(|(i, &v)| i == 17 || v == -128));
}

#[test]
fn plan_errors() {
    assert_eq!(
        SoftmaxPlan::new(0, 4, 0.1, 1.0).unwrap_err(),
        Error::ZeroDimension
    );
    assert_eq!(
        SoftmaxPlan::new(1, MAX_DEPTH_INT8 + 1, 0.1, 1.0).unwrap_err(),
        Error::AccumulationTooDeep
    );
    assert!(SoftmaxPlan::new(1, 4, f32::NAN, 1.0).is_err());
    assert!(SoftmaxPlan::new(1, 4, 0.1, 0.0).is_err());
    assert!(
        SoftmaxPlan::new_scores(1, 4, 1e-12, 1.0).is_err(),
        "units below 31/2^31 are refused"
    );
    let plan = SoftmaxPlan::new(2, 4, 0.1, 1.0).unwrap();
    let mut out = [9i8; 8];
    assert!(softmax::eval(&plan, &[0; 7], &mut out).is_err());
    let mut out16 = [0u16; 8];
    assert!(
        softmax::eval_scores(&plan, &[0; 8], &mut out16).is_err(),
        "wrong input kind"
    );
    assert_eq!(out, [9; 8]);
}
