#!/usr/bin/env python3
"""Times ONNX Runtime's f32 scaled dot-product attention (MatMul → Mul → Softmax → MatMul, as
PyTorch exports it) on the shapes of benches/benches/attention.rs (same IDs), 1 and 2 threads.
Prints one JSON object per line: {"id", "variant", "threads", "median_ms", "gmacs"}; MACs count
both matmuls (2·heads·N²·dh)."""
import json
import sys

import numpy as np
from onnx import TensorProto, helper
from ort_timing import time_session

SHAPES = [
    ("attn_64tok_8x4", 64, 8, 4),
    ("attn_625tok_4x16", 625, 4, 16),
    ("attn_4096tok_8x32", 4096, 8, 32),
]


def model(n, heads, dh):
    t = lambda name: helper.make_tensor_value_info(name, TensorProto.FLOAT, [1, heads, n, dh])
    scale = helper.make_tensor("scale", TensorProto.FLOAT, [], [1.0 / np.sqrt(dh)])
    nodes = [
        helper.make_node("Transpose", ["k"], ["kt"], perm=[0, 1, 3, 2]),
        helper.make_node("MatMul", ["q", "kt"], ["s"]),
        helper.make_node("Mul", ["s", "scale"], ["ss"]),
        helper.make_node("Softmax", ["ss"], ["p"], axis=-1),
        helper.make_node("MatMul", ["p", "v"], ["o"]),
    ]
    g = helper.make_graph(nodes, "attn", [t("q"), t("k"), t("v")], [t("o")], [scale])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    return m.SerializeToString()


def main():
    reps = int(sys.argv[1]) if len(sys.argv) > 1 else 7
    for sid, n, heads, dh in SHAPES:
        macs = 2 * heads * n * n * dh
        rng = np.random.default_rng(1)
        feeds = {k: rng.normal(0, 1, [1, heads, n, dh]).astype(np.float32) for k in "qkv"}
        data = model(n, heads, dh)
        for threads in [1, 2]:
            t = time_session(data, feeds, threads, reps)
            print(json.dumps(dict(id=sid, variant="f32", threads=threads, median_ms=t * 1e3, gmacs=macs / t / 1e9)),
                  flush=True)


if __name__ == "__main__":
    main()
