"""Export a trained X-Align-Tiny to the per-segment ONNX files and the manifest `xalign compile`
reads (the way CUDA-BEVFusion splits BEVFusion):

  python3 weights/export.py --checkpoint RUN/model.pt --calib-frame FRAME_DIR --out weights/concat

Writes OUT/camera.onnx (6 normalized images -> depth softmax, context), OUT/pillar_net.onnx
(the PFN with BN folded: Gemm 9->32 + Relu per point), OUT/bev.onnx (camera BEV + LiDAR canvas
-> class probabilities 200x200), OUT/rig.json (the calibration the geometry is built from) and
OUT/manifest.toml.
"""
import argparse
import os
import shutil

import numpy as np
import torch
import torch.nn as nn

import data as D
from model import XAlignTiny


class CameraSegment(nn.Module):
    def __init__(self, m):
        super().__init__()
        self.m = m

    def forward(self, images):
        depth, context, _ = self.m(images)
        return depth, context


class BevSegment(nn.Module):
    def __init__(self, m):
        super().__init__()
        self.m = m

    def forward(self, camera_bev, lidar_bev):
        return torch.sigmoid(self.m(camera_bev, lidar_bev))


def fold_pfn(p):
    bn = p.bn
    k = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    lin = nn.Linear(9, p.linear.out_features, bias=True)
    with torch.no_grad():
        lin.weight.copy_(p.linear.weight * k[:, None])
        lin.bias.copy_(bn.bias - bn.running_mean * k)
    return nn.Sequential(lin, nn.ReLU())


def export(module, args, path, inputs, outputs):
    torch.onnx.export(module, args, path, dynamo=True, opset_version=19, input_names=inputs,
                      output_names=outputs, external_data=False)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--calib-frame", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--name", default=None)
    ap.add_argument("--percentile", type=float, default=None,
                    help="activation-range percentile for `xalign compile` (absent: min/max)")
    args = ap.parse_args()
    ck = torch.load(args.checkpoint, map_location="cpu")
    fuser = ck.get("fuser") or ("attention" if ck["variant"] == "all" else "concat")
    model = XAlignTiny(fuser)
    model.load_state_dict(ck["state"])
    model.eval()
    os.makedirs(args.out, exist_ok=True)
    calib = D.load_calib(args.calib_frame)
    W, H = calib["image_width"], calib["image_height"]
    fH, fW = H // D.FEATURE_STRIDE, W // D.FEATURE_STRIDE
    nx, ny = D.cells(D.BEV_X), D.cells(D.BEV_Y)
    with torch.no_grad():
        export(CameraSegment(model.camera), (torch.zeros(6, 3, H, W),), os.path.join(args.out, "camera.onnx"),
               ["images"], ["depth", "context"])
        export(fold_pfn(model.pillars), (torch.zeros(64, 9),), os.path.join(args.out, "pillar_net.onnx"),
               ["features"], ["pillar_features"])
        export(BevSegment(model.bev), (torch.zeros(1, 32, nx, ny), torch.zeros(1, 32, nx, ny)),
               os.path.join(args.out, "bev.onnx"), ["camera_bev", "lidar_bev"], ["probs"])
    shutil.copy(os.path.join(args.calib_frame, "calib.json"), os.path.join(args.out, "rig.json"))
    name = args.name or f"xalign_tiny_{ck['variant']}"
    f = lambda v: ", ".join(repr(float(x)) for x in v)
    calibration = "" if args.percentile is None else f"""
[calibration]
# Activation ranges: the {args.percentile}th / {100 - args.percentile:.2f}th percentiles per calibration frame.
percentile = {args.percentile}
"""
    manifest = f"""# X-Align-Tiny ({ck['variant']}): what `xalign compile` builds one .xam from.
[model]
name = "{name}"
classes = [{", ".join('"%s"' % c for c in D.CLASSES)}]
{calibration}
[camera]
onnx = "camera.onnx"
rig = "rig.json"
image_width = {W}
image_height = {H}
mean = [{f(D.MEAN)}]
std = [{f(D.STD)}]

[view_transform]
feature_height = {fH}
feature_width = {fW}
depth = [{f(D.DEPTH)}]
x = [{f(D.BEV_X)}]
y = [{f(D.BEV_Y)}]
z = [{f(D.BEV_Z)}]

[lidar]
pillar_net = "pillar_net.onnx"
x = [{f(D.BEV_X)}]
y = [{f(D.BEV_Y)}]
z = [{f(D.PILLAR_Z)}]
intensity_max = {float(D.INTENSITY_MAX)}
max_pillars = {D.MAX_PILLARS}
max_points = {D.MAX_POINTS}
padding = "ignore"
capacity = {D.SWEEP_CAPACITY}

[bev]
onnx = "bev.onnx"
"""
    with open(os.path.join(args.out, "manifest.toml"), "w") as fh:
        fh.write(manifest)
    print("wrote", args.out)


if __name__ == "__main__":
    main()
