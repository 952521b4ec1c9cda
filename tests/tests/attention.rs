//! int8 attention: fast path == reference bit for bit; against f64 attention on the dequantized
//! Q, K, V within 2 output LSB; scratch O(N + dh) — bounded at the paper's size (128×128 BEV →
//! 4096 tokens, 8 heads of 32) and sufficient exactly; plan errors.

use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use xalign_core::kernels::attention::{self, pv_multiplier, AttentionPlan};
use xalign_core::kernels::softmax;
use xalign_core::tensor::{QuantParams, Requant};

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

#[derive(Debug, Clone)]
struct Case {
    n: usize,
    heads: usize,
    dh: usize,
    zp: [i32; 3],
    scale: [f32; 3],
    q: Vec<i8>,
    k: Vec<i8>,
    v: Vec<i8>,
}

fn case() -> impl Strategy<Value = Case> {
    (
        1usize..=40,
        1usize..=3,
        1usize..=19,
        [any::<i8>(), any::<i8>(), any::<i8>()],
        [0.01f32..0.1, 0.01f32..0.1, 0.01f32..0.1],
    )
        .prop_flat_map(|(n, heads, dh, zp, scale)| {
            let len = n * heads * dh;
            (
                Just((n, heads, dh, zp, scale)),
                prop::collection::vec(any::<i8>(), len),
                prop::collection::vec(any::<i8>(), len),
                prop::collection::vec(any::<i8>(), len),
            )
        })
        .prop_map(|((n, heads, dh, zp, scale), q, k, v)| Case {
            n,
            heads,
            dh,
            zp: zp.map(|z| z as i32),
            scale,
            q,
            k,
            v,
        })
}

fn plan_for<'a>(c: &Case, m: &'a [i32; 1], s: &'a [i32; 1], zo: i32) -> AttentionPlan<'a> {
    let qp = |i: usize| QuantParams::new(c.scale[i], c.zp[i]).unwrap();
    let rq = Requant {
        multipliers: m,
        shifts: s,
        output_zero_point: zo,
        act_min: -128,
        act_max: 127,
    };
    AttentionPlan::new(
        c.n,
        c.heads,
        c.dh,
        qp(0),
        qp(1),
        qp(2),
        1.0 / (c.dh as f32).sqrt(),
        rq,
    )
    .unwrap()
}

#[test]
fn simd_equals_reference_and_f64_within_2_lsb() {
    runner(150)
        .run(&case(), |c| {
            // Output scale covering V's range: the output is a convex combination of V rows.
            let s_o = c.scale[2] * 255.0 / 254.0;
            let pv = pv_multiplier(c.scale[2], s_o).unwrap();
            let (m, s) = ([pv.multiplier], [pv.shift]);
            let zo = c.zp[2];
            let plan = plan_for(&c, &m, &s, zo);
            // Garbage in the scratch: neither path may depend on its contents.
            let mut scratch = vec![0xA5u8; plan.scratch_bytes];
            let (mut a, mut b) = (vec![0i8; plan.len()], vec![1i8; plan.len()]);
            attention::reference::eval(&plan, &c.q, &c.k, &c.v, &mut a, &mut scratch).unwrap();
            // The blocked path (the plan's scratch), then the row path (the minimum).
            attention::simd::eval(&plan, &c.q, &c.k, &c.v, &mut b, &mut scratch).unwrap();
            prop_assert_eq!(&a, &b);
            b.fill(1);
            let min = &mut scratch[..plan.min_scratch_bytes];
            attention::simd::eval(&plan, &c.q, &c.k, &c.v, &mut b, min).unwrap();
            prop_assert_eq!(&a, &b);
            // f64 attention on the dequantized inputs.
            let deq = |x: &[i8], i: usize| -> Vec<f64> {
                x.iter()
                    .map(|&q| c.scale[i] as f64 * (q as i32 - c.zp[i]) as f64)
                    .collect()
            };
            let (q, k, v) = (deq(&c.q, 0), deq(&c.k, 1), deq(&c.v, 2));
            let w = c.heads * c.dh;
            let beta = 1.0 / (c.dh as f64).sqrt();
            for h in 0..c.heads {
                for i in 0..c.n {
                    let sc: Vec<f64> = (0..c.n)
                        .map(|j| {
                            (0..c.dh)
                                .map(|d| q[i * w + h * c.dh + d] * k[j * w + h * c.dh + d])
                                .sum::<f64>()
                                * beta
                        })
                        .collect();
                    let mx = sc.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                    let e: Vec<f64> = sc.iter().map(|s| (s - mx).exp()).collect();
                    let sum: f64 = e.iter().sum();
                    for d in 0..c.dh {
                        let y: f64 = (0..c.n).map(|j| e[j] / sum * v[j * w + h * c.dh + d]).sum();
                        let want = y / s_o as f64 + zo as f64;
                        let got = a[i * w + h * c.dh + d] as f64;
                        prop_assert!(
                            (got - want.clamp(-128.0, 127.0)).abs() <= 2.0,
                            "{got} vs {want}"
                        );
                    }
                }
            }
            Ok(())
        })
        .unwrap();
}

/// Soft rows: coarse scales (the plan takes the exponential table) and Q and K within ±12 of
/// their zero points (score differences of a few units, so every look-up matters); V random.
fn soft_rows(
    n: std::ops::RangeInclusive<usize>,
    heads: std::ops::RangeInclusive<usize>,
    dh: impl Strategy<Value = usize>,
    zp: impl Strategy<Value = [i8; 3]>,
) -> impl Strategy<Value = Case> {
    let near = |len: usize| prop::collection::vec(-12i32..=12, len);
    (n, heads, dh, zp, [0.3f32..0.9, 0.3f32..0.9, 0.01f32..0.1])
        .prop_flat_map(move |(n, heads, dh, zp, scale)| {
            let len = n * heads * dh;
            let v = prop::collection::vec(any::<i8>(), len);
            (Just((n, heads, dh, zp, scale)), near(len), near(len), v)
        })
        .prop_map(|((n, heads, dh, zp, scale), q, k, v)| {
            let around = |x: Vec<i32>, z: i8| -> Vec<i8> {
                x.iter()
                    .map(|&d| (z as i32 + d).clamp(-128, 127) as i8)
                    .collect()
            };
            Case {
                n,
                heads,
                dh,
                zp: zp.map(|z| z as i32),
                scale,
                q: around(q, zp[0]),
                k: around(k, zp[1]),
                v,
            }
        })
}

/// Coarse scales make the softmax's exponential table short enough to pay (the plan takes it),
/// and Q and K within ±12 of their zero points keep the rows soft (score differences of a few
/// units, so every look-up matters): the blocked path with the table, without it (its bytes
/// left out), and the row path all equal the reference, at zero points −128 and 127 among
/// random ones.
#[test]
fn blocked_with_exp_table_equals_reference() {
    let zp = (
        any::<i8>(),
        prop_oneof![Just(-128i8), Just(127), any::<i8>()],
        any::<i8>(),
    )
        .prop_map(|(a, b, c)| [a, b, c]);
    let strat = soft_rows(56..=100, 1..=3, 1usize..=19, zp);
    runner(40)
        .run(&strat, |c| {
            let pv = pv_multiplier(c.scale[2], c.scale[2] * 1.1).unwrap();
            let (m, s) = ([pv.multiplier], [pv.shift]);
            let plan = plan_for(&c, &m, &s, c.zp[0]);
            prop_assert!(plan.exp_table > 0, "table not taken: {}", plan.exp_table);
            prop_assert_eq!(plan.exp_table, plan.softmax.exp_table_len());
            let mut scratch = vec![0xA5u8; plan.scratch_bytes];
            let (mut a, mut b) = (vec![0i8; plan.len()], vec![1i8; plan.len()]);
            attention::reference::eval(&plan, &c.q, &c.k, &c.v, &mut a, &mut scratch).unwrap();
            let no_table = plan.scratch_bytes - (4 * plan.exp_table + 3);
            for bytes in [plan.scratch_bytes, no_table, plan.min_scratch_bytes] {
                b.fill(1);
                let sc = &mut scratch[..bytes];
                attention::simd::eval(&plan, &c.q, &c.k, &c.v, &mut b, sc).unwrap();
                prop_assert_eq!(&a, &b, "scratch {}", bytes);
            }
            Ok(())
        })
        .unwrap();
}

/// The AMX path (`attention/amx.rs`; where the CPU and OS have AMX, `xalign_cli::amx::request`,
/// else these run the blocked path again) against the reference: random cases (1 to 40 tokens:
/// one partial 16-row block or two or three), and soft rows with the exponential table at 56 to
/// 150 tokens (past one 64-key chunk, several row blocks), heads of 1 to 19 dims and of 31, 32,
/// 64 (the widest it takes) and 65 (the blocked path); with its scratch, the table, and
/// without the table's bytes.
#[test]
fn amx_path_equals_reference() {
    if xalign_cli::amx::request() {
        eprintln!("AMX on: the cases run on the AMX path");
    } else {
        eprintln!("AMX not available here: the cases run on the blocked path");
    }
    let check = |c: &Case, zo: i32, s_o: f32| -> Result<(), TestCaseError> {
        let pv = pv_multiplier(c.scale[2], s_o).unwrap();
        let (m, s) = ([pv.multiplier], [pv.shift]);
        let plan = plan_for(c, &m, &s, zo);
        prop_assert_eq!(plan.amx_bytes > 0, c.dh <= attention::AMX_MAX_HEAD_DIM);
        let full = plan.amx_bytes.max(plan.scratch_bytes);
        let mut scratch = vec![0xA5u8; full];
        let (mut a, mut b) = (vec![0i8; plan.len()], vec![1i8; plan.len()]);
        attention::reference::eval(&plan, &c.q, &c.k, &c.v, &mut a, &mut scratch).unwrap();
        // Without the table's bytes (at least the minimum: heads past 64 dims have no AMX
        // scratch and run the blocked path, then the row path).
        let no_table = plan
            .amx_bytes
            .saturating_sub(4 * plan.exp_table + 3)
            .max(plan.min_scratch_bytes);
        for bytes in [full, no_table] {
            b.fill(1);
            attention::simd::eval(&plan, &c.q, &c.k, &c.v, &mut b, &mut scratch[..bytes]).unwrap();
            prop_assert_eq!(&a, &b, "scratch {}", bytes);
        }
        Ok(())
    };
    runner(100)
        .run(&case(), |c| check(&c, c.zp[2], c.scale[2] * 255.0 / 254.0))
        .unwrap();
    let edge = || prop_oneof![Just(-128i8), Just(127), any::<i8>()];
    let zp = (edge(), edge(), edge()).prop_map(|(a, b, c)| [a, b, c]);
    let dh = prop_oneof![1usize..=19, Just(31), Just(32), Just(64), Just(65)];
    let strat = soft_rows(56..=150, 1..=2, dh, zp);
    runner(40)
        .run(&strat, |c| check(&c, c.zp[0], c.scale[2] * 1.1))
        .unwrap();
}

#[test]
fn scratch_is_linear_in_tokens_and_exactly_sufficient() {
    let q = QuantParams::new(0.05, 0).unwrap();
    let (m, s) = ([1 << 30], [-8]);
    let rq = Requant {
        multipliers: &m,
        shifts: &s,
        output_zero_point: 0,
        act_min: -128,
        act_max: 127,
    };
    // The paper's self-attention: 128×128 BEV, 3×3 stride-2 patches → 64×64 = 4096 tokens,
    // 256 embedding, 8 heads of 32.
    let paper = AttentionPlan::new(4096, 8, 32, q, q, q, 1.0 / 32f32.sqrt(), rq).unwrap();
    let n_by_n = 4096 * 4096 * 4;
    // The row path: 4128 i32 + 4096 u16 + 32 i16, plus alignment slack.
    assert_eq!(paper.min_scratch_bytes, 24_773);
    assert!(
        paper.min_scratch_bytes * 100 < n_by_n,
        "far below an N×N score matrix"
    );
    // The blocked path: packed Kᵀ (512 blocks × 16 pairs) and V (2 blocks × 2048 pairs × 2) as
    // 32-byte chunks, 32 column sums, four rows of 4096 scores, of 2048 probability pairs and of
    // 16 query pairs, each with its alignment slack.
    let blocked = 512 * 16 * 32 + 1 + 2 * 2048 * 2 * 32 + 1 + 32 * 4 + 3;
    let blocked = blocked + 4 * 512 * 32 + 3 + 4 * 2048 * 4 + 3 + 4 * 16 * 4 + 3;
    // Plus the exponential table: 134 M scores against one entry per difference down to
    // −31/(β·sq·sk) = −70 144 (0.05² / √32 in f32 → f64), as i32 with its alignment slack.
    assert_eq!(paper.exp_table, 70_145);
    assert_eq!(paper.exp_table, paper.softmax.exp_table_len());
    assert_eq!(paper.scratch_bytes, blocked + 4 * 70_145 + 3);
    assert!(paper.scratch_bytes * 100 < 2 * n_by_n, "O(N·dh), not N×N");
    // Exactly the stated scratch suffices, one byte less does not (at 1024 tokens to keep the
    // test fast; the bound is the same formula).
    let plan = AttentionPlan::new(512, 2, 32, q, q, q, 0.2, rq).unwrap();
    let x: Vec<i8> = (0..plan.len()).map(|i| (i * 7 % 251) as i8).collect();
    let mut out = vec![0i8; plan.len()];
    let mut scratch = vec![0u8; plan.scratch_bytes];
    attention::eval(&plan, &x, &x, &x, &mut out, &mut scratch).unwrap();
    let blocked = out.clone();
    // The plan's table pays here (524 288 scores, 62 000 entries); without its bytes the
    // blocked path computes every exponential, with the same bytes out.
    assert_eq!(plan.exp_table, 62_000);
    out.fill(0);
    let no_table = plan.scratch_bytes - (4 * plan.exp_table + 3);
    attention::eval(&plan, &x, &x, &x, &mut out, &mut scratch[..no_table]).unwrap();
    assert_eq!(out, blocked);
    // The minimum runs too (the row path), with the same bytes out.
    out.fill(0);
    let min = plan.min_scratch_bytes;
    attention::eval(&plan, &x, &x, &x, &mut out, &mut scratch[..min]).unwrap();
    assert_eq!(out, blocked);
    // The bytes the row path's three arrays occupy: one fewer cannot work, whatever the
    // alignment.
    let short = 4 * (512 + 32) + 2 * 512 + 2 * 32 - 1;
    for s in [short, short / 2, 0] {
        assert!(attention::eval(&plan, &x, &x, &x, &mut out, &mut scratch[..s]).is_err());
        assert!(
            attention::reference::eval(&plan, &x, &x, &x, &mut out, &mut scratch[..s]).is_err()
        );
    }
}

#[test]
fn plan_errors() {
    let q = QuantParams::new(0.05, 0).unwrap();
    let (m, s) = ([1 << 30], [-8]);
    let rq = Requant {
        multipliers: &m,
        shifts: &s,
        output_zero_point: 0,
        act_min: -128,
        act_max: 127,
    };
    assert!(AttentionPlan::new(0, 1, 4, q, q, q, 0.5, rq).is_err());
    assert!(AttentionPlan::new(70_000, 1, 4, q, q, q, 0.5, rq).is_err());
    assert!(AttentionPlan::new(4, 1, 4, q, q, q, f32::NAN, rq).is_err());
    let bad = QuantParams {
        scale: -1.0,
        zero_point: 0,
    };
    assert!(AttentionPlan::new(4, 1, 4, bad, q, q, 0.5, rq).is_err());
    let p = AttentionPlan::new(4, 2, 4, q, q, q, 0.5, rq).unwrap();
    let mut out = vec![0i8; 32];
    let mut scratch = vec![0u8; p.scratch_bytes];
    assert!(attention::eval(&p, &[0; 31], &[0; 32], &[0; 32], &mut out, &mut scratch).is_err());
}

/// A table the caller keeps (`eval_with_table`) gives the reference's bytes call after call on
/// every path (AMX where on, blocked, row by row): one table per path, its entries poisoned
/// before the first call, over calls whose rows reach further each time (queries and keys
/// within ±2, ±12 of their zero points, then anywhere), so later calls read what earlier ones
/// wrote and extend it (under `force-scalar` the reference runs and the table stays empty). A
/// table of another scaling is refused with nothing written.
#[test]
fn a_kept_table_equals_the_reference_call_after_call() {
    xalign_cli::amx::request();
    let (n, heads, dh) = (48usize, 2usize, 8usize);
    let (zq, zk, zv) = (-7i32, 11i32, 3i32);
    let qp = |s: f32, z: i32| QuantParams::new(s, z).unwrap();
    let pv = pv_multiplier(0.05, 0.06).unwrap();
    let (m, s) = ([pv.multiplier], [pv.shift]);
    let rq = Requant {
        multipliers: &m,
        shifts: &s,
        output_zero_point: -5,
        act_min: -128,
        act_max: 127,
    };
    let beta = 1.0 / (dh as f32).sqrt();
    let plan = |sq: f32| {
        AttentionPlan::new(
            n,
            heads,
            dh,
            qp(sq, zq),
            qp(0.5, zk),
            qp(0.05, zv),
            beta,
            rq,
        )
        .unwrap()
    };
    let p = plan(0.5);
    let len = p.softmax.exp_table_len();
    let mut x = 0x853C_49E6_748F_EA9Bu64;
    let mut draw = |z: i32, spread: i32| -> Vec<i8> {
        (0..n * heads * dh)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                let d = (x % (2 * spread as u64 + 1)) as i32 - spread;
                (z + d).clamp(-128, 127) as i8
            })
            .collect()
    };
    let calls: Vec<[Vec<i8>; 3]> = [2, 12, 255]
        .iter()
        .map(|&spread| [draw(zq, spread), draw(zk, spread), draw(zv, 255)])
        .collect();
    for bytes in [p.amx_bytes, p.scratch_bytes, p.min_scratch_bytes] {
        let mut entries = vec![0x7F7F_7F7Fi32; len];
        let mut table = softmax::simd::ExpTable::new(&p.softmax, &mut entries).unwrap();
        let mut scratch = vec![0xA5u8; bytes.max(p.min_scratch_bytes)];
        let mut reached = 0;
        for (c, [q, k, v]) in calls.iter().enumerate() {
            let mut want = vec![0i8; p.len()];
            attention::reference::eval(&p, q, k, v, &mut want, &mut scratch).unwrap();
            let mut got = vec![1i8; p.len()];
            attention::eval_with_table(&p, q, k, v, &mut got, &mut scratch, &mut table).unwrap();
            assert_eq!(got, want, "scratch {bytes}, call {c}");
            assert!(table.filled() >= reached, "scratch {bytes}, call {c}");
            reached = table.filled();
        }
        // (Under `force-scalar` the reference runs and leaves the table alone.)
        if !xalign_core::FORCE_SCALAR {
            assert!(
                reached > 256,
                "the calls reach past the first run: {reached} of {len}"
            );
        }
        // Another scaling (the queries' scale): refused, the output untouched.
        let other = plan(0.25);
        let [q, k, v] = &calls[0];
        let mut out = vec![9i8; p.len()];
        assert_eq!(
            attention::eval_with_table(&other, q, k, v, &mut out, &mut scratch, &mut table),
            Err(xalign_core::error::Error::ShapeMismatch)
        );
        assert!(out.iter().all(|&b| b == 9));
    }
}
