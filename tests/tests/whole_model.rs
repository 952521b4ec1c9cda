//! The shipped whole models (`weights/concat`, `weights/all`): one `.xam` holds the frame end to
//! end (camera encoder, uint8 depth softmax, voxel pooling, LiDAR pillars, fuser — self-attention
//! for X-Align_all — BEV encoder, head, sigmoid); the manifest compiles to a valid plan at the
//! liveness lower bound; and the int8 model tracks the f32 pipeline on a held-out frame.

use std::path::PathBuf;
use xalign_cli::frames;
use xalign_cli::runner::{gt_model_order, Int8Runner, IouMeter};
use xalign_cli::synth::{self, SynthConfig};
use xalign_cli::xam::builder::AlignedBytes;
use xalign_cli::xam::compile::{to_model_layout, RangeRule};
use xalign_cli::xam::manifest::{compile_manifest, read_meta, F32Pipeline, Manifest};
use xalign_core::model::{DType, Model, Op};

fn weights(v: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../weights")
        .join(v)
}

fn frame(seed: u64) -> frames::RecordedFrame {
    let dir = std::env::temp_dir().join(format!("xalign-whole-{seed}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let cfg = SynthConfig {
        frames: 1,
        seed,
        image_width: 176,
        image_height: 96,
        first: 0,
    };
    synth::generate(&dir, &cfg, &|| {}).unwrap();
    let f = frames::load(&dir.join(synth::frame_dir_name(0)), None).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    f
}

#[test]
fn the_shipped_models_hold_the_whole_frame() {
    for (v, attention) in [("concat", false), ("all", true)] {
        let bytes = AlignedBytes::new(&std::fs::read(weights(v).join("model.xam")).unwrap());
        let m = Model::parse(bytes.as_slice()).unwrap();
        let ops: Vec<Op> = (0..m.header().node_count)
            .map(|n| Op::from_code(m.node(n).unwrap().op).unwrap())
            .collect();
        for op in [
            Op::Conv2d,
            Op::Softmax,
            Op::VoxelPool,
            Op::Pillars,
            Op::Concat,
            Op::Resize,
            Op::Lut,
        ] {
            assert!(ops.contains(&op), "{v}: no {op:?}");
        }
        assert_eq!(ops.contains(&Op::Attention), attention, "{v}");
        // The depth softmax writes uint8 for voxel pooling.
        let vp = (0..m.header().node_count)
            .find(|&n| ops[n] == Op::VoxelPool)
            .unwrap();
        let node = m.node(vp).unwrap();
        let depth = m.tensor(m.node_tensor(&node, 0)).unwrap();
        assert_eq!(depth.dtype, DType::U8);
        assert_eq!(depth.per_tensor(), Some((1.0 / 256.0, 0)));
        let meta = read_meta(&m).unwrap();
        assert_eq!(meta.classes, synth::scene::CLASS_NAMES);
        assert_eq!(
            (meta.output_cells, meta.image_width, meta.image_height),
            (200, 176, 96)
        );
        assert_eq!(meta.rig, synth::rig::Calibration::nuscenes_like(176, 96));
    }
}

#[test]
fn the_manifest_compiles_at_the_lower_bound_and_the_shipped_int8_tracks_f32() {
    let pipeline =
        F32Pipeline::new(Manifest::load(&weights("all").join("manifest.toml")).unwrap()).unwrap();
    let calib = frame(1000);
    let compiled = compile_manifest(
        &pipeline,
        std::slice::from_ref(&calib),
        RangeRule::Percentile(99.99),
        |_| {},
    )
    .unwrap();
    let plan = &compiled.plan;
    assert!(
        plan.arena_bytes as f64 <= 1.05 * plan.lower_bound.0 as f64,
        "{plan:?}"
    );
    assert!(Model::parse(AlignedBytes::new(&compiled.bytes).as_slice()).is_ok());
    // Accuracy on the shipped model (calibrated on 8 frames; one frame is too few).
    let bytes = AlignedBytes::new(&std::fs::read(weights("all").join("model.xam")).unwrap());
    let m = Model::parse(bytes.as_slice()).unwrap();
    let mut arena = AlignedBytes::zeroed(m.arena_bytes());
    let mut runner = Int8Runner::new(m, arena.as_mut_slice()).unwrap();
    let held_out = frame(424242);
    let r = runner.run(&held_out, None, &[]).unwrap();
    let f = pipeline
        .run(pipeline.images(&held_out, None, &[]), &held_out.lidar)
        .unwrap();
    // f32 probabilities [1, 6, 200, 200] → (ix, iy, class).
    let want = to_model_layout(f.probs.as_f32().unwrap(), &f.probs.shape);
    let (cells, k) = (200, 6);
    // Probabilities saturate, so their SQNR says little; the decisions are what the metric reads.
    let agree = want
        .iter()
        .zip(&r.probs)
        .filter(|(a, b)| (**a >= 0.5) == (**b >= 0.5))
        .count() as f64
        / want.len() as f64;
    let mad = want
        .iter()
        .zip(&r.probs)
        .map(|(a, b)| (a - b).abs() as f64)
        .sum::<f64>()
        / want.len() as f64;
    println!("whole model int8 vs f32: decisions agree on {:.2} % of cells x classes, mean |dp| {mad:.4}", agree * 100.0);
    assert!(agree >= 0.99, "{agree}");
    assert!(mad <= 0.02, "{mad}");
    // Same decisions nearly everywhere, and the same LiDAR statistics.
    let gt = gt_model_order(held_out.gt_bev.as_ref().unwrap(), cells).unwrap();
    let (mut a, mut b) = (IouMeter::new(k), IouMeter::new(k));
    a.add(&r.probs, &gt);
    b.add(&want, &gt);
    assert!(
        (a.miou() - b.miou()).abs() < 0.02,
        "{} vs {}",
        a.miou(),
        b.miou()
    );
    assert_eq!(r.lidar.kept as usize, f.stats.kept);
    assert_eq!(r.lidar.pillars as usize, f.stats.pillars);
}

/// The persistent exponential tables (`Interpreter::table_bytes` more arena) change no byte:
/// X-Align_all's attention node keeps its table over three frames on one interpreter, whose
/// probabilities equal a plain-arena interpreter's frame by frame; an arena one byte short of
/// the table keeps none and gives the same bytes too. The arenas start poisoned (0x7F bytes,
/// exponentials near 1), so a look-up of an entry no invoke wrote shows.
#[test]
fn persistent_exponential_tables_change_no_output() {
    use xalign_core::model::Interpreter;
    let bytes = AlignedBytes::new(&std::fs::read(weights("all").join("model.xam")).unwrap());
    let m = Model::parse(bytes.as_slice()).unwrap();
    let tables = Interpreter::table_bytes(&m);
    let plain = m.arena_bytes();
    assert!(tables >= 4 * 209_842, "{tables}");
    let mut a_plain = AlignedBytes::zeroed(plain);
    let mut a_full = AlignedBytes::zeroed(plain + tables);
    let mut a_short = AlignedBytes::zeroed(plain + tables - 1);
    for a in [&mut a_plain, &mut a_full, &mut a_short] {
        a.as_mut_slice().fill(0x7F);
    }
    let parse = || Model::parse(bytes.as_slice()).unwrap();
    // A blank frame first (grey images, no LiDAR points): its near-uniform BEV keeps the
    // attention's score rows narrow, so the table it fills is short and the next frames'
    // rows reach past it. An interpreter that claimed more entries than it wrote would then
    // read the arena's poison as exponentials.
    let mut blank = frame(3);
    for image in &mut blank.images {
        image.fill(128);
    }
    blank.lidar.clear();
    let frames = [blank, frame(3), frame(17)];
    let want: Vec<Vec<f32>> = {
        let mut fresh = Int8Runner::new(parse(), a_plain.as_mut_slice()).unwrap();
        assert_eq!(fresh.tables_kept(), 0);
        frames
            .iter()
            .map(|f| fresh.run(f, None, &[]).unwrap().probs)
            .collect()
    };
    for (arena, kept, runs) in [(&mut a_full, 1, 3), (&mut a_short, 0, 1)] {
        let mut with = Int8Runner::new(parse(), arena.as_mut_slice()).unwrap();
        assert_eq!(with.tables_kept(), kept);
        for (k, (f, want)) in frames.iter().zip(&want).enumerate().take(runs) {
            let got = with.run(f, None, &[]).unwrap().probs;
            assert!(*want == got, "frame {k}, {kept} tables");
        }
    }
}
