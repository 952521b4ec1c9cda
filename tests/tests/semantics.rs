//! Ops outside TFLite's bit-exact set (grid sample, concat requantization, LUT activations)
//! checked against a plain f64 model of their definition, on dequantized inputs.

use xalign_core::kernels::concat::{self, Axis, ConcatPlan};
use xalign_core::kernels::grid_sample::{self, GridSamplePlan, GridTap, SampleMode};
use xalign_core::kernels::lut::{self, LutFunction, LutPlan};
use xalign_core::tensor::QuantParams;
use xalign_core::Shape4;

struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> u32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 33) as u32
    }
    fn i8(&mut self) -> i8 {
        self.next() as i8
    }
    fn unit(&mut self) -> f32 {
        self.next() as f32 / (1u64 << 31) as f32
    }
}

/// PyTorch's grid_sample (zeros padding) in f64 on a dequantized NHWC input.
fn grid_sample_f64(
    x: &[f64],
    s: Shape4,
    grid: &[f32],
    oh: usize,
    ow: usize,
    bilinear: bool,
    ac: bool,
) -> Vec<f64> {
    let mut out = vec![0.0; s.n * oh * ow * s.c];
    let at = |b: usize, y: i64, xx: i64, c: usize| -> f64 {
        if y < 0 || xx < 0 || y >= s.h as i64 || xx >= s.w as i64 {
            0.0
        } else {
            x[s.offset(b, y as usize, xx as usize, c)]
        }
    };
    for b in 0..s.n {
        for p in 0..oh * ow {
            let (gx, gy) = (grid[2 * p] as f64, grid[2 * p + 1] as f64);
            let un = |g: f64, n: usize| {
                if ac {
                    (g + 1.0) / 2.0 * (n as f64 - 1.0)
                } else {
                    ((g + 1.0) * n as f64 - 1.0) / 2.0
                }
            };
            let (fx, fy) = (un(gx, s.w), un(gy, s.h));
            for c in 0..s.c {
                out[(b * oh * ow + p) * s.c + c] = if bilinear {
                    let (x0, y0) = (fx.floor(), fy.floor());
                    let (ax, ay) = (fx - x0, fy - y0);
                    let (x0, y0) = (x0 as i64, y0 as i64);
                    at(b, y0, x0, c) * (1.0 - ax) * (1.0 - ay)
                        + at(b, y0, x0 + 1, c) * ax * (1.0 - ay)
                        + at(b, y0 + 1, x0, c) * (1.0 - ax) * ay
                        + at(b, y0 + 1, x0 + 1, c) * ax * ay
                } else {
                    at(
                        b,
                        fy.round_ties_even() as i64,
                        fx.round_ties_even() as i64,
                        c,
                    )
                };
            }
        }
    }
    out
}

#[test]
fn grid_sample_matches_pytorch_semantics_within_one_lsb() {
    let mut r = Lcg(11);
    for case in 0..24 {
        let s = Shape4::new(1 + case % 2, 3 + case % 5, 4 + case % 3, 1 + case * 3 % 19);
        let (oh, ow) = (2 + case % 4, 3 + case % 5);
        let qi = QuantParams::new(
            0.02 + 0.01 * (case % 3) as f32,
            (case as i32 * 37 % 256) - 128,
        )
        .unwrap();
        let qo = QuantParams::new(0.025, (case as i32 * 53 % 256) - 128).unwrap();
        let x: Vec<i8> = (0..s.n * s.h * s.w * s.c).map(|_| r.i8()).collect();
        let grid: Vec<f32> = (0..oh * ow * 2).map(|_| r.unit() * 2.6 - 1.3).collect();
        let (bil, ac) = (case % 2 == 0, case % 4 < 2);
        let mut table = vec![GridTap::default(); GridSamplePlan::table_len(oh, ow)];
        let mode = if bil {
            SampleMode::Bilinear
        } else {
            SampleMode::Nearest
        };
        let plan = GridSamplePlan::new(s, qi, qo, &grid, oh, ow, mode, ac, &mut table).unwrap();
        let mut out = vec![0i8; s.n * oh * ow * s.c];
        grid_sample::eval(&plan, &x, &mut out).unwrap();
        let xf: Vec<f64> = x
            .iter()
            .map(|&v| qi.scale as f64 * (v as i32 - qi.zero_point) as f64)
            .collect();
        let want = grid_sample_f64(&xf, s, &grid, oh, ow, bil, ac);
        for (i, (&o, &w)) in out.iter().zip(&want).enumerate() {
            let exact = (w / qo.scale as f64 + qo.zero_point as f64).clamp(-128.0, 127.0);
            assert!(
                (o as f64 - exact).abs() <= 1.0,
                "case {case} elem {i}: got {o}, f64 {exact:.3}"
            );
        }
    }
}

#[test]
fn concat_requantizes_within_half_lsb_and_copies_exactly() {
    let mut r = Lcg(5);
    let qo = QuantParams::new(0.05, -7).unwrap();
    let a_q = QuantParams::new(0.02, 100).unwrap();
    let b_q = qo;
    let (sa, sb) = (Shape4::new(2, 3, 4, 5), Shape4::new(2, 3, 4, 3));
    let a: Vec<i8> = (0..120).map(|_| r.i8()).collect();
    let b: Vec<i8> = (0..72).map(|_| r.i8()).collect();
    let plan = ConcatPlan::new(Axis::C, &[(sa, a_q), (sb, b_q)], qo).unwrap();
    let mut out = vec![0i8; 2 * 3 * 4 * 8];
    concat::eval(&plan, &[&a, &b], &mut out).unwrap();
    for px in 0..24 {
        for c in 0..5 {
            let real = a_q.scale as f64 * (a[px * 5 + c] as i32 - a_q.zero_point) as f64;
            let exact = (real / qo.scale as f64 + qo.zero_point as f64).clamp(-128.0, 127.0);
            assert!(
                (out[px * 8 + c] as f64 - exact).abs() <= 0.5 + 1e-9,
                "q={} got {} exact {exact}",
                a[px * 5 + c],
                out[px * 8 + c]
            );
        }
        assert_eq!(&out[px * 8 + 5..px * 8 + 8], &b[px * 3..px * 3 + 3]);
    }
}

#[test]
fn lut_tables_are_within_half_lsb_of_f64() {
    let qi = QuantParams::new(0.0625, -3).unwrap();
    let qo = QuantParams::new(1.0 / 128.0, -1).unwrap();
    for f in [
        LutFunction::Sigmoid,
        LutFunction::Tanh,
        LutFunction::Gelu,
        LutFunction::Silu,
        LutFunction::HardSwish,
        LutFunction::GeluTanh,
    ] {
        let plan = LutPlan::new(f, qi, qo).unwrap();
        let input: Vec<i8> = (-128..=127).collect();
        let mut out = vec![0i8; 256];
        lut::eval(&plan, &input, &mut out).unwrap();
        for (&q, &o) in input.iter().zip(&out) {
            let x = qi.scale as f64 * (q as i32 - qi.zero_point) as f64;
            let exact = (f.apply(x) / qo.scale as f64 + qo.zero_point as f64).clamp(-128.0, 127.0);
            assert!(
                (o as f64 - exact).abs() <= 0.5 + 1e-9,
                "{f:?} q={q}: {o} vs {exact}"
            );
        }
    }
    // Spot values against closed forms (not the table's own f64 function).
    let sig = LutPlan::new(
        LutFunction::Sigmoid,
        QuantParams::new(0.1, 0).unwrap(),
        QuantParams::new(1.0 / 256.0, -128).unwrap(),
    )
    .unwrap();
    assert_eq!(sig.table[0], 0); // sigmoid(0) = 0.5 -> 128 steps above -128
    assert_eq!(sig.table[127], 127); // sigmoid(12.7) rounds to 256 steps, clamped
}
