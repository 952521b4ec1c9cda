#!/usr/bin/env python3
"""Times ONNX Runtime on the conv shapes of benches/benches/conv.rs (same IDs).

For each shape: f32 Conv, QLinearConv with s8 activations x s8 per-channel weights (TFLite's
signed scheme, which xalign uses) and with u8 activations x s8 weights (ORT's fast VNNI path),
each with 1 and 2 intra-op threads. Prints one JSON object per line:
{"id", "variant", "threads", "median_ms", "gmacs"}.
"""
import json
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper
from ort_timing import time_session

# (id, input hw, cin, cout, kernel, groups, stride); SAME padding k // 2.
SHAPES = [
    ("3x3_48to48_100x100", (100, 100), 48, 48, 3, 1, 1),
    ("3x3_24to24_48x88", (48, 88), 24, 24, 3, 1, 1),
    ("3x3_64to48_100x100", (100, 100), 64, 48, 3, 1, 1),
    ("3x3_32to32_100x100", (100, 100), 32, 32, 3, 1, 1),
    ("3x3s2_3to24_96x176", (96, 176), 3, 24, 3, 1, 2),
    ("3x3_64to64_64x176", (64, 176), 64, 64, 3, 1, 1),
    ("1x1_256to256_128x128", (128, 128), 256, 256, 1, 1, 1),
    ("1x1_112to48_100x100", (100, 100), 112, 48, 1, 1, 1),
    ("1x1_48to6_100x100", (100, 100), 48, 6, 1, 1, 1),
    ("dw3x3_256_128x128", (128, 128), 256, 256, 3, 256, 1),
    ("3x3_336to256_128x128", (128, 128), 336, 256, 3, 1, 1),
]


def out_hw(hw, k, stride):
    return tuple((n + 2 * (k // 2) - k) // stride + 1 for n in hw)


def model(variant, hw, cin, cout, k, groups, stride):
    rng = np.random.default_rng(7)
    h, w = hw
    oh, ow = out_hw(hw, k, stride)
    pads = [k // 2] * 4
    attrs = dict(kernel_shape=[k, k], pads=pads, group=groups, strides=[stride, stride])
    wshape = [cout, cin // groups, k, k]
    if variant == "f32":
        W = helper.make_tensor("W", TensorProto.FLOAT, wshape, rng.normal(0, 0.1, wshape).astype(np.float32).flatten())
        B = helper.make_tensor("B", TensorProto.FLOAT, [cout], np.zeros(cout, np.float32))
        node = helper.make_node("Conv", ["x", "W", "B"], ["y"], **attrs)
        xt = TensorProto.FLOAT
        inits = [W, B]
    else:
        act = TensorProto.INT8 if variant == "s8s8" else TensorProto.UINT8
        zp = 5 if variant == "s8s8" else 133
        W = helper.make_tensor("W", TensorProto.INT8, wshape, rng.integers(-127, 128, wshape).astype(np.int8).flatten())
        inits = [
            W,
            helper.make_tensor("xs", TensorProto.FLOAT, [], [0.02]),
            helper.make_tensor("xz", act, [], [zp]),
            helper.make_tensor("ws", TensorProto.FLOAT, [cout], np.full(cout, 0.003, np.float32)),
            helper.make_tensor("wz", TensorProto.INT8, [cout], np.zeros(cout, np.int8)),
            helper.make_tensor("ys", TensorProto.FLOAT, [], [0.05]),
            helper.make_tensor("yz", act, [], [zp]),
            helper.make_tensor("B", TensorProto.INT32, [cout], np.zeros(cout, np.int32)),
        ]
        node = helper.make_node("QLinearConv", ["x", "xs", "xz", "W", "ws", "wz", "ys", "yz", "B"], ["y"], **attrs)
        xt = act
    g = helper.make_graph([node], "conv", [helper.make_tensor_value_info("x", xt, [1, cin, h, w])],
                          [helper.make_tensor_value_info("y", xt, [1, cout, oh, ow])], inits)
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    return m.SerializeToString(), xt


def feeds_for(xt, shape):
    rng = np.random.default_rng(1)
    if xt == TensorProto.FLOAT:
        x = rng.normal(0, 1, shape).astype(np.float32)
    elif xt == TensorProto.INT8:
        x = rng.integers(-128, 128, shape).astype(np.int8)
    else:
        x = rng.integers(0, 256, shape).astype(np.uint8)
    return {"x": x}


def main():
    reps = int(sys.argv[1]) if len(sys.argv) > 1 else 11
    for sid, hw, cin, cout, k, groups, stride in SHAPES:
        oh, ow = out_hw(hw, k, stride)
        macs = oh * ow * cout * k * k * (cin // groups)
        for variant in ["f32", "s8s8", "u8s8"]:
            data, xt = model(variant, hw, cin, cout, k, groups, stride)
            for threads in [1, 2]:
                t = time_session(data, feeds_for(xt, [1, cin, hw[0], hw[1]]), threads, reps)
                print(json.dumps(dict(id=sid, variant=variant, threads=threads, median_ms=t * 1e3, gmacs=macs / t / 1e9)), flush=True)


if __name__ == "__main__":
    main()
