#!/usr/bin/env python3
"""The whole reference model, one frame at a time: xalign int8 (the core interpreter, `xalign
run`) against ONNX Runtime on exactly the same ONNX segments (camera.onnx + bev.onnx, f32 and
int8 QDQ from `quantize_static`, per channel), with the view transform and the pillars that ORT
has no op for done in numpy between them. Latency (median over frames) and peak RSS
(`/usr/bin/time -v`, each engine in its own process), in one run.

    pip install -r benches/peers/requirements.txt torch pillow   # torch: the LSS view transform between the segments
    cargo build --release -p xalign-cli
    python3 benches/peers/ort_whole_model.py --model-dir weights/all --frames 10 --threads 1

Ratios > 1 mean xalign is faster / smaller."""
import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "weights"))


def pfn_numpy(model_dir):
    """The PFN (Gemm 9 -> C + Relu) in numpy: the exported file has a fixed point count."""
    import numpy as np
    import onnx
    from onnx import numpy_helper
    g = onnx.load(os.path.join(model_dir, "pillar_net.onnx")).graph
    init = {t.name: numpy_helper.to_array(t) for t in g.initializer}
    gemm = g.node[0]
    w = init[gemm.input[1]]
    trans_b = any(a.name == "transB" and a.i == 1 for a in gemm.attribute)
    w = w if trans_b else w.T
    b = init[gemm.input[2]] if len(gemm.input) > 2 else np.zeros(w.shape[0], np.float32)
    return lambda f: np.maximum(f @ w.T + b, 0.0).astype(np.float32)


def frames_of(d):
    return sorted(os.path.join(d, f) for f in os.listdir(d) if f.startswith("frame_"))


def worker(args):
    """Runs one ORT variant over the frames, prints JSON with per-frame times."""
    import numpy as np
    import onnxruntime as ort
    import data as D

    so = ort.SessionOptions()
    so.intra_op_num_threads = args.threads
    so.inter_op_num_threads = 1
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    suffix = "" if args.worker == "f32" else ".int8"
    cam = ort.InferenceSession(os.path.join(args.qdir, "camera.onnx" + suffix), so, providers=["CPUExecutionProvider"])
    bev = ort.InferenceSession(os.path.join(args.qdir, "bev.onnx" + suffix), so, providers=["CPUExecutionProvider"])
    frames = frames_of(args.frames_dir)
    calib = D.load_calib(frames[0])
    cells = D.frustum_cells(calib)
    import torch  # the numpy/torch glue the view transform and pillars need (not ORT ops)
    from model import lss
    pfn = pfn_numpy(args.model_dir)
    times, ort_times = [], []
    for f in frames:
        images = D.normalize(D.load_images(f, calib))
        sweep = open(os.path.join(f, "lidar.bin"), "rb").read()
        t0 = time.perf_counter()
        depth, context = cam.run(None, {"images": images})
        t1 = time.perf_counter()
        cam_bev = lss(torch.from_numpy(depth), torch.from_numpy(context), torch.from_numpy(cells), 100, 100).numpy()
        feats, cell = D.pillarize(sweep)
        y = pfn(feats)
        canvas = np.zeros((100 * 100, y.shape[1]), np.float32)
        np.maximum.at(canvas, cell, y)
        lidar_bev = canvas.T.reshape(1, -1, 100, 100).copy()
        t2 = time.perf_counter()
        bev.run(None, {"camera_bev": cam_bev.astype(np.float32), "lidar_bev": lidar_bev})
        t3 = time.perf_counter()
        times.append(t3 - t0)
        ort_times.append((t1 - t0) + (t3 - t2))
    print(json.dumps({"total_ms": [t * 1e3 for t in times], "ort_ms": [t * 1e3 for t in ort_times]}))


def quantize(model_dir, qdir, frames_dir):
    """QDQ per-channel int8 copies of the two segments, calibrated on the first frames."""
    import numpy as np
    import torch
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    import data as D
    from model import lss
    import onnxruntime as ort

    frames = frames_of(frames_dir)[:4]
    calib = D.load_calib(frames[0])
    cells = torch.from_numpy(D.frustum_cells(calib))
    cam = ort.InferenceSession(os.path.join(model_dir, "camera.onnx"), providers=["CPUExecutionProvider"])
    pfn = pfn_numpy(model_dir)
    cam_in, bev_in = [], []
    for f in frames:
        images = D.normalize(D.load_images(f, calib))
        depth, context = cam.run(None, {"images": images})
        cb = lss(torch.from_numpy(depth), torch.from_numpy(context), cells, 100, 100).numpy()
        feats, cell = D.pillarize(open(os.path.join(f, "lidar.bin"), "rb").read())
        y = pfn(feats)
        canvas = np.zeros((100 * 100, y.shape[1]), np.float32)
        np.maximum.at(canvas, cell, y)
        cam_in.append({"images": images})
        bev_in.append({"camera_bev": cb.astype(np.float32), "lidar_bev": canvas.T.reshape(1, -1, 100, 100).copy()})

    class Reader(CalibrationDataReader):
        def __init__(self, items):
            self.it = iter(items)

        def get_next(self):
            return next(self.it, None)

    for name, items in (("camera.onnx", cam_in), ("bev.onnx", bev_in)):
        quantize_static(os.path.join(model_dir, name), os.path.join(qdir, name + ".int8"), Reader(items),
                        quant_format=QuantFormat.QDQ, per_channel=True, activation_type=QuantType.QInt8,
                        weight_type=QuantType.QInt8)
    for name in ("camera.onnx", "bev.onnx"):
        os.symlink(os.path.abspath(os.path.join(model_dir, name)), os.path.join(qdir, name))


def timed(cmd):
    """Runs `cmd` under /usr/bin/time -v: (stdout, peak RSS in MiB)."""
    p = subprocess.run(["/usr/bin/time", "-v"] + cmd, capture_output=True, text=True, check=True)
    rss = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", p.stderr).group(1)) / 1024
    return p.stdout, rss


def median(v):
    s = sorted(v)
    n = len(s)
    return s[n // 2] if n % 2 else (s[n // 2 - 1] + s[n // 2]) / 2


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--model-dir", default=os.path.join(ROOT, "weights", "all"))
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--worker", default=None)
    ap.add_argument("--frames-dir", default=None)
    ap.add_argument("--qdir", default=None)
    ap.add_argument("--xalign", default=os.path.join(ROOT, "target", "release", "xalign"),
                    help="the xalign binary (e.g. target/native/release/xalign for a -C target-cpu=native build)")
    a = ap.parse_args()
    if a.worker:
        return worker(a)
    print_rows(measure(a.model_dir, a.frames, a.threads, a.xalign), a.model_dir, a.frames, a.threads)


def print_rows(rows, model_dir, frames, threads):
    """`measure`'s rows as a table; the ratios are against xalign's row (speed: engine time / xalign
    time, RSS: xalign / engine)."""
    ours = rows["xalign int8 (whole frame)"]
    print(f"whole model {os.path.basename(model_dir)}, {frames} frames, medians; ORT threads {threads}")
    print(f"{'engine':<28} {'frame ms':>9} {'ORT segs ms':>12} {'peak RSS MiB':>13} {'speed ratio':>12} {'RSS ratio':>10}")
    for k, (t, seg, rss) in rows.items():
        ratio = t / ours[0]
        print(f"{k:<28} {t:>9.1f} {('-' if seg is None else f'{seg:.1f}'):>12} {rss:>13.0f} {ratio:>11.2f}x {ours[2] / rss:>9.2f}x")


def measure(model_dir, frames, threads, xalign):
    """One run of both engines: {engine: (frame ms, ORT-segments ms or None, peak RSS MiB)}, medians over
    `frames` synthesized frames; the keys are "xalign int8 (whole frame)", "ORT f32 {threads}T" and
    "ORT int8 {threads}T"."""
    tmp = tempfile.mkdtemp(prefix="xalign-whole-")
    fdir, qdir, out = os.path.join(tmp, "frames"), os.path.join(tmp, "q"), os.path.join(tmp, "out")
    os.makedirs(qdir)
    subprocess.run([xalign, "synth", "--out", fdir, "--frames", str(frames), "--seed", "99"], check=True,
                   stdout=subprocess.DEVNULL)
    quantize(model_dir, qdir, fdir)
    rows = {}
    _, rss = timed([xalign, "run", "--model", os.path.join(model_dir, "model.xam"), fdir, "--out", out])
    ms = [json.loads(l)["timing_ms"]["invoke"] for l in open(os.path.join(out, "results.jsonl"))]
    rows["xalign int8 (whole frame)"] = (median(ms), None, rss)
    for variant in ("f32", "int8"):
        o, rss = timed([sys.executable, __file__, "--worker", variant, "--model-dir", model_dir, "--frames-dir", fdir,
                        "--qdir", qdir, "--threads", str(threads)])
        r = json.loads(o.strip().splitlines()[-1])
        rows[f"ORT {variant} {threads}T"] = (median(r["total_ms"]), median(r["ort_ms"]), rss)
    return rows


if __name__ == "__main__":
    main()
