#!/usr/bin/env python3
"""Generates int8 reference vectors with TensorFlow Lite's *reference* kernels.

Each case is a one-op model converted with full-integer quantization (per-channel weights,
int8 activations), run by `tf.lite.Interpreter(..., experimental_op_resolver_type=BUILTIN_REF)`
on random int8 inputs over the whole range. The op's options are read back from the flatbuffer
and its tensors (data, scales, zero points) from the interpreter, so the JSON describes exactly
what TFLite ran. `tests/tests/tflite_golden.rs` replays every file bit for bit.

    pip install -r requirements.txt
    python3 generate.py            # rewrites ./cases/*.json
"""
import json
import os
import sys

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
import numpy as np
import tensorflow as tf
from tensorflow.lite.python import schema_py_generated as fb

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "cases")
RNG = np.random.default_rng(20261214)

ACT = {0: "NONE", 1: "RELU", 2: "RELU_N1_TO_1", 3: "RELU6"}
PAD = {0: "SAME", 1: "VALID"}


def convert(fn, input_shapes, calib_lo=-1.0, calib_hi=3.0):
    specs = [tf.TensorSpec(s, tf.float32) for s in input_shapes]
    conc = tf.function(fn).get_concrete_function(*specs)

    def rep():
        for _ in range(16):
            yield [RNG.uniform(calib_lo, calib_hi, s).astype(np.float32) for s in input_shapes]

    conv = tf.lite.TFLiteConverter.from_concrete_functions([conc], tf.function(fn))
    conv.optimizations = [tf.lite.Optimize.DEFAULT]
    conv.representative_dataset = rep
    conv.target_spec.supported_ops = [tf.lite.OpsSet.TFLITE_BUILTINS_INT8]
    conv.inference_input_type = tf.int8
    conv.inference_output_type = tf.int8
    return conv.convert()


def op_options(model_bytes, op_index):
    m = fb.Model.GetRootAsModel(model_bytes, 0)
    sg = m.Subgraphs(0)
    op = sg.Operators(op_index)
    code = m.OperatorCodes(op.OpcodeIndex())
    builtin = max(code.BuiltinCode(), code.DeprecatedBuiltinCode())
    t = op.BuiltinOptions()
    o = {}
    B = fb.BuiltinOperator
    if builtin in (B.CONV_2D,):
        x = fb.Conv2DOptions(); x.Init(t.Bytes, t.Pos)
        o = dict(padding=PAD[x.Padding()], stride_h=x.StrideH(), stride_w=x.StrideW(),
                 dilation_h=x.DilationHFactor(), dilation_w=x.DilationWFactor(),
                 activation=ACT[x.FusedActivationFunction()])
    elif builtin == B.SOFTMAX:
        x = fb.SoftmaxOptions(); x.Init(t.Bytes, t.Pos)
        o = dict(beta=float(x.Beta()))
    elif builtin == B.DEPTHWISE_CONV_2D:
        x = fb.DepthwiseConv2DOptions(); x.Init(t.Bytes, t.Pos)
        o = dict(padding=PAD[x.Padding()], stride_h=x.StrideH(), stride_w=x.StrideW(),
                 dilation_h=x.DilationHFactor(), dilation_w=x.DilationWFactor(),
                 depth_multiplier=x.DepthMultiplier(), activation=ACT[x.FusedActivationFunction()])
    elif builtin == B.TRANSPOSE_CONV:
        x = fb.TransposeConvOptions(); x.Init(t.Bytes, t.Pos)
        o = dict(padding=PAD[x.Padding()], stride_h=x.StrideH(), stride_w=x.StrideW(),
                 activation=ACT[x.FusedActivationFunction()])
    elif builtin in (B.MAX_POOL_2D, B.AVERAGE_POOL_2D):
        x = fb.Pool2DOptions(); x.Init(t.Bytes, t.Pos)
        o = dict(padding=PAD[x.Padding()], stride_h=x.StrideH(), stride_w=x.StrideW(),
                 filter_h=x.FilterHeight(), filter_w=x.FilterWidth(),
                 activation=ACT[x.FusedActivationFunction()])
    elif builtin in (B.ADD, B.MUL):
        x = fb.AddOptions() if builtin == B.ADD else fb.MulOptions()
        x.Init(t.Bytes, t.Pos)
        o = dict(activation=ACT[x.FusedActivationFunction()])
    elif builtin == B.FULLY_CONNECTED:
        x = fb.FullyConnectedOptions(); x.Init(t.Bytes, t.Pos)
        o = dict(activation=ACT[x.FusedActivationFunction()])
    elif builtin in (B.RESIZE_BILINEAR, B.RESIZE_NEAREST_NEIGHBOR):
        x = fb.ResizeBilinearOptions() if builtin == B.RESIZE_BILINEAR else fb.ResizeNearestNeighborOptions()
        x.Init(t.Bytes, t.Pos)
        o = dict(align_corners=bool(x.AlignCorners()), half_pixel_centers=bool(x.HalfPixelCenters()))
    return o


def tensor_json(interp, idx):
    d = interp._get_tensor_details(idx, 0)
    q = d["quantization_parameters"]
    data = interp.get_tensor(idx)
    return dict(shape=[int(v) for v in data.shape], dtype=str(data.dtype),
                scales=[float(v) for v in q["scales"]],
                zero_points=[int(v) for v in q["zero_points"]],
                quantized_dimension=int(q["quantized_dimension"]),
                data=[int(v) for v in data.flatten()])


ROLES = {
    "CONV_2D": ["input", "filter", "bias"],
    "DEPTHWISE_CONV_2D": ["input", "filter", "bias"],
    "FULLY_CONNECTED": ["input", "filter", "bias"],
    "TRANSPOSE_CONV": ["output_shape", "filter", "input", "bias"],
    "ADD": ["input", "input2"],
    "MUL": ["input", "input2"],
    "MAX_POOL_2D": ["input"],
    "AVERAGE_POOL_2D": ["input"],
    "RESIZE_BILINEAR": ["input", "size"],
    "RESIZE_NEAREST_NEIGHBOR": ["input", "size"],
    "SOFTMAX": ["input"],
}


# Calibration ranges rotate over the cases so zero points cover the whole int8 range: mixed
# sign (zp near -64), symmetric (zp near 0), all positive (zp = -128), all negative (zp near 127).
CALIB = [(-1.0, 3.0), (-2.0, 2.0), (0.0, 6.0), (-6.0, -0.05), (-0.5, 8.0)]
_case_no = [0]


def run_case(name, want_op, fn, input_shapes, n_sets=2):
    lo, hi = CALIB[_case_no[0] % len(CALIB)]
    _case_no[0] += 1
    only = os.environ.get("GEN_ONLY")
    if only and not name.startswith(only):
        RNG.integers(0, 1)  # keep nothing else in step: the subset is for iterating, not committing
        return
    model = convert(fn, input_shapes, lo, hi)
    interp = tf.lite.Interpreter(model_content=model,
                                 experimental_op_resolver_type=tf.lite.experimental.OpResolverType.BUILTIN_REF,
                                 experimental_preserve_all_tensors=True)
    interp.allocate_tensors()
    ops = interp._get_ops_details()
    names = [o["op_name"] for o in ops]
    if want_op not in names:
        raise SystemExit(f"{name}: converter produced {names}, not {want_op}")
    k = names.index(want_op)
    op = ops[k]
    opts = op_options(model, op["index"])
    sets = []
    for _ in range(n_sets):
        for det in interp.get_input_details():
            x = RNG.integers(-128, 128, size=det["shape"], dtype=np.int8)
            interp.set_tensor(det["index"], x)
        interp.invoke()
        tensors = {}
        for role, idx in zip(ROLES[want_op], op["inputs"]):
            if idx >= 0:
                tensors[role] = tensor_json(interp, idx)
        tensors["output"] = tensor_json(interp, op["outputs"][0])
        sets.append(tensors)
    case = dict(name=name, op=want_op, calibration=[lo, hi], options=opts, other_ops=[n for n in names if n != want_op],
                generator=f"tensorflow {tf.__version__} BUILTIN_REF", sets=sets)
    with open(os.path.join(OUT, name + ".json"), "w") as f:
        json.dump(case, f, separators=(",", ":"))
    print(f"{name}: {want_op} {opts}")


def w(*shape, scale=0.3):
    return tf.constant(RNG.normal(0, scale, shape).astype(np.float32))


def conv(kh, kw, cin, cout, stride=1, dil=1, padding="SAME", act=None):
    wt, b = w(kh, kw, cin, cout), w(cout, scale=0.5)
    def f(x):
        y = tf.nn.conv2d(x, wt, strides=[1, stride, stride, 1], padding=padding, dilations=[1, dil, dil, 1]) + b
        return act(y) if act else y
    return f


def dwconv(kh, kw, cin, mult, stride=1, dil=1, padding="SAME", act=None):
    wt, b = w(kh, kw, cin, mult), w(cin * mult, scale=0.5)
    def f(x):
        y = tf.nn.depthwise_conv2d(x, wt, strides=[1, stride, stride, 1], padding=padding, dilations=[dil, dil]) + b
        return act(y) if act else y
    return f


def fc(din, dout, act=None):
    wt, b = w(din, dout), w(dout, scale=0.5)
    def f(x):
        y = tf.matmul(x, wt) + b
        return act(y) if act else y
    return f


def tconv(kh, kw, cin, cout, out_hw, batch=1, stride=2, padding="SAME", act=None):
    wt, b = w(kh, kw, cout, cin), w(cout, scale=0.5)
    def f(x):
        y = tf.nn.conv2d_transpose(x, wt, output_shape=[batch, out_hw[0], out_hw[1], cout], strides=[1, stride, stride, 1], padding=padding) + b
        return act(y) if act else y
    return f


def main():
    os.makedirs(OUT, exist_ok=True)
    relu, relu6 = tf.nn.relu, tf.nn.relu6
    run_case("conv_3x3_same_relu", "CONV_2D", conv(3, 3, 5, 7, act=relu), [(1, 9, 11, 5)])
    run_case("conv_3x3_valid_stride2", "CONV_2D", conv(3, 3, 4, 6, stride=2, padding="VALID"), [(1, 10, 9, 4)])
    run_case("conv_3x3_dilation2_same", "CONV_2D", conv(3, 3, 3, 8, dil=2), [(1, 12, 12, 3)])
    run_case("conv_1x5_same_relu6", "CONV_2D", conv(1, 5, 8, 3, act=relu6), [(1, 6, 13, 8)])
    run_case("conv_3x3_stride2_same_batch2", "CONV_2D", conv(3, 3, 3, 16, stride=2), [(2, 7, 7, 3)])
    run_case("conv_5x5_stride3_valid", "CONV_2D", conv(5, 5, 6, 4, stride=3, padding="VALID"), [(1, 17, 15, 6)])
    run_case("conv_1x1_odd_channels", "CONV_2D", conv(1, 1, 20, 33), [(1, 5, 5, 20)])
    run_case("conv_3x3_deep_67ch", "CONV_2D", conv(3, 3, 67, 9, act=relu), [(1, 6, 7, 67)])
    run_case("depthwise_3x3_m1_same", "DEPTHWISE_CONV_2D", dwconv(3, 3, 17, 1), [(1, 9, 9, 17)])
    run_case("depthwise_3x3_m2_stride2_valid", "DEPTHWISE_CONV_2D", dwconv(3, 3, 5, 2, stride=2, padding="VALID"), [(1, 10, 11, 5)])
    run_case("depthwise_3x3_m3_dilation2_relu6", "DEPTHWISE_CONV_2D", dwconv(3, 3, 3, 3, dil=2, act=relu6), [(1, 12, 12, 3)])
    run_case("depthwise_5x5_m1_stride2_same_batch2", "DEPTHWISE_CONV_2D", dwconv(5, 5, 24, 1, stride=2), [(2, 9, 8, 24)])
    run_case("fully_connected_relu", "FULLY_CONNECTED", fc(40, 10, act=relu), [(3, 40)])
    run_case("fully_connected_67_19", "FULLY_CONNECTED", fc(67, 19), [(1, 67)])
    run_case("transpose_conv_3x3_stride2_same", "TRANSPOSE_CONV", tconv(3, 3, 8, 6, (10, 10)), [(1, 5, 5, 8)])
    run_case("transpose_conv_4x4_stride2_valid", "TRANSPOSE_CONV", tconv(4, 4, 3, 5, (10, 14), padding="VALID"), [(1, 4, 6, 3)])
    run_case("transpose_conv_3x3_stride1_same", "TRANSPOSE_CONV", tconv(3, 3, 4, 4, (6, 7), stride=1), [(1, 6, 7, 4)])
    run_case("transpose_conv_2x2_stride2_odd_out", "TRANSPOSE_CONV", tconv(3, 3, 5, 3, (9, 11)), [(1, 5, 6, 5)])
    run_case("add_same_shape", "ADD", lambda a, b: a + b, [(1, 4, 5, 6), (1, 4, 5, 6)])
    run_case("add_broadcast_channels_relu", "ADD", lambda a, b: tf.nn.relu(a + 2.0 * b), [(1, 4, 5, 19), (1, 1, 1, 19)])
    run_case("add_broadcast_spatial", "ADD", lambda a, b: a + b, [(2, 3, 4, 5), (2, 3, 1, 1)])
    run_case("mul_same_shape", "MUL", lambda a, b: a * b, [(1, 3, 7, 9), (1, 3, 7, 9)])
    run_case("mul_broadcast_channels", "MUL", lambda a, b: a * b, [(1, 5, 4, 21), (1, 1, 1, 21)])
    run_case("max_pool_2x2_stride2_valid", "MAX_POOL_2D", lambda x: tf.nn.max_pool2d(x, 2, 2, "VALID"), [(1, 8, 9, 19)])
    run_case("max_pool_3x3_stride2_same", "MAX_POOL_2D", lambda x: tf.nn.max_pool2d(x, 3, 2, "SAME"), [(2, 7, 9, 5)])
    run_case("avg_pool_3x3_stride1_same", "AVERAGE_POOL_2D", lambda x: tf.nn.avg_pool2d(x, 3, 1, "SAME"), [(1, 6, 7, 17)])
    run_case("avg_pool_2x2_stride2_valid", "AVERAGE_POOL_2D", lambda x: tf.nn.avg_pool2d(x, 2, 2, "VALID"), [(1, 9, 8, 8)])
    # Softmax over the last axis: short, odd and long rows; the calibration rotation gives input
    # scales from 0.016 to 0.06 per step, so some rows reach diff_min and some do not.
    run_case("softmax_10", "SOFTMAX", lambda x: tf.nn.softmax(x), [(1, 10)])
    run_case("softmax_3x7x33", "SOFTMAX", lambda x: tf.nn.softmax(x), [(3, 7, 33)])
    run_case("softmax_4x256", "SOFTMAX", lambda x: tf.nn.softmax(x), [(4, 256)])
    run_case("softmax_2x1001", "SOFTMAX", lambda x: tf.nn.softmax(x), [(2, 1001)])
    for ac, hp, tag in [(False, False, "asymmetric"), (False, True, "half_pixel"), (True, False, "align_corners")]:
        run_case(f"resize_bilinear_up_{tag}", "RESIZE_BILINEAR",
                 lambda x, ac=ac, hp=hp: tf.compat.v1.image.resize_bilinear(x, [11, 14], align_corners=ac, half_pixel_centers=hp), [(1, 4, 5, 9)])
        run_case(f"resize_bilinear_down_{tag}", "RESIZE_BILINEAR",
                 lambda x, ac=ac, hp=hp: tf.compat.v1.image.resize_bilinear(x, [5, 3], align_corners=ac, half_pixel_centers=hp), [(1, 9, 8, 3)])
        run_case(f"resize_nearest_up_{tag}", "RESIZE_NEAREST_NEIGHBOR",
                 lambda x, ac=ac, hp=hp: tf.compat.v1.image.resize_nearest_neighbor(x, [9, 13], align_corners=ac, half_pixel_centers=hp), [(1, 4, 5, 6)])
        run_case(f"resize_nearest_down_{tag}", "RESIZE_NEAREST_NEIGHBOR",
                 lambda x, ac=ac, hp=hp: tf.compat.v1.image.resize_nearest_neighbor(x, [3, 4], align_corners=ac, half_pixel_centers=hp), [(1, 7, 9, 5)])


if __name__ == "__main__":
    sys.exit(main())
