//! Any bytes as a `.pcd.bin` sweep through the pillar stage: never a panic, the counts add up.
#![no_main]
use libfuzzer_sys::fuzz_target;
use xalign_core::kernels::pillars::{self, PaddedPoints, PillarAxis, PillarNet, PillarParams, PillarPlan};
use xalign_core::tensor::Requant;

fuzz_target!(|data: &[u8]| {
    let axis = PillarAxis { min: -51.2, max: 51.2, step: 3.2 };
    let p = PillarParams {
        x: axis,
        y: axis,
        z_min: -5.0,
        z_max: 3.0,
        intensity_max: 255.0,
        max_pillars: 64,
        max_points: 8,
        padding: PaddedPoints::ZeroFeatures,
    };
    let w: Vec<i8> = (0..4 * 9).map(|i| (i * 37 % 255) as i8).collect();
    let bias = [100, -100, 0, 7];
    let (m, s) = ([1 << 30; 4], [-8; 4]);
    let net = PillarNet {
        channels: 4,
        weights: &w,
        bias: &bias,
        requant: Requant { multipliers: &m, shifts: &s, output_zero_point: -128, act_min: -128, act_max: 127 },
    };
    let plan = PillarPlan::new(p, net).unwrap();
    let mut canvas = vec![0i8; plan.canvas_len()];
    let mut scratch = vec![0u8; plan.scratch_bytes];
    let st = pillars::eval(&plan, data, &mut canvas, &mut scratch).unwrap();
    assert_eq!(st.points, st.kept + st.dropped());
    assert_eq!(st.points * 20 + st.trailing_bytes, data.len());
});
