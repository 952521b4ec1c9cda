//! The channel-attention kernel (op 20) against an f64 computation of the same arithmetic on
//! the dequantized inputs, over random shapes (odd channel counts, one channel per head, many
//! tokens), extreme zero points and per-head temperatures; and its plan errors.

use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use xalign_core::kernels::attention::pv_multiplier;
use xalign_core::kernels::channel_attention::{self, ChannelAttentionPlan, MAX_TOKENS};
use xalign_core::tensor::{QuantParams, Requant};

#[derive(Debug, Clone)]
struct Case {
    tokens: usize,
    heads: usize,
    d: usize,
    zq: i32,
    zk: i32,
    zv: i32,
    sq: f32,
    sv: f32,
    betas: Vec<f32>,
    q: Vec<i8>,
    k: Vec<i8>,
    v: Vec<i8>,
}

fn case() -> impl Strategy<Value = Case> {
    (
        1usize..40,
        1usize..5,
        1usize..9,
        -128i32..128,
        -128i32..128,
        -128i32..128,
    )
        .prop_flat_map(|(n, h, d, zq, zk, zv)| {
            let len = n * h * d;
            (
                Just((n, h, d, zq, zk, zv)),
                0.001f32..0.05,
                0.01f32..0.2,
                proptest::collection::vec(0.1f32..30.0, h),
                proptest::collection::vec(any::<i8>(), len),
                proptest::collection::vec(any::<i8>(), len),
                proptest::collection::vec(any::<i8>(), len),
            )
        })
        .prop_map(
            |((tokens, heads, d, zq, zk, zv), sq, sv, betas, q, k, v)| Case {
                tokens,
                heads,
                d,
                zq,
                zk,
                zv,
                sq,
                sv,
                betas,
                q,
                k,
                v,
            },
        )
}

/// The op's formula in f64 on the dequantized inputs, as output steps before rounding.
fn f64_steps(c: &Case, so: f32, zo: i32) -> Vec<f64> {
    let (n, ch) = (c.tokens, c.heads * c.d);
    let deq = |x: &[i8], t: usize, col: usize, z: i32, s: f32| {
        (x[t * ch + col] as i32 - z) as f64 * s as f64
    };
    let mut out = vec![0.0; n * ch];
    for h in 0..c.heads {
        for i in 0..c.d {
            let scores: Vec<f64> = (0..c.d)
                .map(|j| {
                    (0..n)
                        .map(|t| {
                            deq(&c.q, t, h * c.d + i, c.zq, c.sq)
                                * deq(&c.k, t, h * c.d + j, c.zk, c.sq)
                        })
                        .sum::<f64>()
                        * c.betas[h] as f64
                })
                .collect();
            let max = scores.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let e: Vec<f64> = scores.iter().map(|s| (s - max).exp()).collect();
            let sum: f64 = e.iter().sum();
            for t in 0..n {
                let y: f64 = (0..c.d)
                    .map(|j| e[j] / sum * deq(&c.v, t, h * c.d + j, c.zv, c.sv))
                    .sum();
                out[t * ch + h * c.d + i] = (y / so as f64 + zo as f64).clamp(-128.0, 127.0);
            }
        }
    }
    out
}

#[test]
fn channel_attention_is_the_f64_formula_within_1_5_lsb() {
    let mut runner = TestRunner::new_with_rng(
        Config {
            cases: 200,
            failure_persistence: None,
            ..Config::default()
        },
        TestRng::deterministic_rng(RngAlgorithm::ChaCha),
    );
    runner
        .run(&case(), |c| {
            let ch = c.heads * c.d;
            // Output scale: |y| ≤ 128·s_v, with a zero point that is not 0.
            let (so, zo) = (c.sv, 3);
            let m = pv_multiplier(c.sv, so).unwrap();
            let (mult, shift) = ([m.multiplier], [m.shift]);
            let betas: Vec<i32> = c.betas.iter().map(|b| b.to_bits() as i32).collect();
            let qp = |s: f32, z: i32| QuantParams::new(s, z).unwrap();
            let plan = ChannelAttentionPlan::new(
                c.tokens,
                ch,
                c.heads,
                qp(c.sq, c.zq),
                qp(c.sq, c.zk),
                qp(c.sv, c.zv),
                &betas,
                Requant {
                    multipliers: &mult,
                    shifts: &shift,
                    output_zero_point: zo,
                    act_min: -128,
                    act_max: 127,
                },
            )
            .unwrap();
            let mut scratch = vec![0u8; plan.scratch_bytes];
            let mut out = vec![0i8; c.tokens * ch];
            channel_attention::eval(&plan, &c.q, &c.k, &c.v, &mut out, &mut scratch).unwrap();
            let want = f64_steps(&c, so, zo);
            for (k, (&g, &w)) in out.iter().zip(&want).enumerate() {
                prop_assert!(
                    (g as f64 - w).abs() <= 1.5,
                    "element {k}: {g} vs {w:.3} ({c:?})"
                );
            }
            // No scratch is an error, not a panic.
            prop_assert!(
                channel_attention::eval(&plan, &c.q, &c.k, &c.v, &mut out, &mut []).is_err()
            );
            Ok(())
        })
        .unwrap();
}

#[test]
fn plan_errors() {
    let q = QuantParams::new(0.01, 0).unwrap();
    let (m, s) = ([1 << 30], [0]);
    let rq = Requant {
        multipliers: &m,
        shifts: &s,
        output_zero_point: 0,
        act_min: -128,
        act_max: 127,
    };
    let one = [1.0f32.to_bits() as i32; 3];
    assert!(ChannelAttentionPlan::new(4, 6, 3, q, q, q, &one, rq).is_ok());
    // Heads that do not divide the channels, zero sizes, a β per head missing, too many tokens.
    assert!(ChannelAttentionPlan::new(4, 7, 3, q, q, q, &one, rq).is_err());
    assert!(ChannelAttentionPlan::new(0, 6, 3, q, q, q, &one, rq).is_err());
    assert!(ChannelAttentionPlan::new(4, 6, 0, q, q, q, &one, rq).is_err());
    assert!(ChannelAttentionPlan::new(4, 6, 3, q, q, q, &one[..2], rq).is_err());
    assert!(ChannelAttentionPlan::new(MAX_TOKENS + 1, 6, 3, q, q, q, &one, rq).is_err());
    // β must be finite and positive.
    for bad in [0.0f32, -1.0, f32::NAN, f32::INFINITY] {
        let b = [bad.to_bits() as i32; 3];
        assert!(
            ChannelAttentionPlan::new(4, 6, 3, q, q, q, &b, rq).is_err(),
            "{bad}"
        );
    }
    // Buffers of the wrong size.
    let plan = ChannelAttentionPlan::new(4, 6, 3, q, q, q, &one, rq).unwrap();
    let mut scratch = vec![0u8; plan.scratch_bytes];
    let x = [0i8; 24];
    let mut out = [0i8; 23];
    assert!(channel_attention::eval(&plan, &x, &x, &x, &mut out, &mut scratch).is_err());
}
