//! The EdgeNeXt SDTA block, exported from PyTorch (tests/golden/onnx, `edgenext_sdta_block`,
//! timm `SplitTransposeBlock` with layer scale ~1), run end to end in int8 from f32 inputs
//! against the f32 reference engine: output SQNR ≥ 33 dB (ONNX Runtime's own QDQ int8
//! quantization of an SDTA block: 32.7 dB). Calibrated on 8 generated frames, evaluated on the
//! committed frame and 3 more.

use std::path::Path;
use xalign_cli::int8::{sdta::SdtaInt8, sqnr_db};
use xalign_cli::onnx::load;
use xalign_cli::reference;
use xalign_cli::tensor::Tensor;

struct Rng(u64);
impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn tensor(&mut self, shape: &[usize]) -> Tensor {
        let n = shape.iter().product();
        let v = (0..n)
            .map(|_| {
                let (u, w) = (self.uniform(), self.uniform());
                ((-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * w).cos()) as f32
            })
            .collect();
        Tensor::f32(shape.to_vec(), v)
    }
}

#[test]
fn int8_sdta_block_reaches_33_db() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("golden/onnx/cases/edgenext_sdta_block");
    let graph = load::load_file(&dir.join("model.onnx")).unwrap();
    let name = graph.inputs[0].name.clone();
    let shape = graph.inputs[0].static_shape().unwrap();
    let mut rng = Rng(5);
    let calibration: Vec<Vec<(String, Tensor)>> = (0..8)
        .map(|_| vec![(name.clone(), rng.tensor(&shape))])
        .collect();
    let block = SdtaInt8::from_onnx(&graph, &calibration, 4).unwrap();
    let b = std::fs::read(dir.join("test_data_set_0/input_0.pb")).unwrap();
    let mut frames = vec![load::tensor_from_bytes(&b).unwrap().1];
    frames.extend((0..3).map(|_| rng.tensor(&shape)));
    let mut worst = f64::INFINITY;
    for (i, x) in frames.iter().enumerate() {
        let want = reference::run(&graph, &[(name.clone(), x.clone())])
            .unwrap()
            .remove(0);
        let got = block.run(x).unwrap();
        assert_eq!(got.shape, want.shape);
        let db = sqnr_db(want.as_f32().unwrap(), got.as_f32().unwrap());
        // The residual carries the input to the output; the branch alone (output − input) is
        // the part the int8 attention and MLP compute.
        let xv = x.as_f32().unwrap();
        let branch = |t: &Tensor| -> Vec<f32> {
            t.as_f32()
                .unwrap()
                .iter()
                .zip(xv)
                .map(|(a, b)| a - b)
                .collect()
        };
        let bdb = sqnr_db(&branch(&want), &branch(&got));
        eprintln!("frame {i}: int8 SDTA block vs f32: SQNR {db:.1} dB (residual branch alone {bdb:.1} dB)");
        worst = worst.min(db);
    }
    assert!(worst >= 33.0, "worst SQNR {worst:.1} dB");
}
