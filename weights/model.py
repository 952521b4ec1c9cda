"""X-Align-Tiny: a small camera + LiDAR BEV map-segmentation network of the X-Align family,
sized for a 2-core CPU, with the paper's fusers and training losses.

Inference graph (what xalign compiles, docs/frames.md and weights/README.md):
  camera encoder (6 images, ONNX `camera.onnx`) -> depth softmax (D bins) and context (C ch)
  -> LSS voxel pooling on the fixed rig's geometry -> camera BEV [C, 100, 100]
  LiDAR pillars (1 m, 32 points) -> PFN Linear(9, 32)+BN+ReLU (max over points) -> canvas
  BEV segment (`bev.onnx`): camera / LiDAR BEV convs -> fuser -> SECOND-style encoder + FPN
  -> head -> 6 logits at 1 m -> bilinear x2 -> 200 x 200 at 0.5 m -> sigmoid.
Fusers: `concat` (BEVFusion: concat + conv), `attention` (X-FF self-attention: 4x4 patch
tokens, multi-head self-attention, transposed-conv block back to the BEV size), `sdta` (X-FF
SDTA: the same patch tokens through EdgeNeXt's split-depth-transpose-attention block, whose
cross-covariance attention runs between channels).
Training only: X-FA (cosine alignment of camera and LiDAR BEV), X-SA (PV decoder on PV labels
and the PV probabilities splatted to BEV by the same LSS).
"""
import torch
import torch.nn as nn
import torch.nn.functional as F

import data as D

C_CAM = 32       # camera BEV channels (LSS context)
C_LIDAR = 32     # pillar channels
C_BEV = 48       # fused BEV channels


def cbr(cin, cout, k=3, s=1):
    return nn.Sequential(nn.Conv2d(cin, cout, k, s, k // 2, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class CameraEncoder(nn.Module):
    """[6, 3, 96, 176] -> depth probabilities [6, D, 12, 22], context [6, C, 12, 22], features."""

    def __init__(self, depth_bins):
        super().__init__()
        self.s1 = nn.Sequential(cbr(3, 24, s=2), cbr(24, 24))
        self.s2 = nn.Sequential(cbr(24, 48, s=2), cbr(48, 48))
        self.s3 = nn.Sequential(cbr(48, 64, s=2), cbr(64, 64))
        self.s4 = nn.Sequential(cbr(64, 96, s=2), cbr(96, 96))
        self.fpn = nn.Sequential(cbr(160, 96, k=1), cbr(96, 96))
        self.depth = nn.Conv2d(96, depth_bins, 1)
        self.context = nn.Conv2d(96, C_CAM, 1)

    def forward(self, x):
        f3 = self.s3(self.s2(self.s1(x)))
        f4 = self.s4(f3)
        up = F.interpolate(f4, size=f3.shape[-2:], mode="bilinear", align_corners=False)
        f = self.fpn(torch.cat([f3, up], 1))
        return torch.softmax(self.depth(f), 1), self.context(f), f


class PillarNet(nn.Module):
    """PFN: Linear(9, C, no bias) + BN + ReLU per point, max per pillar (padding ignored)."""

    def __init__(self):
        super().__init__()
        self.linear = nn.Linear(9, C_LIDAR, bias=False)
        self.bn = nn.BatchNorm1d(C_LIDAR, eps=1e-3, momentum=0.01)

    def forward(self, feats, cell, nx, ny):
        y = F.relu(self.bn(self.linear(feats)))
        canvas = torch.zeros(nx * ny, C_LIDAR, dtype=y.dtype)
        canvas = canvas.scatter_reduce(0, cell[:, None].expand(-1, C_LIDAR), y, "amax", include_self=True)
        return canvas.t().reshape(1, C_LIDAR, nx, ny)


class AttentionFuser(nn.Module):
    """X-FF self-attention at tiny size: 4x4 patches (stride 4) -> 64-d tokens, 4 heads, MLP,
    then a transposed conv back to the BEV resolution, added to the concat+conv path."""

    def __init__(self, cin, cout, dim=64, heads=4):
        super().__init__()
        self.embed = nn.Conv2d(cin, dim, 4, 4)
        self.norm1 = nn.LayerNorm(dim)
        self.attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, 2 * dim), nn.ReLU(inplace=True), nn.Linear(2 * dim, dim))
        self.up = nn.Sequential(nn.ConvTranspose2d(dim, cout, 4, 4, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))
        self.local = cbr(cin, cout)

    def forward(self, x):
        t = self.embed(x)
        b, c, h, w = t.shape
        t = t.flatten(2).transpose(1, 2)
        q = self.norm1(t)
        t = t + self.attn(q, q, q, need_weights=False)[0]
        t = t + self.mlp(self.norm2(t))
        t = t.transpose(1, 2).reshape(b, c, h, w)
        return self.local(x) + self.up(t)


class CrossCovarianceAttention(nn.Module):
    """XCA (XCiT; EdgeNeXt's SDTA): attention between each head's channels, q and k
    L2-normalized along the tokens, a learned temperature per head."""

    def __init__(self, dim, heads):
        super().__init__()
        self.heads = heads
        self.temperature = nn.Parameter(torch.ones(heads, 1, 1))
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, t):
        b, n, c = t.shape
        qkv = self.qkv(t).reshape(b, n, 3, self.heads, c // self.heads).permute(2, 0, 3, 4, 1)
        q, k, v = qkv.unbind(0)
        q, k = F.normalize(q, dim=-1), F.normalize(k, dim=-1)
        attn = ((q @ k.transpose(-2, -1)) * self.temperature).softmax(dim=-1)
        return self.proj((attn @ v).permute(0, 3, 1, 2).reshape(b, n, c))


class SdtaFuser(nn.Module):
    """X-FF variant 2 at tiny size: a split-depth-transpose-attention block (EdgeNeXt's SDTA:
    half the channels through a depthwise 3x3, LayerNorm, cross-covariance attention, a GELU
    MLP, layer scales) on 4x4 patch tokens, a transposed conv back, plus the local conv path."""

    def __init__(self, cin, cout, dim=64, heads=4):
        super().__init__()
        self.embed = nn.Conv2d(cin, dim, 4, 4)
        self.dw = nn.Conv2d(dim // 2, dim // 2, 3, padding=1, groups=dim // 2)
        self.norm1 = nn.LayerNorm(dim)
        self.xca = CrossCovarianceAttention(dim, heads)
        self.gamma1 = nn.Parameter(torch.full((dim,), 0.5))
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, 2 * dim), nn.GELU(), nn.Linear(2 * dim, dim))
        self.gamma2 = nn.Parameter(torch.full((dim,), 0.5))
        self.up = nn.Sequential(nn.ConvTranspose2d(dim, cout, 4, 4, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))
        self.local = cbr(cin, cout)

    def forward(self, x):
        e = self.embed(x)
        a, b_ = torch.chunk(e, 2, dim=1)
        e = torch.cat([self.dw(a), b_], 1)
        bsz, c, h, w = e.shape
        t = e.flatten(2).transpose(1, 2)
        t = t + self.gamma1 * self.xca(self.norm1(t))
        t = t + self.gamma2 * self.mlp(self.norm2(t))
        t = t.transpose(1, 2).reshape(bsz, c, h, w)
        return self.local(x) + self.up(t)


FUSERS = {"concat": None, "attention": AttentionFuser, "sdta": SdtaFuser}


class BevNet(nn.Module):
    """camera BEV + LiDAR canvas -> logits [1, 6, 200, 200] (the `bev.onnx` segment)."""

    def __init__(self, fuser):
        super().__init__()
        self.cam = cbr(C_CAM, C_CAM)
        self.lidar = cbr(C_LIDAR, C_LIDAR)
        cin = C_CAM + C_LIDAR
        self.fuser = cbr(cin, C_BEV) if fuser == "concat" else FUSERS[fuser](cin, C_BEV)
        self.b1 = cbr(C_BEV, C_BEV)
        self.b2 = nn.Sequential(cbr(C_BEV, 64, s=2), cbr(64, 64))
        self.fpn = cbr(C_BEV + 64, C_BEV, k=1)
        self.head = cbr(C_BEV, C_BEV)
        self.cls = nn.Conv2d(C_BEV, len(D.CLASSES), 1)

    def features(self, cam_bev, lidar_bev):
        return self.cam(cam_bev), self.lidar(lidar_bev)

    def forward(self, cam_bev, lidar_bev, return_features=False):
        c, l = self.features(cam_bev, lidar_bev)
        x = self.fuser(torch.cat([c, l], 1))
        x1 = self.b1(x)
        x2 = self.b2(x1)
        up = F.interpolate(x2, size=x1.shape[-2:], mode="bilinear", align_corners=False)
        x = self.head(self.fpn(torch.cat([x1, up], 1)))
        logits = F.interpolate(self.cls(x), scale_factor=2.0, mode="bilinear", align_corners=False)
        return (logits, c, l) if return_features else logits


class PvDecoder(nn.Module):
    """X-SA's perspective decoder: two conv-BN-ReLU and a 1x1 to the six map classes."""

    def __init__(self):
        super().__init__()
        self.net = nn.Sequential(cbr(96, 64), cbr(64, 64), nn.Conv2d(64, len(D.CLASSES), 1))

    def forward(self, f):
        return self.net(f)


def lss(depth, context, cells, nx, ny):
    """Voxel pooling: sum over frustum points of depth x context into BEV cells.
    depth [6, D, fH, fW], context [6, C, fH, fW], cells [6, fH, fW, D] (flat cell or -1)."""
    C = context.shape[1]
    feats = depth.permute(0, 2, 3, 1).unsqueeze(-1) * context.permute(0, 2, 3, 1).unsqueeze(-2)  # [6,fH,fW,D,C]
    flat = cells.reshape(-1)
    keep = flat >= 0
    bev = torch.zeros(nx * ny, C, dtype=feats.dtype)
    bev = bev.index_add(0, flat[keep], feats.reshape(-1, C)[keep])
    return bev.t().reshape(1, C, nx, ny)


class XAlignTiny(nn.Module):
    def __init__(self, fuser="concat"):
        super().__init__()
        self.depth_bins = len(torch.arange(*D.DEPTH))
        self.camera = CameraEncoder(self.depth_bins)
        self.pillars = PillarNet()
        self.bev = BevNet(fuser)
        self.pv = PvDecoder()
        self.nx, self.ny = D.cells(D.BEV_X), D.cells(D.BEV_Y)

    def forward(self, images, pillar_feats, pillar_cell, cells, train_extras=False):
        depth, context, f = self.camera(images)
        cam_bev = lss(depth, context, cells, self.nx, self.ny)
        lidar_bev = self.pillars(pillar_feats, pillar_cell, self.nx, self.ny)
        logits, c, l = self.bev(cam_bev, lidar_bev, return_features=True)
        if not train_extras:
            return logits
        return logits, c, l, depth, self.pv(f)
