//! The SDTA X-FF fuser (PAPER.md, X-FF variant 2) in int8 from its PyTorch export
//! (`xalign_sdta_fuser`): camera ‖ LiDAR BEV → 3×3 stride-2 patch embedding → the SDTA block of
//! [`super::sdta`] on the patch grid → 2×2 stride-2 transposed conv back to the BEV size. The
//! patch conv writes the block's input quantization directly, and the block's int8 output feeds
//! the transposed conv, so nothing is requantized between them.

use super::sdta::SdtaInt8;
use super::{concat_bev_i8, convt_to_ohwi, int8_params, oihw_to_ohwi, range, Layer, Q};
use crate::onnx::{Error, Graph};
use crate::reference;
use crate::tensor::Tensor;
use xalign_core::kernels::conv::{self, Conv2dParams, Conv2dPlan};
use xalign_core::kernels::transpose_conv::{self, TransposeConvParams, TransposeConvPlan};
use xalign_core::{Padding, Shape4};

fn err(m: impl Into<String>) -> Error {
    Error::Model(format!("SDTA fuser: {}", m.into()))
}

fn core_err(e: xalign_core::Error) -> Error {
    err(format!("core: {e}"))
}

/// The fuser, quantized.
#[derive(Debug, Clone)]
pub struct SdtaFuserInt8 {
    sdta: SdtaInt8,
    q_bev: Q,
    c_cam: usize,
    c_lidar: usize,
    h: usize,
    w: usize,
    patch: Layer,
    up: Layer,
}

impl SdtaFuserInt8 {
    /// Quantizes the export, calibrating on `calibration` frames (camera, LiDAR).
    pub fn from_onnx(
        graph: &Graph,
        calibration: &[Vec<(String, Tensor)>],
        heads: usize,
    ) -> Result<Self, Error> {
        let sdta = SdtaInt8::from_onnx(graph, calibration, heads)?;
        let split = graph
            .nodes
            .iter()
            .find(|n| n.op == "Split")
            .ok_or_else(|| err("no SDTA block"))?;
        let entry = &split.inputs[0];
        let exit = graph
            .nodes
            .iter()
            .find(|n| n.op == "Add" && &n.inputs[0] == entry)
            .ok_or_else(|| err("no SDTA residual"))?;
        let patch_n = graph
            .nodes
            .iter()
            .find(|n| n.op == "Conv" && n.outputs[0] == *entry)
            .ok_or_else(|| err("no patch embedding conv before the block"))?;
        let up_n = graph
            .nodes
            .iter()
            .find(|n| n.op == "ConvTranspose" && n.inputs[0] == exit.outputs[0])
            .ok_or_else(|| err("no transposed conv after the block"))?;
        let shape = |i: usize| {
            graph
                .inputs
                .get(i)
                .and_then(|v| v.static_shape())
                .ok_or_else(|| err("two static inputs"))
        };
        let (s0, s1) = (shape(0)?, shape(1)?);
        let q_bev = {
            let ts: Vec<&Tensor> = calibration
                .iter()
                .flat_map(|f| [&f[0].1, &f[1].1])
                .collect();
            let (lo, hi) = range(&ts);
            int8_params(lo, hi)
        };
        let w_of = |name: &str| -> Result<&Tensor, Error> {
            graph
                .initializers
                .get(name)
                .ok_or_else(|| err(format!("'{name}' is not a constant")))
        };
        let f32s = |t: &Tensor| -> Result<Vec<f32>, Error> {
            t.as_f32()
                .map(|v| v.to_vec())
                .ok_or_else(|| err("f32 weights"))
        };
        let cw = w_of(&patch_n.inputs[1])?;
        let [co, ci, kh, kw] = super::dims(cw, "the patch conv weight")?;
        if (kh, kw) != (3, 3) || ci != s0[1] + s1[1] || co != sdta.shape().2 {
            return Err(err(
                "patch embedding must be a 3×3 conv from camera ‖ LiDAR to the block width",
            ));
        }
        let patch = Layer::new(
            &oihw_to_ohwi(&f32s(cw)?, co, ci, kh, kw),
            &f32s(w_of(super::nth(patch_n, 2)?)?)?,
            co,
            q_bev.0,
            sdta.input_quant(),
        )?;
        let uw = w_of(&up_n.inputs[1])?;
        let [ui, uo, ukh, ukw] = super::dims(uw, "the transposed conv weight")?;
        let q_up = {
            let outs: Vec<Tensor> = calibration
                .iter()
                .map(|f| reference::run(graph, f).map(|mut o| o.remove(0)))
                .collect::<Result<_, _>>()?;
            let (lo, hi) = range(&outs.iter().collect::<Vec<_>>());
            int8_params(lo, hi)
        };
        let up = Layer::new(
            &convt_to_ohwi(&f32s(uw)?, ui, uo, ukh, ukw),
            &f32s(w_of(super::nth(up_n, 2)?)?)?,
            uo,
            sdta.output_quant().0,
            q_up,
        )?;
        Ok(SdtaFuserInt8 {
            sdta,
            q_bev,
            c_cam: s0[1],
            c_lidar: s1[1],
            h: s0[2],
            w: s0[3],
            patch,
            up,
        })
    }

    /// Runs the fuser in int8 on f32 camera and LiDAR BEV (NCHW); the dequantized NCHW output.
    pub fn run(&self, cam: &Tensor, lidar: &Tensor) -> Result<Tensor, Error> {
        let (h, w) = (self.h, self.w);
        let cat = concat_bev_i8(cam, lidar, (self.c_cam, self.c_lidar, h, w), self.q_bev)?;
        let cin = self.c_cam + self.c_lidar;
        let (_, _, e) = self.sdta.shape();
        let pp = Conv2dPlan::new(
            Conv2dParams {
                stride_h: 2,
                stride_w: 2,
                padding: Padding {
                    top: 1,
                    bottom: 1,
                    left: 1,
                    right: 1,
                },
                ..Conv2dParams::default()
            },
            Shape4::new(1, h, w, cin),
            self.q_bev.1,
            Shape4::new(e, 3, 3, cin),
            &self.patch.weights,
            Some(&self.patch.bias),
            self.patch.requant(),
        )
        .map_err(core_err)?;
        let mut x = vec![0i8; pp.output.h * pp.output.w * e];
        let mut scratch = vec![0u8; pp.scratch_bytes];
        conv::eval(&pp, &cat, &mut x, &mut scratch).map_err(core_err)?;
        let (y8, _) = self.sdta.forward_i8(&x)?;
        let uo = self.up.bias.len();
        let up = TransposeConvPlan::new(
            TransposeConvParams {
                stride_h: 2,
                stride_w: 2,
                ..TransposeConvParams::default()
            },
            Shape4::new(1, pp.output.h, pp.output.w, e),
            self.sdta.output_quant().1,
            Shape4::new(uo, 2, 2, e),
            &self.up.weights,
            Some(&self.up.bias),
            self.up.requant(),
        )
        .map_err(core_err)?;
        let os = up.output;
        let mut out = vec![0i8; os.h * os.w * os.c];
        let mut scratch = vec![0u8; up.scratch_bytes];
        transpose_conv::eval(&up, &y8, &mut out, &mut scratch).map_err(core_err)?;
        let (s, zp) = self.up.out;
        let mut y = vec![0f32; out.len()];
        for p in 0..os.h * os.w {
            for ch in 0..os.c {
                y[ch * os.h * os.w + p] = s * (out[p * os.c + ch] as i32 - zp) as f32;
            }
        }
        Ok(Tensor::f32(vec![1, os.c, os.h, os.w], y))
    }
}
