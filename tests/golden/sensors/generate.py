"""Golden vectors for the two sensor front ends, from PyTorch re-implementations of the peers' code:

lss_*      BEVFusion's LSS view transform: `create_frustum`, `get_geometry` and `bev_pool`
           (mit-han-lab/bevfusion, mmdet3d/models/vtransforms/base.py and ops/bev_pool), written
           line for line in torch float64. The pooled sum is computed twice, with BEVFusion's
           sort + interval reduction (LSS's cumsum trick) and with a plain index_add, and the two
           must agree. Each case also records how many frustum points BEVFusion's own float32
           arithmetic would put in another cell (`f32_cell_disagreements` in summary.json).
pillars_*  PointPillars as mmdet3d runs it: hard voxelization (first come, first served, file
           order), `PillarFeatureNet` (x, y, z, intensity + cluster offset + pillar-centre offset,
           Linear without bias -> BatchNorm1d (eval) -> ReLU -> max over the zero-padded points)
           and `PointPillarsScatter`, in float64.

Files per case: case.json (parameters, calibration or net), *.pb (ONNX TensorProto, f32 unless
noted), and for pillars sweep.pcd.bin (nuScenes LIDAR_TOP layout, 5 x f32 LE). Layouts: depth
[cams, fH, fW, D], context [cams, fH, fW, C], cells int64 [cams*fH*fW*D] (-1 = dropped), BEV
[nx, ny, nz*C] (channel iz*C + c), canvas [nx, ny, C].

Usage: python tests/golden/sensors/generate.py   (torch, onnx, numpy; CPU; a few seconds)."""
import json
import math
import os
import shutil

import numpy as np
import torch
from onnx import numpy_helper

OUT = os.path.dirname(os.path.abspath(__file__))


def save(path, name, array):
    t = numpy_helper.from_array(np.ascontiguousarray(array), name)
    with open(os.path.join(path, name + ".pb"), "wb") as f:
        f.write(t.SerializeToString())


# ---------------------------------------------------------------- BEVFusion LSS, float64


def create_frustum(image_size, feature_size, dbound, dtype):
    iH, iW = image_size
    fH, fW = feature_size
    ds = torch.arange(*dbound, dtype=dtype).view(-1, 1, 1).expand(-1, fH, fW)
    D, _, _ = ds.shape
    xs = torch.linspace(0, iW - 1, fW, dtype=dtype).view(1, 1, fW).expand(D, fH, fW)
    ys = torch.linspace(0, iH - 1, fH, dtype=dtype).view(1, fH, 1).expand(D, fH, fW)
    return torch.stack((xs, ys, ds), -1)  # D x fH x fW x 3


def get_geometry(frustum, c2l_rots, c2l_trans, intrins, post_rots, post_trans):
    B, N, _ = c2l_trans.shape
    points = frustum - post_trans.view(B, N, 1, 1, 1, 3)
    points = torch.inverse(post_rots).view(B, N, 1, 1, 1, 3, 3).matmul(points.unsqueeze(-1))
    points = torch.cat((points[:, :, :, :, :, :2] * points[:, :, :, :, :, 2:3],
                        points[:, :, :, :, :, 2:3]), 5)
    combine = c2l_rots.matmul(torch.inverse(intrins))
    points = combine.view(B, N, 1, 1, 1, 3, 3).matmul(points).squeeze(-1)
    points += c2l_trans.view(B, N, 1, 1, 1, 3)
    return points  # B x N x D x fH x fW x 3


def gen_dx_bx(xbound, ybound, zbound, dtype):
    dx = torch.tensor([row[2] for row in [xbound, ybound, zbound]], dtype=dtype)
    bx = torch.tensor([row[0] + row[2] / 2.0 for row in [xbound, ybound, zbound]], dtype=dtype)
    nx = torch.LongTensor([int((row[1] - row[0]) / row[2]) for row in [xbound, ybound, zbound]])
    return dx, bx, nx


def bin_index(geom, bx, dx, truncate):
    t = (geom - (bx - dx / 2.0)) / dx
    return t.long() if truncate else torch.floor(t).long()  # BEVFusion: .long()


def bev_pool(geom, x, bounds, truncate):
    """x: B x N x D x fH x fW x C. Returns (B, nz*C, nx, ny) and the per-point cell (-1 dropped)."""
    dx, bx, nx = gen_dx_bx(*bounds, geom.dtype)
    B, N, D, H, W, C = x.shape
    Nprime = B * N * D * H * W
    x = x.reshape(Nprime, C)
    g = bin_index(geom, bx, dx, truncate).view(Nprime, 3)
    kept = ((g[:, 0] >= 0) & (g[:, 0] < nx[0]) & (g[:, 1] >= 0) & (g[:, 1] < nx[1])
            & (g[:, 2] >= 0) & (g[:, 2] < nx[2]))
    cell = (g[:, 0] * nx[1] + g[:, 1]) * nx[2] + g[:, 2]
    cell = torch.where(kept, cell, torch.full_like(cell, -1))
    xk, ck = x[kept], cell[kept]
    # BEVFusion / LSS: sort by rank, reduce each run of equal ranks (cumsum trick).
    order = ck.argsort(stable=True)
    xs, ranks = xk[order], ck[order]
    cs = xs.cumsum(0)
    last = torch.ones(ranks.shape[0], dtype=torch.bool)
    last[:-1] = ranks[1:] != ranks[:-1]
    cs, rk = cs[last], ranks[last]
    sums = torch.cat((cs[:1], cs[1:] - cs[:-1]))
    cells = int(nx.prod())
    out = torch.zeros(cells, C, dtype=x.dtype)
    out[rk] = sums
    # The same sum with index_add: the two must agree.
    direct = torch.zeros(cells, C, dtype=x.dtype).index_add_(0, ck, xk)
    assert torch.allclose(out, direct, rtol=1e-9, atol=1e-9)
    nxx, nyy, nzz = (int(v) for v in nx)
    final = direct.view(nxx, nyy, nzz, C)  # cell order (ix, iy, iz)
    return final.reshape(nxx, nyy, nzz * C), cell  # channel iz*C + c


def rig(rng, n, yaw0=0.0):
    cams = []
    for i in range(n):
        yaw = yaw0 + 2 * math.pi * i / n + rng.uniform(-0.1, 0.1)
        pitch, roll = rng.uniform(-0.08, 0.08), rng.uniform(-0.04, 0.04)
        fwd = np.array([math.cos(yaw) * math.cos(pitch), math.sin(yaw) * math.cos(pitch),
                        -math.sin(pitch)])
        right0 = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
        down0 = np.cross(fwd, right0)
        right = math.cos(roll) * right0 + math.sin(roll) * down0
        down = -math.sin(roll) * right0 + math.cos(roll) * down0
        f = rng.uniform(500, 1300)
        resize = rng.uniform(0.3, 0.6)
        cams.append({
            "intrinsics": [[f, 0, rng.uniform(700, 900)], [0, f * rng.uniform(0.99, 1.01),
                                                            rng.uniform(400, 550)], [0, 0, 1]],
            "camera_to_lidar_rotation": np.stack([right, down, fwd], 1).tolist(),
            "camera_to_lidar_translation": [rng.uniform(-1.5, 1.5), rng.uniform(-1, 1),
                                            rng.uniform(-0.5, 0.2)],
            "post_rotation": [[resize, 0, 0], [0, resize, 0], [0, 0, 1]],
            "post_translation": [-rng.uniform(0, 40), -rng.uniform(0, 150), 0],
        })
    return cams


def lss_case(name, rng, n_cams, image, feature, dbound, xb, yb, zb, channels, truncate):
    path = os.path.join(OUT, name)
    shutil.rmtree(path, ignore_errors=True)
    os.makedirs(path)
    cams = rig(rng, n_cams)
    t = lambda key: torch.tensor([[c[key] for c in cams]], dtype=torch.float64)
    calib = [t(k) for k in ("camera_to_lidar_rotation", "camera_to_lidar_translation",
                            "intrinsics", "post_rotation", "post_translation")]
    frustum = create_frustum(image, feature, dbound, torch.float64)
    D = frustum.shape[0]
    geom = get_geometry(frustum, *calib)
    fH, fW = feature
    # A peaked depth softmax and a context per pixel (NHWC), as a depth head produces.
    logits = torch.tensor(rng.normal(0, 3, (n_cams, fH, fW, D)))
    depth = torch.softmax(logits, -1).float().double()
    context = torch.tensor(rng.normal(0, 1, (n_cams, fH, fW, channels))).float().double()
    # BEVFusion's x: B x N x D x fH x fW x C = depth ⊗ context.
    x = depth.permute(0, 3, 1, 2).unsqueeze(-1) * context.unsqueeze(1)
    bev, cell = bev_pool(geom, x.unsqueeze(0), (xb, yb, zb), truncate)
    # Our frustum order is (camera, row, column, depth): permute BEVFusion's (N, D, H, W).
    cell = cell.view(n_cams, D, fH, fW).permute(0, 2, 3, 1).reshape(-1)
    # How many points BEVFusion's own f32 arithmetic bins differently.
    geom32 = get_geometry(create_frustum(image, feature, dbound, torch.float32),
                          *[c.float() for c in calib])
    dx, bx, nx = gen_dx_bx(xb, yb, zb, torch.float32)
    g32 = bin_index(geom32, bx, dx, truncate).view(-1, 3)
    k32 = ((g32 >= 0) & (g32 < nx)).all(1)
    c32 = torch.where(k32, (g32[:, 0] * nx[1] + g32[:, 1]) * nx[2] + g32[:, 2],
                      torch.full_like(g32[:, 0], -1))
    c32 = c32.view(n_cams, D, fH, fW).permute(0, 2, 3, 1).reshape(-1)
    save(path, "depth", depth.float().numpy())
    save(path, "context", context.float().numpy())
    save(path, "cells", cell.numpy().astype(np.int64))
    save(path, "bev", bev.float().numpy())
    with open(os.path.join(path, "case.json"), "w") as f:
        json.dump({"image": list(image), "feature": list(feature), "dbound": list(dbound),
                   "xbound": list(xb), "ybound": list(yb), "zbound": list(zb),
                   "channels": channels, "binning": "truncate" if truncate else "floor",
                   "cameras": cams}, f, indent=1)
    return {"frustum_points": int(cell.numel()), "kept": int((cell >= 0).sum()),
            "f32_cell_disagreements": int((c32 != cell).sum())}


# ---------------------------------------------------------------- PointPillars, float64


def hard_voxelize(points, x, y, z, max_pillars, max_points):
    nx = int(round((x[1] - x[0]) / x[2]))
    ny = int(round((y[1] - y[0]) / y[2]))
    p32 = points.astype(np.float32)
    stats = dict(points=len(points), non_finite=0, out_of_range=0, pillar_overflow=0,
                 point_overflow=0, kept=0)
    index, pillars = {}, []
    for p in p32:
        if not np.all(np.isfinite(p[:4])):
            stats["non_finite"] += 1
            continue
        ix = math.floor((p[0] - np.float32(x[0])) / np.float32(x[2]))
        iy = math.floor((p[1] - np.float32(y[0])) / np.float32(y[2]))
        if not (0 <= ix < nx and 0 <= iy < ny and np.float32(z[0]) <= p[2] < np.float32(z[1])):
            stats["out_of_range"] += 1
            continue
        key = (ix, iy)
        if key not in index:
            if len(pillars) == max_pillars:
                stats["pillar_overflow"] += 1
                continue
            index[key] = len(pillars)
            pillars.append((key, []))
        slot = pillars[index[key]][1]
        if len(slot) == max_points:
            stats["point_overflow"] += 1
            continue
        slot.append(p[:4])
        stats["kept"] += 1
    stats["pillars"] = len(pillars)
    return nx, ny, pillars, stats


def pillar_feature_net(pillars, x, y, max_points, linear, bn):
    P = len(pillars)
    feats = torch.zeros(P, max_points, 4, dtype=torch.float64)
    num = torch.zeros(P, dtype=torch.float64)
    coors = torch.zeros(P, 2, dtype=torch.float64)
    for i, ((ix, iy), pts) in enumerate(pillars):
        feats[i, :len(pts)] = torch.tensor(np.array(pts), dtype=torch.float64)
        num[i] = len(pts)
        coors[i] = torch.tensor([ix, iy], dtype=torch.float64)
    # mmdet3d PillarFeatureNet.forward (with_cluster_center, with_voxel_center, no distance).
    points_mean = feats[:, :, :3].sum(dim=1, keepdim=True) / num.view(-1, 1, 1)
    f_cluster = feats[:, :, :3] - points_mean
    f_center = torch.zeros_like(feats[:, :, :2])
    f_center[:, :, 0] = feats[:, :, 0] - (coors[:, 0].unsqueeze(1) * x[2] + (x[2] / 2 + x[0]))
    f_center[:, :, 1] = feats[:, :, 1] - (coors[:, 1].unsqueeze(1) * y[2] + (y[2] / 2 + y[0]))
    features = torch.cat([feats, f_cluster, f_center], dim=-1)
    mask = (torch.arange(max_points).view(1, -1) < num.view(-1, 1)).unsqueeze(-1)
    features = features * mask
    h = linear(features)  # P x max_points x C
    h = bn(h.permute(0, 2, 1).contiguous()).permute(0, 2, 1).contiguous()
    h = torch.relu(h)
    return h.max(dim=1)[0], coors.long()


def pillars_case(name, rng, n_points, x, y, z, max_pillars, max_points, channels):
    path = os.path.join(OUT, name)
    shutil.rmtree(path, ignore_errors=True)
    os.makedirs(path)
    r = 2 + 60 * rng.uniform(0, 1, n_points) * rng.uniform(0, 1, n_points)
    a = rng.uniform(0, 2 * math.pi, n_points)
    zz = np.where(rng.uniform(0, 1, n_points) < 0.25, rng.uniform(-1.5, 2.5, n_points),
                  rng.normal(-1.8, 0.05, n_points))
    pts = np.stack([r * np.cos(a), r * np.sin(a), zz, rng.uniform(0, 255, n_points),
                    np.arange(n_points) % 32], 1).astype(np.float32)
    # A few hostile records: NaN, infinity, out of range, a burst of duplicates.
    pts[5] = [np.nan, 0, 0, 0, 0]
    pts[6] = [0, np.inf, 0, 0, 0]
    pts[7] = [1e9, 0, 0, 0, 0]
    pts[100:400] = pts[99]
    pts.tofile(os.path.join(path, "sweep.pcd.bin"))
    torch.manual_seed(int(rng.integers(1 << 31)))
    mag = torch.tensor([0.02, 0.02, 0.3, 0.004, 2.0, 2.0, 0.3, 3.0, 3.0], dtype=torch.float64)
    linear = torch.nn.Linear(9, channels, bias=False).double()
    with torch.no_grad():
        linear.weight.copy_(torch.randn(channels, 9, dtype=torch.float64) * mag)
    bn = torch.nn.BatchNorm1d(channels, eps=1e-3).double().eval()
    with torch.no_grad():
        bn.weight.uniform_(0.5, 1.5)
        bn.bias.normal_(0, 0.3)
        bn.running_mean.normal_(0, 0.2)
        bn.running_var.uniform_(0.5, 2.0)
    nx, ny, pillars, stats = hard_voxelize(pts, x, y, z, max_pillars, max_points)
    with torch.no_grad():
        feat, coors = pillar_feature_net(pillars, x, y, max_points, linear, bn)
    # PointPillarsScatter: canvas (C, ny, nx), index y*nx + x; stored as [nx, ny, C].
    canvas = torch.zeros(channels, ny * nx, dtype=torch.float64)
    canvas[:, coors[:, 1] * nx + coors[:, 0]] = feat.t()
    canvas = canvas.view(channels, ny, nx).permute(2, 1, 0)
    save(path, "canvas", canvas.float().numpy())
    with open(os.path.join(path, "case.json"), "w") as f:
        json.dump({"x": list(x), "y": list(y), "z": list(z), "max_pillars": max_pillars,
                   "max_points": max_points, "channels": channels, "intensity_max": 255.0,
                   "linear_weight": linear.weight.tolist(), "bn_weight": bn.weight.tolist(),
                   "bn_bias": bn.bias.tolist(), "bn_mean": bn.running_mean.tolist(),
                   "bn_var": bn.running_var.tolist(), "bn_eps": bn.eps, "stats": stats},
                  f, indent=1)
    return stats


def main():
    rng = np.random.default_rng(20261214)
    summary = {}
    summary["lss_nuscenes_small"] = lss_case(
        "lss_nuscenes_small", rng, 6, (64, 176), (8, 22), (1.0, 60.0, 2.0),
        (-51.2, 51.2, 1.6), (-51.2, 51.2, 1.6), (-10.0, 10.0, 20.0), 8, False)
    summary["lss_two_z_truncate"] = lss_case(
        "lss_two_z_truncate", rng, 3, (96, 160), (12, 20), (2.0, 45.0, 1.5),
        (-30.0, 30.0, 1.0), (-20.0, 20.0, 0.8), (-4.0, 4.0, 4.0), 5, True)
    summary["lss_one_column"] = lss_case(
        "lss_one_column", rng, 1, (48, 1), (6, 1), (1.0, 40.0, 0.75),
        (-40.0, 40.0, 1.0), (-40.0, 40.0, 1.0), (-5.0, 5.0, 10.0), 3, False)
    summary["pillars_nuscenes"] = pillars_case(
        "pillars_nuscenes", rng, 6000, (-51.2, 51.2, 0.8), (-51.2, 51.2, 0.8), (-5.0, 3.0),
        2000, 20, 8)
    summary["pillars_tight_capacity"] = pillars_case(
        "pillars_tight_capacity", rng, 4000, (-20.0, 20.0, 0.5), (-10.0, 10.0, 0.25),
        (-3.0, 1.0), 300, 5, 7)
    with open(os.path.join(OUT, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1)
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
