//! The built-in pipeline: a BEV-shaped chain of int8 ops on generated data — 3×3 conv + ReLU,
//! depthwise 3×3, residual add, 2×2 max pool, bilinear resize back, grid sample onto a rotated
//! output grid, 1×1 conv to six class logits, sigmoid table. Every stage runs on the fast path
//! and on the reference; the run fails if any byte differs.

use std::fmt::Write;
use std::time::Instant;
use xalign_core::kernels::conv::{self, Conv2dParams, Conv2dPlan};
use xalign_core::kernels::elementwise::{self, AddParams, BinaryOp, BinaryPlan};
use xalign_core::kernels::grid_sample::{self, GridSamplePlan, GridTap, SampleMode};
use xalign_core::kernels::lut::{self, LutFunction, LutPlan};
use xalign_core::kernels::pool::{self, PoolKind, PoolParams, PoolPlan};
use xalign_core::kernels::resize::{self, ResizeMethod, ResizePlan};
use xalign_core::tensor::{per_channel_multipliers, QuantParams, Requant};
use xalign_core::{Activation, Error, Padding, Shape4};

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> i8 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 56) as i8
    }
    fn vec(&mut self, n: usize, scale: i8) -> Vec<i8> {
        (0..n)
            .map(|_| (self.next() as i16 * scale as i16 / 127) as i8)
            .collect()
    }
}

struct ConvLayer {
    w: Vec<i8>,
    bias: Vec<i32>,
    m: Vec<i32>,
    s: Vec<i32>,
    filter: Shape4,
    params: Conv2dParams,
    act: (i32, i32),
    out_q: QuantParams,
}

impl ConvLayer {
    #[allow(clippy::too_many_arguments)]
    fn new(
        rng: &mut Rng,
        cin: usize,
        cout: usize,
        k: usize,
        groups: usize,
        in_q: QuantParams,
        out_q: QuantParams,
        act: Activation,
    ) -> Result<Self, Error> {
        let filter = Shape4::new(cout, k, k, cin / groups);
        let w = rng.vec(filter.elements()?, 127);
        let bias = (0..cout).map(|i| (i as i32 % 7 - 3) * 200).collect();
        let ws: Vec<f32> = (0..cout).map(|i| 0.004 + 0.0005 * (i % 5) as f32).collect();
        let (mut m, mut s) = (vec![0; cout], vec![0; cout]);
        per_channel_multipliers(in_q.scale, &ws, out_q.scale, &mut m, &mut s)?;
        let params = Conv2dParams {
            padding: Padding::same_all(k / 2),
            groups,
            ..Conv2dParams::default()
        };
        Ok(ConvLayer {
            w,
            bias,
            m,
            s,
            filter,
            params,
            act: act.int8_range(out_q.scale, out_q.zero_point)?,
            out_q,
        })
    }
    fn plan(&self, input: Shape4, in_zp: i32) -> Result<Conv2dPlan<'_>, Error> {
        let rq = Requant {
            multipliers: &self.m,
            shifts: &self.s,
            output_zero_point: self.out_q.zero_point,
            act_min: self.act.0,
            act_max: self.act.1,
        };
        Conv2dPlan::new(
            self.params,
            input,
            in_zp,
            self.filter,
            &self.w,
            Some(&self.bias),
            rq,
        )
    }
}

/// Runs the pipeline, returns the printed report; fails if a kernel rejects its input or the
/// fast path differs from the reference anywhere.
pub fn run(size: usize, repeat: usize, seed: u64) -> Result<String, String> {
    let (report, identical) =
        run_checked(size, repeat, seed).map_err(|e| format!("pipeline rejected: {e}"))?;
    if identical {
        Ok(report)
    } else {
        Err(format!("{report}the fast path differs from the reference"))
    }
}

fn run_checked(size: usize, repeat: usize, seed: u64) -> Result<(String, bool), Error> {
    let mut rng = Rng(seed);
    let c = 32;
    let q_in = QuantParams::new(0.05, -10)?;
    let q1 = QuantParams::new(0.04, -128)?;
    let q2 = QuantParams::new(0.06, 3)?;
    let q3 = QuantParams::new(0.08, -20)?;
    let bev = Shape4::new(1, size, size, c);
    let x = rng.vec(bev.elements()?, 127);

    let l1 = ConvLayer::new(&mut rng, c, c, 3, 1, q_in, q1, Activation::Relu)?;
    let l2 = ConvLayer::new(&mut rng, c, c, 3, c, q1, q2, Activation::None)?;
    let head = ConvLayer::new(
        &mut rng,
        c,
        6,
        1,
        1,
        q3,
        QuantParams::new(0.1, 0)?,
        Activation::None,
    )?;
    let p1 = l1.plan(bev, q_in.zero_point)?;
    let p2 = l2.plan(p1.output, q1.zero_point)?;
    let add = BinaryPlan::new(
        BinaryOp::Add(AddParams::from_scales(
            q_in.scale,
            q_in.zero_point,
            q2.scale,
            q2.zero_point,
            q3.scale,
            q3.zero_point,
        )?),
        bev,
        p2.output,
        -128,
        127,
    )?;
    let mp = PoolPlan::new(
        PoolParams {
            kind: PoolKind::Max,
            filter_h: 2,
            filter_w: 2,
            stride_h: 2,
            stride_w: 2,
            padding: Padding::default(),
        },
        bev,
        -128,
        127,
    )?;
    let up = ResizePlan::new(mp.output, size, size, ResizeMethod::Bilinear, false, true)?;
    // The output grid: the BEV rotated by 10° (the head's grid transform), half outside at the corners.
    let (sn, cs) = (10f32.to_radians().sin(), 10f32.to_radians().cos());
    let mut grid = Vec::with_capacity(size * size * 2);
    for i in 0..size {
        for j in 0..size {
            let (u, v) = (
                (j as f32 + 0.5) / size as f32 * 2.0 - 1.0,
                (i as f32 + 0.5) / size as f32 * 2.0 - 1.0,
            );
            grid.extend_from_slice(&[cs * u - sn * v, sn * u + cs * v]);
        }
    }
    let mut taps = vec![GridTap::default(); GridSamplePlan::table_len(size, size)];
    let gs = GridSamplePlan::new(
        bev,
        q3,
        q3,
        &grid,
        size,
        size,
        SampleMode::Bilinear,
        false,
        &mut taps,
    )?;
    let ph = head.plan(gs.output, q3.zero_point)?;
    let sig = LutPlan::new(
        LutFunction::Sigmoid,
        head.out_q,
        QuantParams::new(1.0 / 256.0, -128)?,
    )?;

    let scratch_len = [p1.scratch_bytes, p2.scratch_bytes, ph.scratch_bytes]
        .into_iter()
        .max()
        .unwrap_or(0);
    let mut scratch = vec![0u8; scratch_len];
    let n = |s: Shape4| s.n * s.h * s.w * s.c;
    let mut run_once = |fast: bool| -> Result<(Vec<i8>, [f64; 8]), Error> {
        let mut t = [0f64; 8];
        let mut clock = Instant::now();
        let mut lap = |k: usize, clock: &mut Instant| {
            t[k] += clock.elapsed().as_secs_f64();
            *clock = Instant::now();
        };
        let (mut a, mut b, mut r) = (
            vec![0i8; n(p1.output)],
            vec![0i8; n(p2.output)],
            vec![0i8; n(bev)],
        );
        let (mut m, mut u, mut g) = (
            vec![0i8; n(mp.output)],
            vec![0i8; n(bev)],
            vec![0i8; n(bev)],
        );
        let (mut logits, mut probs) = (vec![0i8; n(ph.output)], vec![0i8; n(ph.output)]);
        if fast {
            conv::eval(&p1, &x, &mut a, &mut scratch)?;
            lap(0, &mut clock);
            conv::eval(&p2, &a, &mut b, &mut scratch)?;
            lap(1, &mut clock);
            elementwise::eval(&add, &x, &b, &mut r)?;
            lap(2, &mut clock);
            pool::eval(&mp, &r, &mut m)?;
            lap(3, &mut clock);
            resize::eval(&up, &m, &mut u)?;
            lap(4, &mut clock);
            grid_sample::eval(&gs, &u, &mut g)?;
            lap(5, &mut clock);
            conv::eval(&ph, &g, &mut logits, &mut scratch)?;
            lap(6, &mut clock);
            lut::eval(&sig, &logits, &mut probs)?;
            lap(7, &mut clock);
        } else {
            conv::reference::eval(&p1, &x, &mut a)?;
            conv::reference::eval(&p2, &a, &mut b)?;
            elementwise::reference::eval(&add, &x, &b, &mut r)?;
            pool::reference::eval(&mp, &r, &mut m)?;
            resize::reference::eval(&up, &m, &mut u)?;
            grid_sample::reference::eval(&gs, &u, &mut g)?;
            conv::reference::eval(&ph, &g, &mut logits)?;
            lut::reference::eval(&sig, &logits, &mut probs)?;
        }
        Ok((probs, t))
    };

    let (reference, _) = run_once(false)?;
    let mut times = Vec::new();
    let mut stage = [0f64; 8];
    let mut fast = Vec::new();
    for _ in 0..repeat {
        let t0 = Instant::now();
        let (out, t) = run_once(true)?;
        times.push(t0.elapsed().as_secs_f64());
        for (s, v) in stage.iter_mut().zip(t) {
            *s += v / repeat as f64;
        }
        fast = out;
    }
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    let identical = fast == reference;
    let mut r = String::new();
    let _ = writeln!(
        r,
        "built-in pipeline on a generated {size}×{size}×{c} BEV feature map (seed {seed}):"
    );
    let names = [
        "conv 3×3 + ReLU",
        "depthwise 3×3",
        "residual add",
        "max pool 2×2",
        "bilinear resize ×2",
        "grid sample (rotated grid)",
        "conv 1×1 → 6 class logits",
        "sigmoid table",
    ];
    for (name, t) in names.iter().zip(stage) {
        let _ = writeln!(r, "  {name:<28} {:>8.3} ms", t * 1e3);
    }
    let _ = writeln!(r, "median over {repeat} runs: {:.3} ms", median * 1e3);
    let classes = [
        "drivable",
        "ped_crossing",
        "walkway",
        "stop_line",
        "carpark",
        "divider",
    ];
    let _ = write!(r, "mean class probability:");
    for (k, name) in classes.iter().enumerate() {
        let mean: f64 = fast
            .iter()
            .skip(k)
            .step_by(6)
            .map(|&v| (v as f64 + 128.0) / 256.0)
            .sum::<f64>()
            / (size * size) as f64;
        let _ = write!(r, " {name} {mean:.3}");
    }
    let _ = writeln!(r);
    let checksum = fast.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &v| {
        (h ^ v as u8 as u64).wrapping_mul(0x100_0000_01b3)
    });
    let _ = writeln!(
        r,
        "output FNV-1a 0x{checksum:016x}; fast path == reference: {}",
        if identical { "yes, bit for bit" } else { "NO" }
    );
    Ok((r, identical))
}

#[cfg(test)]
mod tests {
    #[test]
    fn pipeline_runs_and_paths_agree() {
        let report = super::run(16, 1, 3).unwrap();
        assert!(report.contains("bit for bit"));
    }
}
