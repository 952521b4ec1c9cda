"""PyTorch exports of X-Align blocks as ONNX backend-test cases (model.onnx + test_data_set_0/).

Each block is exported with the dynamo exporter (torch.onnx.export(..., dynamo=True), opset 19) and
the expected outputs are PyTorch's own f32 outputs. `xalign onnx-test tests/golden/onnx/cases` runs
them; tests/tests/onnx_golden.rs holds every case to max |ours - torch| / max |torch| <= 1e-5.

Usage: python tests/golden/onnx/generate.py  (versions in requirements.txt; CPU only; ~1 min)."""
import copy
import os
import shutil
import sys

import numpy as np
import onnx
import onnxruntime as ort
import timm.models.edgenext as edgenext
import torch
import torch.nn as nn
import torch.nn.functional as F
import torchvision.ops
from onnx import numpy_helper

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "cases")
OUT_DEFORM = os.path.join(os.path.dirname(os.path.abspath(__file__)), "deform")
OPSET = 19


class AttentionFuser(nn.Module):
    """X-FA self-attention fuser: concat camera + LiDAR BEV, 3x3 stride-2 patch conv, 8-head
    self-attention over the patch tokens, ConvTranspose back to the BEV size."""

    def __init__(self, c=32, heads=8):
        super().__init__()
        self.patch = nn.Conv2d(2 * c, c, 3, stride=2, padding=1)
        self.attn = nn.MultiheadAttention(c, heads, batch_first=True)
        self.norm = nn.LayerNorm(c)
        self.up = nn.ConvTranspose2d(c, c, 2, stride=2)

    def forward(self, cam, lidar):
        x = self.patch(torch.cat([cam, lidar], 1))
        b, c, h, w = x.shape
        t = x.flatten(2).transpose(1, 2)
        a, _ = self.attn(t, t, t, need_weights=False)
        t = self.norm(t + a)
        return self.up(t.transpose(1, 2).reshape(b, c, h, w))


class PoseDcnFuser(nn.Module):
    """X-FF pose-driven DCN fuser: pose MLP -> embedding interpolated to the BEV size, concat with
    camera and LiDAR BEV, a conv predicts 18 offsets + 9 mask logits, modulated deformable conv."""

    def __init__(self, c=16, cp=8, h0=4, w0=4):
        super().__init__()
        self.cp, self.h0, self.w0 = cp, h0, w0
        self.mlp = nn.Sequential(nn.Linear(16, 32), nn.ReLU(), nn.Linear(32, cp * h0 * w0))
        self.offset = nn.Conv2d(2 * c + cp, 27, 3, padding=1)
        with torch.no_grad():
            self.offset.weight.mul_(4.0)  # offsets of a few pixels, not ~0
        self.weight = nn.Parameter(torch.randn(c, 2 * c, 3, 3) * 0.1)
        self.bias = nn.Parameter(torch.randn(c) * 0.1)

    def forward(self, cam, lidar, pose):
        b, _, h, w = cam.shape
        e = self.mlp(pose.flatten(1)).reshape(b, self.cp, self.h0, self.w0)
        e = F.interpolate(e, size=(h, w), mode="bilinear", align_corners=False)
        feat = torch.cat([cam, lidar], 1)
        om = self.offset(torch.cat([feat, e], 1))
        offset, mask = om[:, :18], torch.sigmoid(om[:, 18:])
        return torchvision.ops.deform_conv2d(feat, offset, self.weight, self.bias, padding=1, mask=mask)


class SegmentationHead(nn.Module):
    """BEVFusion BEVSegmentationHead: BEVGridTransform (grid_sample from the input BEV scope to the
    output scope) then Conv-BN-ReLU x2 and a 1x1 classifier (BN in eval mode)."""

    def __init__(self, c=16, classes=6, in_scope=((-51.2, 51.2, 0.8), (-51.2, 51.2, 0.8)),
                 out_scope=((-50, 50, 2.0), (-50, 50, 2.0))):
        super().__init__()
        self.in_scope, self.out_scope = in_scope, out_scope
        self.classifier = nn.Sequential(
            nn.Conv2d(c, c, 3, padding=1, bias=False), nn.BatchNorm2d(c), nn.ReLU(True),
            nn.Conv2d(c, c, 3, padding=1, bias=False), nn.BatchNorm2d(c), nn.ReLU(True),
            nn.Conv2d(c, classes, 1))
        for m in self.modules():
            if isinstance(m, nn.BatchNorm2d):
                nn.init.uniform_(m.weight, 0.5, 1.5)
                nn.init.uniform_(m.bias, -0.2, 0.2)
                m.running_mean.uniform_(-0.2, 0.2)
                m.running_var.uniform_(0.5, 1.5)

    def grid(self):
        coords = []
        for (imin, imax, _), (omin, omax, ostep) in zip(self.in_scope, self.out_scope):
            v = torch.arange(omin + ostep / 2, omax, ostep)
            coords.append((v - imin) / (imax - imin) * 2 - 1)
        u, v = torch.meshgrid(coords, indexing="ij")
        return torch.stack([v, u], dim=-1).unsqueeze(0)

    def forward(self, x):
        g = self.grid().to(x.dtype).expand(x.shape[0], -1, -1, -1)
        x = F.grid_sample(x, g, mode="bilinear", align_corners=False)
        return self.classifier(x)


def sdta_block(dim=32):
    block = edgenext.SplitTransposeBlock(dim, num_scales=2, num_heads=4, expand_ratio=4)
    with torch.no_grad():  # layer scale of order 1 so the block is not an identity
        block.gamma_xca.uniform_(0.5, 1.5)
        block.gamma.uniform_(0.5, 1.5)
    return block


def run(model, inputs):
    with torch.no_grad():
        out = model(*inputs)
    return (out,) if isinstance(out, torch.Tensor) else tuple(out)


class SdtaFuser(nn.Module):
    """X-FF variant 2: concat camera + LiDAR BEV, 3×3 stride-2 patch embedding, an EdgeNeXt SDTA
    block over the patch grid, ConvTranspose back to the BEV size."""

    def __init__(self, c=16, embed=32):
        super().__init__()
        self.patch = nn.Conv2d(2 * c, embed, 3, stride=2, padding=1)
        self.sdta = sdta_block(embed)
        self.up = nn.ConvTranspose2d(embed, embed, 2, stride=2)

    def forward(self, cam, lidar):
        return self.up(self.sdta(self.patch(torch.cat([cam, lidar], 1))))


def export(name, model, inputs, input_names, dynamic_shapes=None):
    """Exports the f32 model; the expected outputs are the same model run in float64 (weights and
    inputs are exactly their f32 values), rounded to f32 once: the function the file specifies,
    without PyTorch's own f32 rounding. The f32 PyTorch outputs' distance to it is printed."""
    model.eval()
    out32 = run(model, inputs)
    model64 = copy.deepcopy(model).double()
    outputs = tuple(o.float() for o in run(model64, [t.double() for t in inputs]))
    spread = max(float((a - b).abs().max() / b.abs().max()) for a, b in zip(out32, outputs))
    d = os.path.join(OUT, name)
    shutil.rmtree(d, ignore_errors=True)
    os.makedirs(os.path.join(d, "test_data_set_0"))
    path = os.path.join(d, "model.onnx")
    torch.onnx.export(model, tuple(inputs), path, dynamo=True, opset_version=OPSET,
                      input_names=input_names, external_data=False, dynamic_shapes=dynamic_shapes)
    m = onnx.load(path)
    onnx.checker.check_model(m)
    for k, (t, decl) in enumerate(zip(inputs, m.graph.input)):
        p = os.path.join(d, "test_data_set_0", f"input_{k}.pb")
        open(p, "wb").write(numpy_helper.from_array(t.numpy(), decl.name).SerializeToString())
    for k, (t, decl) in enumerate(zip(outputs, m.graph.output)):
        p = os.path.join(d, "test_data_set_0", f"output_{k}.pb")
        open(p, "wb").write(numpy_helper.from_array(t.numpy(), decl.name).SerializeToString())
    ops = sorted({n.op_type for n in m.graph.node})
    # ONNX Runtime on the same file, as a second opinion on the semantics.
    sess = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    got = sess.run(None, {d.name: t.numpy() for d, t in zip(m.graph.input, inputs)})
    ort_spread = max(float(np.abs(a - b.numpy()).max() / np.abs(b.numpy()).max())
                     for a, b in zip(got, outputs))
    print(f"{name}: {len(m.graph.node)} nodes, ops {ops}; max abs err / max abs against the f64 "
          f"truth: PyTorch f32 {spread:.2e}, ONNX Runtime {ort_spread:.2e}")


def deform_case(name, n, c, h, w, m, k, stride, pad, dil, groups, og, masked, offset_px, seed):
    """One DeformConv node against torchvision.ops.deform_conv2d run in float64."""
    g = torch.Generator().manual_seed(seed)
    kh, kw = k
    oh = (h + 2 * pad[0] - dil[0] * (kh - 1) - 1) // stride[0] + 1
    ow = (w + 2 * pad[1] - dil[1] * (kw - 1) - 1) // stride[1] + 1
    x = torch.randn(n, c, h, w, generator=g)
    wt = torch.randn(m, c // groups, kh, kw, generator=g) * 0.2
    b = torch.randn(m, generator=g) * 0.1
    # Fractional offsets, scaled so some samples leave the image on every side.
    off = torch.randn(n, 2 * og * kh * kw, oh, ow, generator=g) * offset_px
    mask = torch.rand(n, og * kh * kw, oh, ow, generator=g) if masked else None
    y = torchvision.ops.deform_conv2d(x.double(), off.double(), wt.double(), b.double(), stride=stride,
                                      padding=pad, dilation=dil,
                                      mask=None if mask is None else mask.double()).float()
    from onnx import helper, TensorProto as TP
    ins = ["X", "W", "offset", "B"] + (["mask"] if masked else [])
    node = helper.make_node("DeformConv", ins, ["Y"], dilations=list(dil), group=groups,
                            offset_group=og, kernel_shape=[kh, kw], pads=[pad[0], pad[1], pad[0], pad[1]],
                            strides=list(stride))
    arrays = [x, wt, off, b] + ([mask] if masked else [])
    graph = helper.make_graph([node], name, [helper.make_tensor_value_info(nm, TP.FLOAT, list(a.shape))
                                             for nm, a in zip(ins, arrays)],
                              [helper.make_tensor_value_info("Y", TP.FLOAT, list(y.shape))])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 19)])
    onnx.checker.check_model(model)
    d = os.path.join(OUT_DEFORM, name)
    shutil.rmtree(d, ignore_errors=True)
    os.makedirs(os.path.join(d, "test_data_set_0"))
    onnx.save(model, os.path.join(d, "model.onnx"))
    for k_, (nm, a) in enumerate(zip(ins, arrays)):
        open(os.path.join(d, "test_data_set_0", f"input_{k_}.pb"), "wb").write(
            numpy_helper.from_array(a.numpy(), nm).SerializeToString())
    open(os.path.join(d, "test_data_set_0", "output_0.pb"), "wb").write(
        numpy_helper.from_array(y.numpy(), "Y").SerializeToString())
    print(f"{name}: X {list(x.shape)} -> Y {list(y.shape)}")


def deform_cases():
    """torchvision DCNv2 golden vectors: fractional offsets that leave the image on every side,
    offset groups 1 and 2, groups 1 and 2, stride 2, dilation 2, with and without mask, non-square."""
    cases = [
        ("dcn_basic_mask", 1, 8, 9, 11, 6, (3, 3), (1, 1), (1, 1), (1, 1), 1, 1, True, 1.5),
        ("dcn_no_mask", 1, 8, 9, 11, 6, (3, 3), (1, 1), (1, 1), (1, 1), 1, 1, False, 1.5),
        ("dcn_offset_groups_2", 2, 8, 7, 10, 4, (3, 3), (1, 1), (1, 1), (1, 1), 1, 2, True, 2.0),
        ("dcn_groups_2", 1, 8, 8, 6, 6, (3, 3), (1, 1), (1, 1), (1, 1), 2, 1, True, 2.0),
        ("dcn_groups_2_offset_groups_2", 1, 8, 6, 9, 4, (3, 3), (1, 1), (1, 1), (1, 1), 2, 2, False, 2.5),
        ("dcn_stride_2", 1, 6, 12, 9, 5, (3, 3), (2, 2), (1, 1), (1, 1), 1, 1, True, 1.5),
        ("dcn_dilation_2", 1, 6, 10, 13, 5, (3, 3), (1, 1), (2, 2), (2, 2), 1, 1, True, 1.5),
        ("dcn_far_offsets", 1, 4, 5, 7, 3, (3, 3), (1, 1), (1, 1), (1, 1), 1, 1, True, 8.0),
        ("dcn_kernel_2x3_nonsquare", 1, 5, 7, 12, 4, (2, 3), (2, 1), (0, 1), (1, 2), 1, 1, True, 1.0),
    ]
    for i, c in enumerate(cases):
        deform_case(*c, seed=100 + i)


def main():
    torch.manual_seed(0)
    bev = lambda c, h=16, w=16: torch.randn(1, c, h, w)
    export("xalign_attention_fuser", AttentionFuser(), [bev(32), bev(32)], ["camera_bev", "lidar_bev"])
    # The same fuser with a symbolic batch: the exporter emits Shape/Gather/Concat/Reshape
    # arithmetic that constant folding must turn back into constants once the batch is known.
    # (A sample batch of 2: torch.export specializes a dimension whose sample size is 1.)
    batch = torch.export.Dim("batch", min=1, max=64)
    two = lambda c: torch.randn(2, c, 16, 16)
    export("xalign_attention_fuser_dynamic_batch", AttentionFuser(), [two(32), two(32)],
           ["camera_bev", "lidar_bev"], dynamic_shapes=({0: batch}, {0: batch}))
    export("edgenext_sdta_block", sdta_block(), [bev(32)], ["x"])
    pose = torch.eye(4).reshape(1, 16) + 0.1 * torch.randn(1, 16)
    export("xalign_pose_dcn_fuser", PoseDcnFuser(), [bev(16), bev(16), pose],
           ["camera_bev", "lidar_bev", "pose"])
    export("bevfusion_segmentation_head", SegmentationHead(), [bev(16, 128, 128)], ["bev"])
    deform_cases()
    export("xalign_sdta_fuser", SdtaFuser(), [bev(16), bev(16)], ["camera_bev", "lidar_bev"])


def paper(out):
    """Paper-size blocks for the block benches (not committed, ~6 MB): the self-attention fuser on
    camera 80 + LiDAR 256 channels at 128×128 (→ 64×64 = 4096 tokens × 256, 8 heads) and an SDTA
    block on 256 channels at 64×64 (4 heads). `benches/benches/blocks.rs` reads them from `out`."""
    os.makedirs(out, exist_ok=True)
    torch.manual_seed(1)

    class PaperAttention(AttentionFuser):
        def __init__(self):
            super().__init__(c=256, heads=8)
            self.patch = nn.Conv2d(80 + 256, 256, 3, stride=2, padding=1)

    for name, model, shapes, names in [
        ("xalign_attention_fuser_paper", PaperAttention(), [(1, 80, 128, 128), (1, 256, 128, 128)],
         ["camera_bev", "lidar_bev"]),
        ("edgenext_sdta_block_paper", sdta_block(256), [(1, 256, 64, 64)], ["x"]),
    ]:
        model.eval()
        args = tuple(torch.randn(*s) for s in shapes)
        torch.onnx.export(model, args, os.path.join(out, name + ".onnx"), dynamo=True, opset_version=OPSET,
                          input_names=names, external_data=False)
        print(f"{name}: {sum(p.numel() for p in model.parameters())} parameters")


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--paper":
        paper(sys.argv[2])
    else:
        main()
