//! int8 LayerNorm: fast path == reference bit for bit (odd channel counts, extreme zero points);
//! against f64 LayerNorm on the dequantized input within 1 output LSB; constant rows; plan errors.

use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use xalign_core::kernels::layer_norm::{self, layer_norm_params, LayerNormPlan};
use xalign_core::tensor::QuantParams;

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
fn simd_equals_reference_and_f64_within_1_lsb() {
    let strat = (
        1usize..=4,
        prop_oneof![1usize..=70, Just(256usize), Just(4096usize)],
        any::<i8>(),
        0.005f32..0.2,
        any::<i8>(),
    )
        .prop_flat_map(|(r, c, zp, s_x, zo)| {
            (
                Just((r, c, zp as i32, s_x, zo as i32)),
                prop::collection::vec(any::<i8>(), r * c),
                prop::collection::vec(0.2f32..2.0, c),
                prop::collection::vec(-1.0f32..1.0, c),
                prop_oneof![Just(0.0f32), Just(1e-5f32), Just(1e-2f32)],
            )
        });
    runner(200)
        .run(&strat, |((r, c, zp, s_x, zo), x, gamma, beta, eps)| {
            // Output scale: |y| ≤ max|γ|·√C + max|β|, mapped onto int8 around zo.
            let s_o = (2.0 * (c as f32).sqrt() + 1.0) / 100.0;
            let (mut g, mut b) = (vec![0i32; c], vec![0i64; c]);
            let k = layer_norm_params(&gamma, &beta, s_o, &mut g, &mut b).unwrap();
            let plan =
                LayerNormPlan::new(r, c, QuantParams::new(s_x, zp).unwrap(), eps, &g, &b, k, zo)
                    .unwrap();
            let (mut a, mut o) = (vec![0i8; r * c], vec![1i8; r * c]);
            layer_norm::reference::eval(&plan, &x, &mut a).unwrap();
            layer_norm::simd::eval(&plan, &x, &mut o).unwrap();
            prop_assert_eq!(&a, &o);
            for (row_x, row_q) in x.chunks(c).zip(a.chunks(c)) {
                let v: Vec<f64> = row_x
                    .iter()
                    .map(|&q| s_x as f64 * (q as i32 - zp) as f64)
                    .collect();
                let mean = v.iter().sum::<f64>() / c as f64;
                let var = v.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / c as f64;
                for ch in 0..c {
                    let z = if var + eps as f64 > 0.0 {
                        (v[ch] - mean) / (var + eps as f64).sqrt()
                    } else {
                        0.0
                    };
                    let want = ((gamma[ch] as f64 * z + beta[ch] as f64) / s_o as f64 + zo as f64)
                        .clamp(-128.0, 127.0);
                    prop_assert!(
                        (row_q[ch] as f64 - want).abs() <= 1.0,
                        "{} vs {want}",
                        row_q[ch]
                    );
                }
            }
            Ok(())
        })
        .unwrap();
}

#[test]
fn constant_rows_output_beta() {
    let c = 5;
    let gamma = vec![1.0f32; c];
    let beta = vec![0.5f32, -0.5, 0.0, 0.25, 1.0];
    let (mut g, mut b) = (vec![0i32; c], vec![0i64; c]);
    let k = layer_norm_params(&gamma, &beta, 0.01, &mut g, &mut b).unwrap();
    let plan =
        LayerNormPlan::new(1, c, QuantParams::new(0.1, 3).unwrap(), 0.0, &g, &b, k, 0).unwrap();
    let mut o = vec![0i8; c];
    layer_norm::eval(&plan, &[42; 5], &mut o).unwrap();
    assert_eq!(o, vec![50, -50, 0, 25, 100]);
}

#[test]
fn plan_errors() {
    let (g, b) = (vec![1i32; 4], vec![0i64; 4]);
    let q = QuantParams::new(0.1, 0).unwrap();
    assert!(LayerNormPlan::new(0, 4, q, 1e-5, &g, &b, 10, 0).is_err());
    assert!(
        LayerNormPlan::new(1, 5, q, 1e-5, &g, &b, 10, 0).is_err(),
        "γ length"
    );
    assert!(LayerNormPlan::new(1, 4, q, -1.0, &g, &b, 10, 0).is_err());
    assert!(LayerNormPlan::new(1, 4, q, f32::NAN, &g, &b, 10, 0).is_err());
    assert!(LayerNormPlan::new(1, 4, q, 1e-5, &g, &b, 10, 200).is_err());
    let big = vec![1i32 << 24; 4];
    assert!(LayerNormPlan::new(1, 4, q, 1e-5, &big, &b, 10, 0).is_err());
    let (mut g2, mut b2) = (vec![7i32; 2], vec![7i64; 2]);
    assert!(layer_norm_params(&[1.0, f32::INFINITY], &[0.0, 0.0], 0.1, &mut g2, &mut b2).is_err());
    assert_eq!((g2, b2), (vec![7; 2], vec![7; 2]), "untouched on error");
    let plan = LayerNormPlan::new(2, 4, q, 1e-5, &g, &b, 10, 0).unwrap();
    let mut out = [0i8; 8];
    assert!(layer_norm::eval(&plan, &[0; 7], &mut out).is_err());
}
