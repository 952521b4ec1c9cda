"""The one timing loop the ONNX Runtime peer scripts share: a session with `threads` intra-op
threads (one inter-op), two warm-up runs, then the median of `reps` timed `run` calls in
seconds. `model` is serialized bytes or a file path."""
import time

import numpy as np
import onnxruntime as ort


def time_session(model, feeds, threads, reps):
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    sess = ort.InferenceSession(model, so, providers=["CPUExecutionProvider"])
    for _ in range(2):
        sess.run(None, feeds)
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        sess.run(None, feeds)
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))
