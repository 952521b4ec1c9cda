//! The pose-driven X-FF fuser (PAPER.md, X-FF variant 3) in int8, composed from core kernels:
//!
//! ```text
//! pose [1, 16] ─FC─ReLU─FC─► [h0·w0·Cp] (rows permuted so the FC writes NHWC) ─bilinear resize─►
//! [H, W, Cp] ─┐
//! camera BEV [H, W, Cc] ─┬─ concat ─► feat [H, W, Cc+Cl] ─┬─ concat ─► [H, W, Cc+Cl+Cp]
//! LiDAR BEV  [H, W, Cl] ─┘                                │      ├─ conv 3×3 ─► 2·9 offsets, i16
//!                                                         │      └─ conv 3×3 ─► 9 mask logits ─ sigmoid table ─► u8
//!                                                         └──────────── DCNv2 3×3 (offsets, mask) ─► fused BEV
//! ```
//!
//! The pose input is the flattened 4×4 matrix of the frame's pose (`pose.flatten(1)` in the
//! export; the reference export uses the LiDAR→ego transform, row-major, all 16 entries).
//!
//! Built from the f32 ONNX export (`tests/golden/onnx/generate.py`, `PoseDcnFuser`): weights
//! per output channel symmetric int8; activations per-tensor asymmetric int8 from min/max over
//! calibration frames run on the f32 reference engine; offsets symmetric i16 over their
//! calibrated maximum; mask logits int8 into a sigmoid table with output scale 1/256.

use super::{int8_params, oihw_to_ohwi, quantize_i8, range, Layer};
use crate::onnx::{Attr, Error, Graph, Node};
use crate::reference;
use crate::tensor::Tensor;
use std::collections::HashMap;
use xalign_core::kernels::concat::{self, Axis, ConcatPlan};
use xalign_core::kernels::conv::{self, Conv2dParams, Conv2dPlan};
use xalign_core::kernels::deform::{self, DeformParams, DeformPlan};
use xalign_core::kernels::fully_connected::{self, MatMulPlan};
use xalign_core::kernels::lut::{self, LutFunction, LutPlan};
use xalign_core::kernels::resize::{self, ResizeMethod, ResizePlan};
use xalign_core::tensor::{per_channel_multipliers, QuantParams};
use xalign_core::{Activation, Padding, Shape4};

fn err(m: impl Into<String>) -> Error {
    Error::Model(format!("pose-DCN block: {}", m.into()))
}

fn core_err(e: xalign_core::Error) -> Error {
    err(format!("core: {e}"))
}

/// The whole block, quantized.
#[derive(Debug, Clone)]
pub struct PoseDcnInt8 {
    h: usize,
    w: usize,
    cam_c: usize,
    lidar_c: usize,
    pose_len: usize,
    emb: (usize, usize, usize),
    q_pose: (f32, i32),
    fc1: Layer,
    fc2: Layer,
    q_feat: (f32, i32),
    q_cat: (f32, i32),
    offset_conv: Layer,
    offset_scale: f32,
    mask_conv: Layer,
    sigmoid: LutPlan,
    dcn: Layer,
    dcn_params: DeformParams,
    dcn_out_c: usize,
    taps: usize,
}

fn find<'g>(g: &'g Graph, op: &str) -> Vec<&'g Node> {
    g.nodes.iter().filter(|n| n.op == op).collect()
}

fn init<'g>(g: &'g Graph, name: &str) -> Result<&'g [f32], Error> {
    g.initializers
        .get(name)
        .and_then(|t| t.as_f32())
        .ok_or_else(|| err(format!("'{name}' is not an f32 initializer")))
}

fn ints(n: &Node, name: &str, default: Vec<i64>) -> Vec<i64> {
    match n.attr(name) {
        Some(Attr::Ints(v)) => v.clone(),
        _ => default,
    }
}

impl PoseDcnInt8 {
    /// Quantizes the exported block, calibrating every activation on `calibration` frames
    /// (camera, LiDAR, pose tensors named as the graph inputs).
    pub fn from_onnx(graph: &Graph, calibration: &[Vec<(String, Tensor)>]) -> Result<Self, Error> {
        // Calibrate first: running every frame through the reference engine also validates
        // every node (input counts, shapes) before anything below indexes into them.
        if calibration.is_empty() {
            return Err(err("at least one calibration frame is needed"));
        }
        let runs: Vec<HashMap<String, Tensor>> = calibration
            .iter()
            .map(|inputs| reference::run_all(graph, inputs))
            .collect::<Result<_, _>>()?;
        let gemms = find(graph, "Gemm");
        let (convs, dcns) = (find(graph, "Conv"), find(graph, "DeformConv"));
        let (resizes, reshapes) = (find(graph, "Resize"), find(graph, "Reshape"));
        if gemms.len() != 2 || convs.len() != 1 || dcns.len() != 1 || resizes.len() != 1 {
            return Err(err("expected 2 Gemm, 1 Conv, 1 DeformConv, 1 Resize"));
        }
        let (g1, g2, oc, dcn, rs) = (gemms[0], gemms[1], convs[0], dcns[0], resizes[0]);
        let shape_of = |i: usize| {
            graph
                .inputs
                .get(i)
                .and_then(|v| v.static_shape())
                .ok_or_else(|| err("inputs need static shapes"))
        };
        let (cam, lidar, pose) = (shape_of(0)?, shape_of(1)?, shape_of(2)?);
        let (cam_c, h, w) = (cam[1], cam[2], cam[3]);
        let lidar_c = lidar[1];
        let pose_len = pose.iter().product::<usize>();
        let target = graph
            .initializers
            .get(&reshapes.first().ok_or_else(|| err("no Reshape"))?.inputs[1])
            .map(|t| t.data.to_i64())
            .ok_or_else(|| err("Reshape target is not a constant"))?;
        if target.len() != 4 {
            return Err(err("pose embedding must reshape to [1, Cp, h0, w0]"));
        }
        let emb = (target[1] as usize, target[2] as usize, target[3] as usize);

        // Calibration: every intermediate over every frame.
        let value = |name: &str| -> Result<Vec<&Tensor>, Error> {
            runs.iter()
                .map(|r| r.get(name).ok_or_else(|| err(format!("no value '{name}'"))))
                .collect()
        };
        let input_q = |i: usize| -> (f32, i32) {
            // (pose only: the BEV inputs share the features' quantization below)
            let ts: Vec<&Tensor> = calibration.iter().map(|f| &f[i].1).collect();
            let (lo, hi) = range(&ts);
            int8_params(lo, hi)
        };
        let q_pose = input_q(2);
        let relu_out = graph
            .nodes
            .iter()
            .find(|n| n.op == "Relu" && n.inputs[0] == g1.outputs[0])
            .map(|n| n.outputs[0].clone())
            .ok_or_else(|| err("no ReLU after the first Gemm"))?;
        let q_of = |name: &str| -> Result<(f32, i32), Error> {
            let (lo, hi) = range(&value(name)?);
            Ok(int8_params(lo, hi))
        };
        let q_fc1 = q_of(&relu_out)?;
        let q_fc2 = q_of(&g2.outputs[0])?;
        // Camera, LiDAR, their concat and the offset conv's input share one quantization (the
        // union of their ranges), so both concats copy bytes instead of requantizing — each
        // requantization would add a second rounding to the features the offsets come from.
        let shared = {
            let mut ts: Vec<&Tensor> = calibration
                .iter()
                .flat_map(|f| [&f[0].1, &f[1].1])
                .collect();
            ts.extend(value(&dcn.inputs[0])?);
            ts.extend(value(&oc.inputs[0])?);
            let (lo, hi) = range(&ts);
            int8_params(lo, hi)
        };
        let (q_feat, q_cat) = (shared, shared);
        let q_out = q_of(&dcn.outputs[0])?;
        // Offsets (channels 0..2·taps of the conv output) and mask logits (the rest).
        let taps = {
            let k = ints(dcn, "kernel_shape", vec![]);
            let [_, _, kh, kw] =
                super::dims(super::constant(graph, &dcn.inputs[1])?, "the DCN weight")?;
            if k.len() == 2 && k.iter().all(|&v| v > 0) {
                (k[0] * k[1]) as usize
            } else {
                kh * kw
            }
        };
        let conv_out = value(&oc.outputs[0])?;
        let (mut off_max, mut m_lo, mut m_hi) = (0f32, f32::INFINITY, f32::NEG_INFINITY);
        for t in &conv_out {
            let (c, plane) = (t.shape[1], t.shape[2] * t.shape[3]);
            let v = t.as_f32().unwrap_or(&[]);
            for ch in 0..c {
                for &e in &v[ch * plane..(ch + 1) * plane] {
                    if ch < 2 * taps {
                        off_max = off_max.max(e.abs());
                    } else {
                        m_lo = m_lo.min(e);
                        m_hi = m_hi.max(e);
                    }
                }
            }
        }
        let offset_scale = super::symmetric_scale(off_max, 32767.0);
        let q_mask = int8_params(m_lo, m_hi);

        // FC layers (torch Linear exports Gemm with transB = 1: weights are [units, depth]).
        let gemm_w = |n: &Node| -> Result<(Vec<f32>, Vec<f32>, usize), Error> {
            let wt = super::constant(graph, &n.inputs[1])?;
            let trans_b = n.int("transB", 0)? != 0;
            let [r0, r1] = super::dims(wt, "an FC weight")?;
            let (units, depth) = if trans_b { (r0, r1) } else { (r1, r0) };
            let v = init(graph, &n.inputs[1])?;
            let w = if trans_b {
                v.to_vec()
            } else {
                (0..units * depth)
                    .map(|i| v[(i % depth) * units + i / depth])
                    .collect()
            };
            let b = match n.inputs.get(2) {
                Some(b) if !b.is_empty() => init(graph, b)?.to_vec(),
                _ => vec![0.0; units],
            };
            Ok((w, b, units))
        };
        let relu = Activation::Relu
            .int8_range(q_fc1.0, q_fc1.1)
            .map_err(core_err)?;
        let (w1, b1, u1) = gemm_w(g1)?;
        let fc1 = Layer::with(&w1, &b1, u1, q_pose.0, q_fc1, relu, per_channel_multipliers)?;
        let (w2, b2, u2) = gemm_w(g2)?;
        // Permute FC2's rows so it writes the embedding NHWC: row (y·w0 + x)·Cp + c takes the
        // ONNX row c·h0·w0 + y·w0 + x.
        let (cp, h0, w0) = emb;
        if u2 != cp * h0 * w0 {
            return Err(err("second FC width differs from the embedding size"));
        }
        let depth2 = w2.len() / u2;
        let mut w2p = vec![0.0; w2.len()];
        let mut b2p = vec![0.0; u2];
        for c in 0..cp {
            for p in 0..h0 * w0 {
                let (src, dst) = (c * h0 * w0 + p, p * cp + c);
                w2p[dst * depth2..(dst + 1) * depth2]
                    .copy_from_slice(&w2[src * depth2..(src + 1) * depth2]);
                b2p[dst] = b2[src];
            }
        }
        let fc2 = Layer::with(
            &w2p,
            &b2p,
            u2,
            q_fc1.0,
            q_fc2,
            (-128, 127),
            per_channel_multipliers,
        )?;
        if rs.string("mode", "nearest")? != "linear" {
            return Err(err("the pose embedding resize must be bilinear"));
        }

        // Offset/mask conv, split by output channel (exact: rows are independent).
        let [co, ci, kh, kw] = super::dims(
            super::constant(graph, &oc.inputs[1])?,
            "the offset conv weight",
        )?;
        if co != 3 * taps {
            return Err(err(
                "offset conv must predict 2·taps offsets and taps mask logits",
            ));
        }
        let cwv = oihw_to_ohwi(init(graph, &oc.inputs[1])?, co, ci, kh, kw);
        let cb = init(graph, super::nth(oc, 2)?)?;
        let per = ci * kh * kw;
        let no = 2 * taps;
        let offset_conv = Layer::with(
            &cwv[..no * per],
            &cb[..no],
            no,
            q_cat.0,
            (offset_scale, 0),
            (-32768, 32767),
            per_channel_multipliers,
        )?;
        let mask_conv = Layer::with(
            &cwv[no * per..],
            &cb[no..],
            taps,
            q_cat.0,
            q_mask,
            (-128, 127),
            per_channel_multipliers,
        )?;
        let sigmoid = LutPlan::new(
            LutFunction::Sigmoid,
            QuantParams::new(q_mask.0, q_mask.1).map_err(core_err)?,
            QuantParams::new(1.0 / 256.0, -128).map_err(core_err)?,
        )
        .map_err(core_err)?;

        // DCN.
        let [dm, dci, dkh, dkw] =
            super::dims(super::constant(graph, &dcn.inputs[1])?, "the DCN weight")?;
        let dwv = oihw_to_ohwi(init(graph, &dcn.inputs[1])?, dm, dci, dkh, dkw);
        let db = match dcn.inputs.get(3) {
            Some(b) if !b.is_empty() => init(graph, b)?.to_vec(),
            _ => vec![0.0; dm],
        };
        let dcn_layer = Layer::with(
            &dwv,
            &db,
            dm,
            q_feat.0,
            q_out,
            (-128, 127),
            deform::requant_multipliers,
        )?;
        let pads = ints(dcn, "pads", vec![0, 0, 0, 0]);
        let strides = ints(dcn, "strides", vec![1, 1]);
        let dil = ints(dcn, "dilations", vec![1, 1]);
        let dcn_params = DeformParams {
            stride_h: strides[0] as usize,
            stride_w: strides[1] as usize,
            dilation_h: dil[0] as usize,
            dilation_w: dil[1] as usize,
            padding: Padding {
                top: pads[0] as usize,
                left: pads[1] as usize,
                bottom: pads[2] as usize,
                right: pads[3] as usize,
            },
            groups: dcn.int("group", 1)? as usize,
            offset_groups: dcn.int("offset_group", 1)? as usize,
        };
        Ok(PoseDcnInt8 {
            h,
            w,
            cam_c,
            lidar_c,
            pose_len,
            emb,
            q_pose,
            fc1,
            fc2,
            q_feat,
            q_cat,
            offset_conv,
            offset_scale,
            mask_conv,
            sigmoid,
            dcn: dcn_layer,
            dcn_params,
            dcn_out_c: dm,
            taps,
        })
    }

    /// Runs the block in int8 on f32 inputs (quantized here), returning the dequantized output
    /// NCHW `[1, M, Ho, Wo]` as the ONNX graph's.
    pub fn run(&self, cam: &Tensor, lidar: &Tensor, pose: &Tensor) -> Result<Tensor, Error> {
        Ok(self
            .run_stages(cam, lidar, pose)?
            .pop()
            .expect("output stage")
            .1)
    }

    /// [`PoseDcnInt8::run`] with every stage dequantized to NCHW f32, in order: `embedding`,
    /// `feat`, `offsets`, `mask`, `output` — for per-layer error reports.
    pub fn run_stages(
        &self,
        cam: &Tensor,
        lidar: &Tensor,
        pose: &Tensor,
    ) -> Result<Vec<(&'static str, Tensor)>, Error> {
        let (h, w) = (self.h, self.w);
        fn f(t: &Tensor) -> Result<&[f32], Error> {
            t.as_f32().ok_or_else(|| err("inputs must be f32"))
        }
        // Camera ‖ LiDAR share the features' quantization, so the concat is a byte copy.
        let feat = super::concat_bev_i8(cam, lidar, (self.cam_c, self.lidar_c, h, w), self.q_feat)?;
        let pose8 = quantize_i8(f(pose)?, self.q_pose.0, self.q_pose.1);
        if pose8.len() != self.pose_len {
            return Err(err("pose size"));
        }
        let c = |r: xalign_core::Result<()>| r.map_err(core_err);

        // Pose MLP.
        let u1 = self.fc1.bias.len();
        let p1 = MatMulPlan::fully_connected(
            1,
            self.pose_len,
            u1,
            self.q_pose.1,
            &self.fc1.weights,
            0,
            Some(&self.fc1.bias),
            self.fc1.requant(),
        )
        .map_err(core_err)?;
        let mut scratch = vec![0u8; 1 << 20];
        let mut e1 = vec![0i8; u1];
        c(fully_connected::eval(&p1, &pose8, &mut e1, &mut scratch))?;
        let u2 = self.fc2.bias.len();
        let p2 = MatMulPlan::fully_connected(
            1,
            u1,
            u2,
            self.fc1.out.1,
            &self.fc2.weights,
            0,
            Some(&self.fc2.bias),
            self.fc2.requant(),
        )
        .map_err(core_err)?;
        let mut e2 = vec![0i8; u2];
        c(fully_connected::eval(&p2, &e1, &mut e2, &mut scratch))?;
        // Bilinear resize of the embedding to the BEV size (half-pixel centres).
        let (cp, h0, w0) = self.emb;
        let rp = ResizePlan::new(
            Shape4::new(1, h0, w0, cp),
            h,
            w,
            ResizeMethod::Bilinear,
            false,
            true,
        )
        .map_err(core_err)?;
        let mut emb = vec![0i8; h * w * cp];
        c(resize::eval(&rp, &e2, &mut emb))?;

        // Concats.
        let qp = |q: (f32, i32)| QuantParams::new(q.0, q.1).map_err(core_err);
        let fc = self.cam_c + self.lidar_c;
        let cat2 = ConcatPlan::new(
            Axis::C,
            &[
                (Shape4::new(1, h, w, fc), qp(self.q_feat)?),
                (Shape4::new(1, h, w, cp), qp(self.fc2.out)?),
            ],
            qp(self.q_cat)?,
        )
        .map_err(core_err)?;
        let mut cat = vec![0i8; h * w * (fc + cp)];
        c(concat::eval(&cat2, &[&feat, &emb], &mut cat))?;

        // Offsets (i16) and mask (int8 → sigmoid table → u8).
        let pad1 = Conv2dParams {
            padding: Padding {
                top: 1,
                bottom: 1,
                left: 1,
                right: 1,
            },
            ..Conv2dParams::default()
        };
        let cin = fc + cp;
        let no = 2 * self.taps;
        let op = Conv2dPlan::new_i16(
            pad1,
            Shape4::new(1, h, w, cin),
            self.q_cat.1,
            Shape4::new(no, 3, 3, cin),
            &self.offset_conv.weights,
            Some(&self.offset_conv.bias),
            self.offset_conv.requant(),
        )
        .map_err(core_err)?;
        let mut offsets = vec![0i16; h * w * no];
        scratch.resize(op.scratch_bytes.max(scratch.len()), 0);
        c(conv::eval_i16(&op, &cat, &mut offsets, &mut scratch))?;
        let mp = Conv2dPlan::new(
            pad1,
            Shape4::new(1, h, w, cin),
            self.q_cat.1,
            Shape4::new(self.taps, 3, 3, cin),
            &self.mask_conv.weights,
            Some(&self.mask_conv.bias),
            self.mask_conv.requant(),
        )
        .map_err(core_err)?;
        let mut logits = vec![0i8; h * w * self.taps];
        scratch.resize(mp.scratch_bytes.max(scratch.len()), 0);
        c(conv::eval(&mp, &cat, &mut logits, &mut scratch))?;
        let mut mask = vec![0u8; logits.len()];
        c(lut::eval_u8(&self.sigmoid, &logits, &mut mask))?;

        // The modulated deformable conv.
        let m = self.dcn_out_c;
        let dp = DeformPlan::new(
            self.dcn_params,
            Shape4::new(1, h, w, fc),
            self.q_feat.1,
            Shape4::new(m, 3, 3, fc / self.dcn_params.groups),
            &self.dcn.weights,
            Some(&self.dcn.bias),
            self.offset_scale,
            true,
            self.dcn.requant(),
        )
        .map_err(core_err)?;
        let os = dp.output;
        let mut out = vec![0i8; os.h * os.w * m];
        scratch.resize(dp.scratch_bytes.max(scratch.len()), 0);
        c(deform::eval(
            &dp,
            &feat,
            &offsets,
            Some(&mask),
            &mut out,
            &mut scratch,
        ))?;
        let deq = |v: &[f32], c: usize, hh: usize, ww: usize| {
            let mut y = vec![0f32; v.len()];
            for yy in 0..hh {
                for xx in 0..ww {
                    for ch in 0..c {
                        y[(ch * hh + yy) * ww + xx] = v[(yy * ww + xx) * c + ch];
                    }
                }
            }
            Tensor::f32(vec![1, c, hh, ww], y)
        };
        let d8 = |v: &[i8], q: (f32, i32)| -> Vec<f32> {
            v.iter().map(|&x| q.0 * (x as i32 - q.1) as f32).collect()
        };
        let offsets_f: Vec<f32> = offsets
            .iter()
            .map(|&o| self.offset_scale * o as f32)
            .collect();
        let mask_f: Vec<f32> = mask.iter().map(|&m| m as f32 / 256.0).collect();
        Ok(vec![
            ("embedding", deq(&d8(&emb, self.fc2.out), cp, h, w)),
            ("feat", deq(&d8(&feat, self.q_feat), fc, h, w)),
            ("offsets", deq(&offsets_f, no, h, w)),
            ("mask", deq(&mask_f, self.taps, h, w)),
            ("output", deq(&d8(&out, self.dcn.out), m, os.h, os.w)),
        ])
    }
}
