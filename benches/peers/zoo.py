#!/usr/bin/env python3
"""The model-zoo table: public camera backbones from timm, random-initialised (no weight
download), exported with both PyTorch exporters and compiled to int8 by `xalign onnx-test
--int8`, side by side with ONNX Runtime on the same files.

Per model and exporter: whether xalign compiles it (or the first refused node and why), its int8
SQNR against PyTorch f32, ORT static PTQ's SQNR on the same calibration inputs (QDQ, per-channel,
`ptq_sqnr.py`'s settings), and the latency on one thread of xalign int8 (`invoke` alone), ORT f32
and ORT int8 (median of `--runs` runs each).

    pip install -r benches/peers/requirements.txt timm
    cargo build --release -p xalign-cli
    python3 benches/peers/zoo.py                       # every model below, 96 x 96 inputs
    python3 benches/peers/zoo.py --models resnet18 --size 128 --keep target/zoo

Each case folder (model.onnx, test_data_set_N in the ONNX backend-test layout) is written under
`--keep` (default: a temporary folder), so a refused one can be replayed with `xalign onnx-test`.
The calibration and test inputs are the same `--sets` smooth random images (xalign's
`onnx-test --int8` rule: calibrate on every data set, report the worst)."""
import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import ptq_sqnr  # noqa: E402  (the same ORT PTQ and SQNR)

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

# timm names; the families the X-Align paper and BEVFusion use or compare with.
MODELS = [
    "resnet18",
    "mobilenetv3_small_100",
    "efficientnet_b0",
    "regnetx_002",
    "convnext_atto",
    "edgenext_xx_small",
    "mobilevitv2_050",
    "hrnet_w18_small",
    "swin_tiny_patch4_window7_224",
    "resnet50",
]
# Models whose input size is fixed by their windows.
FIXED_SIZE = {"swin_tiny_patch4_window7_224": 224}


def export_case(name, exporter, size, sets, path):
    """Writes `path`/model.onnx and test_data_set_k; returns None or the export error."""
    import numpy as np
    import timm
    import torch
    import torch.nn.functional as F
    from onnx import numpy_helper

    torch.manual_seed(0)
    model = timm.create_model(name, pretrained=False, num_classes=10).eval()
    rng = np.random.default_rng(sum(map(ord, name)))
    s = FIXED_SIZE.get(name, size)

    def image():
        x = torch.tensor(rng.normal(0, 1, (1, 3, s, s)), dtype=torch.float32)
        return F.avg_pool2d(x, 5, stride=1, padding=2) * 2.0

    shutil.rmtree(path, ignore_errors=True)
    os.makedirs(path)
    x0 = image()
    onnx_path = os.path.join(path, "model.onnx")
    try:
        with torch.no_grad():
            if exporter == "dynamo":
                torch.onnx.export(model, (x0,), onnx_path, dynamo=True, opset_version=19,
                                  input_names=["x"], output_names=["y"], external_data=False)
            else:
                torch.onnx.export(model, (x0,), onnx_path, dynamo=False, opset_version=17,
                                  input_names=["x"], output_names=["y"])
    except Exception as e:  # the exporter refuses the model: a row saying so
        return f"export failed: {type(e).__name__}: {str(e).splitlines()[0][:70]}"
    for k in range(sets):
        d = os.path.join(path, f"test_data_set_{k}")
        os.makedirs(d)
        x = image()
        with torch.no_grad():
            y = model(x)
        open(os.path.join(d, "input_0.pb"), "wb").write(numpy_helper.from_array(x.numpy(), "x").SerializeToString())
        open(os.path.join(d, "output_0.pb"), "wb").write(numpy_helper.from_array(y.numpy(), "y").SerializeToString())
    return None


def ort_latency(model_path, feed, runs):
    import onnxruntime as ort
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    sess = ort.InferenceSession(model_path, so, providers=["CPUExecutionProvider"])
    sess.run(None, feed)
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        sess.run(None, feed)
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def ort_int8_latency(case, feed, runs):
    """ORT int8 (QDQ) latency; quantizes again (ptq_sqnr keeps no file)."""
    import onnxruntime  # noqa: F401
    from onnxruntime.quantization import CalibrationDataReader, CalibrationMethod, QuantFormat, QuantType, quantize_static

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.it = iter([feed])

        def get_next(self):
            return next(self.it, None)

    q = os.path.join(case, "model.int8.onnx")
    quantize_static(os.path.join(case, "model.onnx"), q, Reader(), quant_format=QuantFormat.QDQ, per_channel=True,
                    activation_type=QuantType.QInt8, weight_type=QuantType.QInt8,
                    calibrate_method=CalibrationMethod.MinMax)
    try:
        return ort_latency(q, feed, runs)
    finally:
        os.remove(q)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", default=",".join(MODELS))
    ap.add_argument("--exporters", default="dynamo,legacy")
    ap.add_argument("--size", type=int, default=96)
    ap.add_argument("--sets", type=int, default=4)
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--keep", help="write the cases here instead of a temporary folder")
    ap.add_argument("--xalign", default=os.path.join(ROOT, "target", "release", "xalign"))
    args = ap.parse_args()
    root = args.keep or tempfile.mkdtemp(prefix="xalign-zoo-")
    print(f"| model | exporter | xalign int8 | xalign SQNR dB | ORT PTQ SQNR dB | xalign int8 ms | ORT f32 ms | ORT int8 ms |")
    print("|---|---|---|---|---|---|---|---|")
    compiled = 0
    for name in args.models.split(","):
        for exporter in args.exporters.split(","):
            case = os.path.join(root, f"{name}-{exporter}")
            why = export_case(name, exporter, args.size, args.sets, case)
            if why:
                print(f"| {name} | {exporter} | {why} | – | – | – | – | – |", flush=True)
                continue
            out = subprocess.run([args.xalign, "onnx-test", "--int8", "--min-sqnr=-1000", case],
                                 capture_output=True, text=True).stdout
            line = next((l for l in out.splitlines() if l.split()[:2][-1:] == [os.path.basename(case)]), "")
            parts = line.split()
            status = parts[0] if parts else "?"
            ours_db = ours_ms = "–"
            if status == "PASS":
                compiled += 1
                ours_db = parts[parts.index("SQNR") + 1]
                ours_ms = parts[parts.index("invoke") + 1]
                verdict = "compiles"
            else:
                verdict = " ".join(parts[2:])[:110].replace("|", "/") or out.strip()[:110]
            theirs, ort_why = ptq_sqnr.ort_ptq(case)
            feed = {"x": ptq_sqnr.read_pb(os.path.join(case, "test_data_set_0", "input_0.pb"))}
            f32_ms = ort_latency(os.path.join(case, "model.onnx"), feed, args.runs)
            try:
                i8_ms = f"{ort_int8_latency(case, feed, args.runs):.2f}"
            except Exception as e:
                i8_ms = f"failed ({type(e).__name__})"
            theirs = f"{theirs:.1f}" if theirs is not None else f"failed ({ort_why[:40]})"
            print(f"| {name} | {exporter} | {verdict} | {ours_db} | {theirs} | {ours_ms} | {f32_ms:.2f} | {i8_ms} |",
                  flush=True)
    print(f"\n{compiled} model/exporter pairs compile; cases under {root}")


if __name__ == "__main__":
    main()
