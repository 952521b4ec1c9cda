#!/usr/bin/env python3
"""Times ONNX Runtime (f32) on the committed PyTorch exports that benches/benches/blocks.rs runs in
int8 (same IDs and the same input files), 1 and 2 threads. Prints one JSON object per line:
{"id", "variant", "threads", "median_ms", "gmacs"} (gmacs is 0: blocks are compared by time)."""
import json
import os
import sys

import numpy as np
import onnx
from onnx import numpy_helper
from ort_timing import time_session

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "tests", "golden", "onnx", "cases")
CASES = ["xalign_attention_fuser", "edgenext_sdta_block"]
PAPER = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "target", "paper-models")
PAPER_CASES = ["xalign_attention_fuser_paper", "edgenext_sdta_block_paper"]


def cases():
    for case in CASES:
        d = os.path.join(ROOT, case)
        m = onnx.load(os.path.join(d, "model.onnx"))
        feeds = {}
        for k, inp in enumerate(m.graph.input):
            t = onnx.TensorProto()
            t.ParseFromString(open(os.path.join(d, "test_data_set_0", f"input_{k}.pb"), "rb").read())
            feeds[inp.name] = numpy_helper.to_array(t)
        yield case, os.path.join(d, "model.onnx"), feeds, 21
    for case in PAPER_CASES:
        path = os.path.join(PAPER, case + ".onnx")
        if not os.path.exists(path):
            continue
        m = onnx.load(path)
        rng = np.random.default_rng(99)
        feeds = {i.name: rng.uniform(-1.7, 1.7, [d.dim_value for d in i.type.tensor_type.shape.dim]).astype(np.float32)
                 for i in m.graph.input}
        yield case, path, feeds, 5


def main():
    reps_arg = int(sys.argv[1]) if len(sys.argv) > 1 else None
    for case, path, feeds, reps in cases():
        reps = reps_arg or reps
        for threads in [1, 2]:
            t = time_session(path, feeds, threads, reps)
            print(json.dumps(dict(id=case, variant="f32", threads=threads, median_ms=t * 1e3, gmacs=0.0)), flush=True)


if __name__ == "__main__":
    main()
