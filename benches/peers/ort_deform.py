#!/usr/bin/env python3
"""Times ONNX Runtime's f32 DeformConv (modulated, 3×3, SAME padding, one offset group) on the
shapes of benches/benches/deform.rs (same IDs), with 1 and 2 intra-op threads. Prints one JSON
object per line: {"id", "variant", "threads", "median_ms", "gmacs"}."""
import json
import sys

import numpy as np
from onnx import TensorProto, helper
from ort_timing import time_session

SHAPES = [
    ("dcn3x3_32to16_16x16", (16, 16), 32, 16),
    ("dcn3x3_128to128_64x64", (64, 64), 128, 128),
    ("dcn3x3_336to256_128x128", (128, 128), 336, 256),
]


def model(hw, cin, cout):
    rng = np.random.default_rng(7)
    h, w = hw
    W = helper.make_tensor("W", TensorProto.FLOAT, [cout, cin, 3, 3],
                           rng.normal(0, 0.05, [cout, cin, 3, 3]).astype(np.float32).flatten())
    B = helper.make_tensor("B", TensorProto.FLOAT, [cout], np.zeros(cout, np.float32))
    node = helper.make_node("DeformConv", ["x", "W", "offset", "B", "mask"], ["y"], kernel_shape=[3, 3],
                            pads=[1, 1, 1, 1])
    g = helper.make_graph([node], "dcn", [
        helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, cin, h, w]),
        helper.make_tensor_value_info("offset", TensorProto.FLOAT, [1, 18, h, w]),
        helper.make_tensor_value_info("mask", TensorProto.FLOAT, [1, 9, h, w]),
    ], [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, cout, h, w])], [W, B])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 19)])
    m.ir_version = 9
    return m.SerializeToString()


def main():
    reps = int(sys.argv[1]) if len(sys.argv) > 1 else 7
    for sid, hw, cin, cout in SHAPES:
        h, w = hw
        macs = h * w * cout * 9 * cin
        rng = np.random.default_rng(1)
        feeds = {"x": rng.normal(0, 1, [1, cin, h, w]).astype(np.float32),
                 "offset": rng.uniform(-4, 4, [1, 18, h, w]).astype(np.float32),
                 "mask": rng.uniform(0, 1, [1, 9, h, w]).astype(np.float32)}
        data = model(hw, cin, cout)
        for threads in [1, 2]:
            t = time_session(data, feeds, threads, reps)
            print(json.dumps(dict(id=sid, variant="f32", threads=threads, median_ms=t * 1e3, gmacs=macs / t / 1e9)),
                  flush=True)


if __name__ == "__main__":
    main()
