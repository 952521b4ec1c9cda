#!/usr/bin/env python3
"""Times ONNX Runtime (f32) on the shipped model's two ONNX segments that
benches/benches/reference.rs runs on the f32 reference engine (same IDs, same files, inputs of
the same shapes drawn uniformly in ±1.7), 1 and 2 threads. Prints one JSON object per line:
{"id", "variant", "threads", "median_ms", "gmacs"} (gmacs is 0: segments are compared by time)."""
import json
import os
import sys

import numpy as np
import onnx
from ort_timing import time_session

MODEL = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "weights", "all")
SEGMENTS = ["camera", "bev"]


def main():
    reps = int(sys.argv[1]) if len(sys.argv) > 1 else 11
    for seg in SEGMENTS:
        path = os.path.join(MODEL, seg + ".onnx")
        m = onnx.load(path)
        rng = np.random.default_rng(99)
        feeds = {i.name: rng.uniform(-1.7, 1.7, [d.dim_value for d in i.type.tensor_type.shape.dim]).astype(np.float32)
                 for i in m.graph.input}
        for threads in [1, 2]:
            t = time_session(path, feeds, threads, reps)
            print(json.dumps(dict(id=f"{seg}_segment", variant="f32", threads=threads, median_ms=t * 1e3, gmacs=0.0)),
                  flush=True)


if __name__ == "__main__":
    main()
