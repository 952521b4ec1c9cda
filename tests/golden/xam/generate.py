"""Small PyTorch models exported to ONNX for the `.xam` compiler round trip, with calibration and
check inputs in the ONNX test-data layout (test_data_set_N/input_0.pb, output_0.pb = PyTorch f32).

small_bev   conv 3x3 + ReLU, strided conv + ReLU6 (Clip), 1x1 conv, residual add, max pool,
            bilinear x2 upsample (half-pixel), channel concat, 1x1 conv, sigmoid: a BEV-head shape.
small_head  conv + ReLU, global average pool, flatten, linear, softmax.
small_tokens  linear + ReLU, LayerNorm, linear, softmax over tokens' features.
small_depth   two outputs: depth softmax over a map's channels; conv + ReLU, stride-2 ConvTranspose.
small_stem    a camera stem as timm/torchvision write one: (x − 0.45) / 0.226, stride-2 conv + GELU
              (erf), conv + GELU (tanh), conv + SiLU, conv + hard-swish, a scaled residual
              (0.5 · y + y), each activation a chain of elementwise ops in the export.
small_split   channel split (Split), torch.chunk, x[:, 2:7] and a cut along H (Slice), each branch
              its own conv, concatenated: SDTA's and the pose-DCN head's channel plumbing.
small_split_legacy  the same through torch.onnx.export(dynamo=False).
small_convnext  timm's LayerNorm2d (permute → LayerNorm → permute) after a per-channel
              normalisation (x − mean[c]) / std[c], then a ConvNeXt block: depthwise 7×7 conv,
              channels-last LayerNorm, Linear → GELU → Linear on [N, H, W, C], layer scale γ[c],
              permute back, residual.
small_convnext_legacy  the same through torch.onnx.export(dynamo=False).
small_normalize  F.normalize over a map's channels (dim=1) and over the features of tokens
              (dim=-1, a Linear's output), each followed by a layer: the ReduceL2 / Clip /
              Expand / Div pattern onto the core's L2-norm op.
small_normalize_legacy  the same through torch.onnx.export(dynamo=False).
small_deform  modulated deformable convs as mmcv's ModulatedDeformConv2dPack writes them: one
              conv predicts offsets and mask logits, torch.chunk into (o1, o2, mask), cat(o1, o2)
              the offsets, sigmoid the mask, torchvision deform_conv2d (2 offset groups) + ReLU;
              then a stride-2 deform_conv2d without a mask whose offsets are a conv's output.
small_deform_legacy  the same through torch.onnx.export(dynamo=False), opset 19.
small_pad     F.pad as exporters write it (ONNX Pad, constant mode): asymmetric H/W padding before
              a conv, padding of the channels, a non-zero fill after a ReLU.
small_pad_legacy  the same through torch.onnx.export(dynamo=False).
small_stem_legacy  the same module through torch.onnx.export(dynamo=False), opset 17 (GELU as
              Div/Erf/Add/Mul/Mul, hard-swish as HardSwish).

Usage: python tests/golden/xam/generate.py [NAME ...]   (torch, onnx, numpy; CPU, seconds; no
names: every case)."""
import sys
import os
import shutil

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from onnx import numpy_helper

OUT = os.path.dirname(os.path.abspath(__file__))


class SmallBev(nn.Module):
    def __init__(self):
        super().__init__()
        self.c1 = nn.Conv2d(8, 16, 3, padding=1)
        self.c2 = nn.Conv2d(16, 16, 3, stride=2, padding=1)
        self.c3 = nn.Conv2d(16, 16, 1)
        self.c4 = nn.Conv2d(32, 6, 1)

    def forward(self, x):
        a = F.relu(self.c1(x))
        b = torch.clamp(self.c2(a), 0.0, 6.0)
        b = b + self.c3(b)
        b = F.max_pool2d(b, 3, stride=1, padding=1)
        u = F.interpolate(b, scale_factor=2.0, mode="bilinear", align_corners=False)
        return torch.sigmoid(self.c4(torch.cat([a, u], 1)))


class SmallHead(nn.Module):
    def __init__(self):
        super().__init__()
        self.c = nn.Conv2d(4, 12, 3, padding=1)
        self.fc = nn.Linear(12, 5)

    def forward(self, x):
        h = F.relu(self.c(x))
        h = torch.flatten(F.adaptive_avg_pool2d(h, 1), 1)
        return torch.softmax(self.fc(h), -1)


class SmallTokens(nn.Module):
    """Token MLP: Linear + ReLU, LayerNorm, Linear, softmax over the last axis."""

    def __init__(self):
        super().__init__()
        self.a = nn.Linear(24, 32)
        self.n = nn.LayerNorm(32)
        self.b = nn.Linear(32, 8)
        with torch.no_grad():
            self.n.weight.uniform_(0.5, 1.5)
            self.n.bias.normal_(0, 0.2)

    def forward(self, x):
        return torch.softmax(self.b(self.n(F.relu(self.a(x)))), -1)


class SmallDepth(nn.Module):
    """Two outputs: a depth softmax over the channels of a map (LSS's depth head), and a
    ReLU conv upsampled by a stride-2 transposed conv."""

    def __init__(self):
        super().__init__()
        self.d = nn.Conv2d(8, 12, 3, padding=1)
        self.c = nn.Conv2d(8, 16, 3, padding=1)
        self.up = nn.ConvTranspose2d(16, 8, 2, stride=2)

    def forward(self, x):
        return torch.softmax(self.d(x), 1), self.up(F.relu(self.c(x)))


class SmallStem(nn.Module):
    """A camera stem whose activations the exporters write as elementwise chains."""

    def __init__(self):
        super().__init__()
        self.a = nn.Conv2d(3, 16, 3, stride=2, padding=1)
        self.b = nn.Conv2d(16, 16, 3, padding=1)
        self.c = nn.Conv2d(16, 24, 1)
        self.d = nn.Conv2d(24, 8, 3, padding=1)

    def forward(self, x):
        x = (x - 0.45) / 0.226
        a = F.gelu(self.a(x))
        b = F.gelu(self.b(a), approximate="tanh")
        c = F.silu(self.c(b))
        d = F.hardswish(self.d(c))
        return 0.5 * d + d


class SmallSplit(nn.Module):
    """Channel split, chunk and slices, each part through its own layer, then concatenated."""

    def __init__(self):
        super().__init__()
        self.stem = nn.Conv2d(4, 15, 3, padding=1)
        self.a = nn.Conv2d(6, 8, 3, padding=1, groups=2)
        self.b = nn.Conv2d(9, 8, 1)
        self.c = nn.Conv2d(5, 8, 1)

    def forward(self, x):
        x = F.relu(self.stem(x))
        p, q = torch.split(x, [6, 9], dim=1)
        r, s = torch.chunk(q, 2, dim=1)
        t = x[:, 2:7]
        u = F.relu(self.a(p)) + torch.cat([r[:, 1:], s], 1)
        top = x[:, :, : x.shape[2] // 2]
        return torch.cat([u, self.b(q), self.c(t)], 1), torch.sigmoid(top)


class LayerNorm2d(nn.LayerNorm):
    """timm's LayerNorm2d: a LayerNorm over the channels of an NCHW map."""

    def forward(self, x):
        x = x.permute(0, 2, 3, 1)
        x = F.layer_norm(x, self.normalized_shape, self.weight, self.bias, self.eps)
        return x.permute(0, 3, 1, 2)


class SmallConvNeXt(nn.Module):
    """A ConvNeXt stem and block, the layouts timm writes."""

    def __init__(self):
        super().__init__()
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1))
        self.stem = nn.Conv2d(3, 16, 2, stride=2)
        self.stem_norm = LayerNorm2d(16)
        self.dw = nn.Conv2d(16, 16, 7, padding=3, groups=16)
        self.norm = nn.LayerNorm(16)
        self.fc1 = nn.Linear(16, 64)
        self.fc2 = nn.Linear(64, 16)
        self.gamma = nn.Parameter(torch.linspace(0.5, 1.5, 16))
        with torch.no_grad():
            for n in (self.stem_norm, self.norm):
                n.weight.uniform_(0.5, 1.5)
                n.bias.normal_(0, 0.2)

    def forward(self, x):
        x = self.stem_norm(self.stem((x - self.mean) / self.std))
        y = self.dw(x).permute(0, 2, 3, 1)
        y = self.fc2(F.gelu(self.fc1(self.norm(y))))
        return x + (self.gamma * y).permute(0, 3, 1, 2)


class SmallNormalize(nn.Module):
    """F.normalize over channels of a map and over features of tokens."""

    def __init__(self):
        super().__init__()
        self.a = nn.Conv2d(6, 12, 3, padding=1)
        self.b = nn.Conv2d(12, 8, 1)
        self.fc = nn.Linear(8, 16)

    def forward(self, x):
        m = self.b(F.normalize(self.a(x), dim=1))
        t = m.flatten(2).transpose(1, 2)
        return m, F.normalize(self.fc(t), dim=-1)


class SmallDeform(nn.Module):
    """DCNv2 blocks as mmcv and torchvision write them."""

    def __init__(self):
        super().__init__()
        import torchvision  # noqa: F401  (registers the deform_conv2d export)
        self.stem = nn.Conv2d(4, 8, 3, padding=1)
        self.om = nn.Conv2d(8, 3 * 2 * 9, 3, padding=1)
        self.off2 = nn.Conv2d(8, 18, 3, stride=2, padding=1)
        with torch.no_grad():  # offsets of a few pixels, not ~0
            self.om.weight.mul_(3.0)
            self.off2.weight.mul_(3.0)
        self.w1 = nn.Parameter(torch.randn(8, 8, 3, 3) * 0.15)
        self.b1 = nn.Parameter(torch.randn(8) * 0.1)
        self.w2 = nn.Parameter(torch.randn(6, 8, 3, 3) * 0.15)

    def forward(self, x):
        import torchvision
        a = F.relu(self.stem(x))
        o1, o2, m = torch.chunk(self.om(a), 3, dim=1)
        h = torchvision.ops.deform_conv2d(a, torch.cat([o1, o2], 1), self.w1, self.b1, padding=1,
                                          mask=torch.sigmoid(m))
        h = F.relu(h)
        return torchvision.ops.deform_conv2d(h, self.off2(h), self.w2, stride=2, padding=1)


class SmallPad(nn.Module):
    """Constant padding: asymmetric spatial, on channels, with a non-zero value."""

    def __init__(self):
        super().__init__()
        self.a = nn.Conv2d(4, 6, 3)
        self.b = nn.Conv2d(8, 5, 1)

    def forward(self, x):
        y = F.relu(self.a(F.pad(x, (1, 2, 0, 3))))
        y = F.pad(y, (0, 0, 0, 0, 1, 1))
        return self.b(F.pad(y, (2, 1, 1, 0), value=0.5))


def register_legacy_deform_conv():
    """torchvision has no TorchScript-exporter symbolic for deform_conv2d: the one a user of
    torch.onnx.export(dynamo=False) registers, writing ONNX DeformConv (opset 19)."""
    from torch.onnx import symbolic_helper as sh

    def deform_conv2d(g, x, weight, offset, mask, bias, stride_h, stride_w, pad_h, pad_w, dil_h,
                      dil_w, groups, offset_groups, use_mask):
        i = lambda v: sh._get_const(v, "i", "int")
        inputs = [x, weight, offset, bias] + ([mask] if sh._get_const(use_mask, "b", "bool") else [])
        return g.op("DeformConv", *inputs, strides_i=[i(stride_h), i(stride_w)],
                    pads_i=[i(pad_h), i(pad_w), i(pad_h), i(pad_w)],
                    dilations_i=[i(dil_h), i(dil_w)], group_i=i(groups),
                    offset_group_i=i(offset_groups))

    torch.onnx.register_custom_op_symbolic("torchvision::deform_conv2d", deform_conv2d, 19)


def smooth(rng, shape):
    if len(shape) != 4:
        return torch.tensor(rng.normal(0, 1, shape), dtype=torch.float32)
    x = torch.tensor(rng.normal(0, 1, shape), dtype=torch.float32)
    return F.avg_pool2d(x, 3, stride=1, padding=1) * 2.0


def export(name, model, shape, sets=6, dynamo=True):
    path = os.path.join(OUT, name)
    shutil.rmtree(path, ignore_errors=True)
    os.makedirs(path)
    rng = np.random.default_rng(sum(map(ord, name)))
    torch.manual_seed(3)
    model.eval()
    x0 = smooth(rng, shape)
    outs = model(x0)
    names = ["y"] if isinstance(outs, torch.Tensor) else [f"y{k}" for k in range(len(outs))]
    if dynamo:
        torch.onnx.export(model, (x0,), os.path.join(path, "model.onnx"), dynamo=True, opset_version=19,
                          input_names=["x"], output_names=names, external_data=False)
    else:
        if name.startswith("small_deform"):
            register_legacy_deform_conv()
        torch.onnx.export(model, (x0,), os.path.join(path, "model.onnx"), dynamo=False,
                          opset_version=19 if name.startswith("small_deform") else 17,
                          input_names=["x"], output_names=names)
    for k in range(sets):
        d = os.path.join(path, f"test_data_set_{k}")
        os.makedirs(d)
        x = smooth(rng, shape)
        with torch.no_grad():
            ys = model(x)
        ys = [ys] if isinstance(ys, torch.Tensor) else list(ys)
        open(os.path.join(d, "input_0.pb"), "wb").write(numpy_helper.from_array(x.numpy(), "x").SerializeToString())
        for j, (y, n) in enumerate(zip(ys, names)):
            open(os.path.join(d, f"output_{j}.pb"), "wb").write(numpy_helper.from_array(y.numpy(), n).SerializeToString())


CASES = {
    "small_bev": (1, SmallBev, (1, 8, 16, 16), True),
    "small_head": (2, SmallHead, (1, 4, 8, 8), True),
    "small_tokens": (4, SmallTokens, (1, 16, 24), True),
    "small_depth": (5, SmallDepth, (1, 8, 8, 8), True),
    "small_split": (7, SmallSplit, (1, 4, 12, 10), True),
    "small_split_legacy": (7, SmallSplit, (1, 4, 12, 10), False),
    "small_convnext": (8, SmallConvNeXt, (1, 3, 32, 32), True),
    "small_convnext_legacy": (8, SmallConvNeXt, (1, 3, 32, 32), False),
    "small_normalize": (9, SmallNormalize, (1, 6, 8, 10), True),
    "small_normalize_legacy": (9, SmallNormalize, (1, 6, 8, 10), False),
    "small_deform": (10, SmallDeform, (1, 4, 12, 14), True),
    "small_deform_legacy": (10, SmallDeform, (1, 4, 12, 14), False),
    "small_pad": (11, SmallPad, (1, 4, 10, 9), True),
    "small_pad_legacy": (11, SmallPad, (1, 4, 10, 9), False),
    "small_stem": (6, SmallStem, (1, 3, 32, 48), True),
    "small_stem_legacy": (6, SmallStem, (1, 3, 32, 48), False),
}


def main(names):
    for name in names or CASES:
        seed, module, shape, dynamo = CASES[name]
        torch.manual_seed(seed)
        export(name, module(), shape, dynamo=dynamo)


if __name__ == "__main__":
    main(sys.argv[1:])
