#!/usr/bin/env python3
"""Times ONNX Runtime (f32) on the committed PyTorch exports that benches/benches/blocks.rs runs in
int8 (same IDs and the same input files), 1 and 2 threads. Prints one JSON object per line:
{"id", "variant", "threads", "median_ms", "gmacs"} (gmacs is 0: blocks are compared by time)."""
import json
import os
import sys
import time

import numpy as np
import onnx
from onnx import numpy_helper
import onnxruntime as ort

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "tests", "golden", "onnx", "cases")
CASES = ["xalign_attention_fuser", "edgenext_sdta_block"]


def main():
    reps = int(sys.argv[1]) if len(sys.argv) > 1 else 21
    for case in CASES:
        d = os.path.join(ROOT, case)
        m = onnx.load(os.path.join(d, "model.onnx"))
        feeds = {}
        for k, inp in enumerate(m.graph.input):
            t = onnx.TensorProto()
            t.ParseFromString(open(os.path.join(d, "test_data_set_0", f"input_{k}.pb"), "rb").read())
            feeds[inp.name] = numpy_helper.to_array(t)
        for threads in [1, 2]:
            so = ort.SessionOptions()
            so.intra_op_num_threads = threads
            so.inter_op_num_threads = 1
            sess = ort.InferenceSession(os.path.join(d, "model.onnx"), so, providers=["CPUExecutionProvider"])
            for _ in range(3):
                sess.run(None, feeds)
            ts = []
            for _ in range(reps):
                t0 = time.perf_counter()
                sess.run(None, feeds)
                ts.append(time.perf_counter() - t0)
            t = float(np.median(ts))
            print(json.dumps(dict(id=case, variant="f32", threads=threads, median_ms=t * 1e3, gmacs=0.0)), flush=True)


if __name__ == "__main__":
    main()
