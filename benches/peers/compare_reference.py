#!/usr/bin/env python3
"""The f32 reference engine against ONNX Runtime's f32 on the same ONNX segments, in one command:
`cargo bench --bench reference` (xalign's f64-inside engine, one thread unless
XALIGN_BENCH_THREADS is set), then benches/peers/ort_reference.py, then a table of medians.

    pip install -r benches/peers/requirements.txt
    python3 benches/peers/compare_reference.py

Ratio = xalign time / ORT time (how many times slower the referee is; the goal is ≤ 4 on one
thread). The whole f32 frame (segments + LSS pooling + pillars) has no ORT counterpart here and
is printed as a time."""
import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import compare  # noqa: E402
import compare_f32  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def frame_ms(rustflags):
    import json
    _, target = compare.cargo_env(rustflags)
    f = os.path.join(target, "criterion", "reference", "f32_frame", "f32", "new", "estimates.json")
    return json.load(open(f))["median"]["point_estimate"] / 1e6 if os.path.exists(f) else None


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rustflags", default="")
    ap.add_argument("--reps", type=int, default=11)
    a = ap.parse_args()
    # The reference bench names its one path "f32".
    if "f32" not in compare_f32.PATHS:
        compare_f32.PATHS = compare_f32.PATHS + ("f32",)
    m = compare_f32.measure(a.rustflags, a.reps, bench="reference", peer="ort_reference.py")
    model, flags, _ = compare.cpu_info()
    isa = "+".join(f for f in ("avx2", "fma", "avx512f", "avx512_vnni", "amx_tile") if f in flags)
    print(f"CPU: {model} ({isa}); xalign build: RUSTFLAGS={a.rustflags or '(none)'}; medians in ms")
    print()
    print("| segment | xalign f32 reference 1T | ORT f32 1T | xalign / ORT | ORT f32 2T |")
    print("|---|---|---|---|---|")
    total_x = total_o = 0.0
    for sid in m["order"]:
        x = m["ours"].get((sid, "f32"))
        o1, o2 = m["ort"][(sid, 1)]["median_ms"], m["ort"][(sid, 2)]["median_ms"]
        total_x += x or 0.0
        total_o += o1
        print(f"| {sid} | {x:.1f} | {o1:.1f} | {x / o1:.2f}× | {o2:.1f} |")
    print(f"| both segments | {total_x:.1f} | {total_o:.1f} | {total_x / total_o:.2f}× | |")
    f = frame_ms(a.rustflags)
    if f:
        print(f"\nWhole f32 frame (segments + LSS + pillars), xalign: {f:.1f} ms")


if __name__ == "__main__":
    main()
