#!/usr/bin/env python3
"""Times BEV pooling as ONNX Runtime runs it (f32), on the nuScenes setup of
benches/benches/sensors.rs (same IDs, same synthetic rig: xalign_cli::int8::bev_pool::nuscenes_rig).

The geometry is precomputed here too (BEVFusion's formula in float64, floor binning), so ORT gets
the same head start as xalign: the graph is BEVFusion's pooling with the frustum indices as
constants — Gather the kept points' depth weights and context rows, Mul, then ScatterND with
reduction="add" into a zero [cells, C] BEV. That is how the op deploys on a stock runtime
(CUDA-BEVFusion replaces it with a custom TensorRT plugin; ORT has none). ORT does not skip zero
weights, so `nuscenes` and `nuscenes_dense` cost it the same.

Prints one JSON object per line: {"id", "variant", "threads", "median_ms", "gmacs"}."""
import json
import math
import sys

import numpy as np
from onnx import TensorProto, helper, numpy_helper
from ort_timing import time_session

C = 80


def nuscenes_rig_cells():
    """Frustum cell per point (-1 dropped), frustum order (camera, row, column, depth)."""
    iH, iW, fH, fW = 256, 704, 32, 88
    ds = np.arange(1.0, 60.0, 0.5)
    xs = np.linspace(0, iW - 1, fW)
    ys = np.linspace(0, iH - 1, fH)
    cams = [(0.0, 1266.4, 1.7), (-55.0, 1260.0, 0.5), (-110.0, 1259.5, -0.5),
            (180.0, 809.2, -1.0), (110.0, 1256.7, -0.5), (55.0, 1272.6, 0.5)]
    cells = []
    for yaw_deg, focal, fwd in cams:
        yaw = math.radians(yaw_deg)
        f = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
        down = np.array([0.0, 0.0, -1.0])
        rot = np.stack([right, down, f], 1)
        k = np.array([[focal, 0, 816.3], [0, focal, 491.5], [0, 0, 1.0]])
        post = np.diag([0.48, 0.48, 1.0])
        post_t = np.array([-32.0, -176.0, 0.0])
        trans = np.array([fwd * math.cos(yaw), fwd * math.sin(yaw), -0.3])
        Y, X, D = np.meshgrid(ys, xs, ds, indexing="ij")
        pts = np.stack([X, Y, D], -1).reshape(-1, 3) - post_t
        q = pts @ np.linalg.inv(post).T
        q = np.concatenate([q[:, :2] * q[:, 2:3], q[:, 2:3]], 1)
        p = q @ (rot @ np.linalg.inv(k)).T + trans
        ix = np.floor((p[:, 0] + 51.2) / 0.4)
        iy = np.floor((p[:, 1] + 51.2) / 0.4)
        iz = np.floor((p[:, 2] + 10.0) / 20.0)
        kept = (ix >= 0) & (ix < 256) & (iy >= 0) & (iy < 256) & (iz >= 0) & (iz < 1)
        cells.append(np.where(kept, (ix * 256 + iy) * 1 + iz, -1).astype(np.int64))
    return np.concatenate(cells), fH * fW * len(cams), len(ds)


def model(cells, pixels, d_bins):
    kept = np.nonzero(cells >= 0)[0]
    inits = [
        numpy_helper.from_array(kept.astype(np.int64), "depth_idx"),
        numpy_helper.from_array((kept // d_bins).astype(np.int64), "pixel_idx"),
        numpy_helper.from_array(cells[kept].reshape(-1, 1), "cell_idx"),
        numpy_helper.from_array(np.array([256 * 256, C], np.int64), "bev_shape"),
        numpy_helper.from_array(np.array([1], np.int64), "one"),
    ]
    nodes = [
        helper.make_node("Gather", ["depth", "depth_idx"], ["d"]),
        helper.make_node("Unsqueeze", ["d", "one"], ["d1"]),
        helper.make_node("Gather", ["context", "pixel_idx"], ["x"], axis=0),
        helper.make_node("Mul", ["x", "d1"], ["prod"]),
        helper.make_node("ConstantOfShape", ["bev_shape"], ["zeros"],
                         value=helper.make_tensor("v", TensorProto.FLOAT, [1], [0.0])),
        helper.make_node("ScatterND", ["zeros", "cell_idx", "prod"], ["bev"], reduction="add"),
    ]
    g = helper.make_graph(nodes, "bev_pool", [
        helper.make_tensor_value_info("depth", TensorProto.FLOAT, [pixels * d_bins]),
        helper.make_tensor_value_info("context", TensorProto.FLOAT, [pixels, C]),
    ], [helper.make_tensor_value_info("bev", TensorProto.FLOAT, [256 * 256, C])], inits)
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 18)])
    m.ir_version = 9
    return m.SerializeToString(), len(kept)


def main():
    reps = int(sys.argv[1]) if len(sys.argv) > 1 else 7
    cells, pixels, d_bins = nuscenes_rig_cells()
    data, kept = model(cells, pixels, d_bins)
    rng = np.random.default_rng(1)
    for sid, spread in [("nuscenes", 3.0), ("nuscenes_dense", 0.3)]:
        logits = rng.normal(0, spread, (pixels, d_bins))
        e = np.exp(logits - logits.max(1, keepdims=True))
        depth = (e / e.sum(1, keepdims=True)).astype(np.float32).reshape(-1)
        feeds = {"depth": depth, "context": rng.normal(0, 1, (pixels, C)).astype(np.float32)}
        for threads in [1, 2]:
            t = time_session(data, feeds, threads, reps)
            print(json.dumps(dict(id=sid, variant="f32", threads=threads, median_ms=t * 1e3,
                                  gmacs=kept * C / t / 1e9)), flush=True)


if __name__ == "__main__":
    main()
