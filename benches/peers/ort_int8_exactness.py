"""Does ONNX Runtime's int8 conv on this CPU give the exact integer sums? One 1×1 QLinearConv
over 64 channels at the extremes (every product −128·255 or −127·255 for u8×s8; −128·−128 or
−128·−127 for s8×s8), unit scales and zero weight/input zero points, so that the int8 output
reads the sum divided by the output scale. Prints ORT's value next to the exact one.

On x86-64 CPUs without VNNI, MLAS runs u8×s8 on `vpmaddubsw`, whose i16 pair sums saturate
(255·128·2 > 2^15): ORT then returns about half the exact sum here. xalign's kernels are exact
on every path (`docs/performance.md`). Usage: `python3 benches/peers/ort_int8_exactness.py`."""
import numpy as np
import onnx
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper

C = 64


def qlinear_conv(x, w, x_type, y_scale, y_zero):
    np_x = np.uint8 if x_type == TensorProto.UINT8 else np.int8
    inits = [
        numpy_helper.from_array(w, "w"),
        numpy_helper.from_array(np.array(1.0, np.float32), "xs"),
        numpy_helper.from_array(np.array(0, np_x), "xz"),
        numpy_helper.from_array(np.ones(w.shape[0], np.float32), "ws"),
        numpy_helper.from_array(np.zeros(w.shape[0], np.int8), "wz"),
        numpy_helper.from_array(np.array(y_scale, np.float32), "ys"),
        numpy_helper.from_array(np.array(y_zero, np_x), "yz"),
    ]
    node = helper.make_node("QLinearConv", ["x", "xs", "xz", "w", "ws", "wz", "ys", "yz"], ["y"])
    graph = helper.make_graph(
        [node], "g", [helper.make_tensor_value_info("x", x_type, x.shape)],
        [helper.make_tensor_value_info("y", x_type, None)], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    s = ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])
    return s.run(None, {"x": x})[0]


def main():
    w = np.full((16, C, 1, 1), -128, np.int8)
    w[:, 1::2] = -127
    exact_w = w.astype(np.int64)[0, :, 0, 0]
    for name, x_type, x_val, y_scale, y_zero in [
        ("u8×s8", TensorProto.UINT8, 255, 20000.0, 128),
        ("s8×s8", TensorProto.INT8, -128, 20000.0, -128),
    ]:
        np_x = np.uint8 if x_type == TensorProto.UINT8 else np.int8
        x = np.full((1, C, 4, 4), x_val, np_x)
        exact = int((x_val * exact_w).sum())
        y = qlinear_conv(x, w, x_type, y_scale, y_zero)
        got = (int(y[0, 0, 0, 0]) - y_zero) * y_scale
        want = round(exact / y_scale)
        verdict = "exact" if int(y[0, 0, 0, 0]) - y_zero == max(-128, min(127, want)) else "NOT exact"
        print(f"{name}: ORT {got:.0f} (output {int(y[0, 0, 0, 0])}), exact sum {exact} "
              f"(output {want + y_zero}): {verdict}")


if __name__ == "__main__":
    main()
