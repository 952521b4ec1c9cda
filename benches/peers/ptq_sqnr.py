#!/usr/bin/env python3
"""int8 accuracy side by side: `xalign onnx-test --int8` against ONNX Runtime's static
post-training quantization on the same ONNX test cases, the same calibration inputs and the same
measure.

Each case is a folder with model.onnx and test_data_set_N/{input_k,output_k}.pb (the ONNX
backend-test layout). Both engines calibrate on every data set of the case (xalign's rule in
`onnx-test --int8`); ORT runs `quantize_static` with QDQ, per-channel int8 weights, int8
activations and min/max calibration (its defaults otherwise). SQNR is
10·log10(Σ want² / Σ (want − got)²) against the case's expected f32 outputs, the lowest over
outputs and data sets, as xalign prints it.

    pip install -r benches/peers/requirements.txt
    cargo build --release -p xalign-cli
    python3 benches/peers/ptq_sqnr.py tests/golden/xam tests/golden/onnx/cases

Prints one row per case: xalign's status and SQNR, ORT's SQNR, and the difference (xalign − ORT,
dB; > 0: xalign is the more exact). The note says where the case holds a DeformConv, which
ORT has no int8 kernel for and runs in f32 between dequantized inputs, its output unquantized:
there ORT's column is a mixed int8/f32 model, where xalign's is int8 throughout."""
import argparse
import glob
import os
import re
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def cases_under(paths):
    out = []
    for p in paths:
        if os.path.isfile(os.path.join(p, "model.onnx")):
            out.append(p)
        else:
            out += sorted(os.path.dirname(m) for m in glob.glob(os.path.join(p, "*", "model.onnx")))
    return out


def data_sets(case):
    k, out = 0, []
    while os.path.isdir(os.path.join(case, f"test_data_set_{k}")):
        out.append(os.path.join(case, f"test_data_set_{k}"))
        k += 1
    return out


def read_pb(path):
    import onnx
    from onnx import numpy_helper
    t = onnx.TensorProto()
    t.ParseFromString(open(path, "rb").read())
    return numpy_helper.to_array(t)


def sqnr_db(want, got):
    import numpy as np
    want = want.astype(np.float64).ravel()
    got = got.astype(np.float64).ravel()
    noise = float(((want - got) ** 2).sum())
    return float("inf") if noise == 0.0 else 10.0 * np.log10(float((want ** 2).sum()) / noise)


def ort_ptq(case):
    """ORT's QDQ int8 SQNR on `case`, or the reason it could not run."""
    import onnx
    import onnxruntime as ort
    from onnxruntime.quantization import CalibrationDataReader, CalibrationMethod, QuantFormat, QuantType, quantize_static

    model = os.path.join(case, "model.onnx")
    names = [i.name for i in onnx.load(model).graph.input]
    sets = data_sets(case)
    feeds = []
    for s in sets:
        inputs = sorted(glob.glob(os.path.join(s, "input_*.pb")), key=lambda p: int(re.findall(r"\d+", os.path.basename(p))[0]))
        feeds.append({n: read_pb(p) for n, p in zip(names, inputs)})

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.it = iter(feeds)

        def get_next(self):
            return next(self.it, None)

    with tempfile.TemporaryDirectory() as tmp:
        q = os.path.join(tmp, "model.int8.onnx")
        try:
            quantize_static(model, q, Reader(), quant_format=QuantFormat.QDQ, per_channel=True,
                            activation_type=QuantType.QInt8, weight_type=QuantType.QInt8,
                            calibrate_method=CalibrationMethod.MinMax)
            sess = ort.InferenceSession(q, providers=["CPUExecutionProvider"])
        except Exception as e:  # ORT refuses the graph: say why, keep the other rows
            return None, f"{type(e).__name__}: {str(e).splitlines()[0][:80]}"
        worst = float("inf")
        for s, feed in zip(sets, feeds):
            outs = sess.run(None, feed)
            for k, got in enumerate(outs):
                want = read_pb(os.path.join(s, f"output_{k}.pb"))
                worst = min(worst, sqnr_db(want, got))
        return worst, ""


def xalign_int8(cases, binary):
    """`xalign onnx-test --int8` on every case: name → (status, SQNR or None, detail)."""
    out = subprocess.run([binary, "onnx-test", "--int8", *cases], capture_output=True, text=True)
    rows = {}
    for line in out.stdout.splitlines():
        m = re.match(r"^(PASS|FAIL|UNSUPPORTED)\s+(\S+)\s*(.*)$", line)
        if not m:
            continue
        status, name, rest = m.groups()
        s = re.search(r"SQNR\s+(-?[\d.]+|inf)\s+dB", rest)
        rows[name] = (status, float(s.group(1)) if s else None, "" if s else rest.strip()[:80])
    return rows


# Ops that compute (not just move data or normalize shapes) and that ORT's QDQ quantizer has no
# int8 form of: a case holding one runs it in f32 inside ORT's "int8" model, which the note says.
NOT_COMPUTE = {"Shape", "Constant", "Concat", "Identity", "Expand", "Cast", "Range", "ConstantOfShape"}


def ort_float_ops(case):
    """Computing ops of the case that ORT's QDQ registry leaves in f32."""
    import onnx
    from onnxruntime.quantization.registry import QDQRegistry
    ops = {n.op_type for n in onnx.load(os.path.join(case, "model.onnx")).graph.node}
    return sorted(ops - set(QDQRegistry) - NOT_COMPUTE)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("paths", nargs="+", help="case folders, or folders of case folders")
    ap.add_argument("--xalign", default=os.path.join(ROOT, "target", "release", "xalign"))
    args = ap.parse_args()
    cases = cases_under(args.paths)
    if not cases:
        sys.exit("no case folders (model.onnx + test_data_set_N) under the given paths")
    ours = xalign_int8(cases, args.xalign)
    print(f"{'case':<40} {'xalign':<12} {'xalign dB':>9} {'ORT PTQ dB':>10} {'Δ dB':>7}  note")
    for case in cases:
        name = os.path.basename(os.path.normpath(case))
        status, db, detail = ours.get(name, ("?", None, "no line from xalign"))
        theirs, why = ort_ptq(case)
        fmt = lambda v: f"{v:.1f}" if v is not None else "–"
        delta = f"{db - theirs:+.1f}" if db is not None and theirs is not None else "–"
        floats = [o for o in ort_float_ops(case) if o == "DeformConv"]
        note = detail or why or (f"ORT keeps {', '.join(floats)} in f32" if floats else "")
        print(f"{name:<40} {status:<12} {fmt(db):>9} {fmt(theirs):>10} {delta:>7}  {note}")


if __name__ == "__main__":
    main()
