#!/usr/bin/env python3
"""One command, both engines, same run: one of xalign's criterion benches (int8), then ONNX
Runtime's f32 kernel on the same shapes (a peers/ort_*.py script), then a ratio table of medians.

    pip install -r benches/peers/requirements.txt
    python3 benches/peers/compare_f32.py --bench deform --peer ort_deform.py --rustflags "-C target-cpu=native"
    python3 benches/peers/compare_f32.py --bench attention --peer ort_attention.py --rustflags "-C target-cpu=native"
    python3 benches/peers/compare_f32.py --bench sensors --group voxel_pool --peer ort_bev_pool.py --rustflags "-C target-cpu=native"

Ratios > 1 mean xalign is faster (ratio = ORT time / xalign time)."""
import argparse
import json
import os
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import compare  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


PATHS = ("simd", "kept_table", "reference", "int8", "interval", "interval_reference", "naive_scatter",
         "lss_per_frame")


def measure(rustflags="", reps=7, bench="deform", peer="ort_deform.py", group=None):
    """Both engines: {"ours": {(id, path): ms}, "ort": {(id, threads): row}, "order": [id]} (ORT's
    shape IDs, in its order; only those are read from criterion's directory, which keeps older
    runs' estimates too)."""
    env, target = compare.cargo_env(rustflags)
    subprocess.run(["cargo", "bench", "-p", "xalign-bench", "--bench", bench], cwd=ROOT, env=env, check=True,
                   stdout=sys.stderr)
    out = subprocess.run([sys.executable, os.path.join(os.path.dirname(__file__), peer), str(reps)],
                         check=True, capture_output=True, text=True).stdout
    ort, order = {}, []
    for line in out.splitlines():
        r = json.loads(line)
        ort[(r["id"], r["threads"])] = r
        if r["id"] not in order:
            order.append(r["id"])
    ours = {}
    base = os.path.join(target, "criterion", group or bench)
    for sid in order:
        for path in PATHS:
            f = os.path.join(base, sid, path, "new", "estimates.json")
            if os.path.exists(f):
                ours[(sid, path)] = json.load(open(f))["median"]["point_estimate"] / 1e6
    return {"ours": ours, "ort": ort, "order": order}


def main_path(m, sid):
    """xalign's main figure for a shape: the fast path (its bench names it simd, int8 or interval)."""
    o = m["ours"]
    return o.get((sid, "simd")) or o.get((sid, "int8")) or o.get((sid, "interval"))


def print_table(m, rustflags):
    ours, ort = m["ours"], m["ort"]
    print(f"xalign build: RUSTFLAGS={rustflags or '(none)'}; medians in ms, GMAC/s in brackets; ratio = ORT time / xalign time")
    print()
    print("| shape | xalign int8 simd 1T | xalign reference | ORT f32 1T | ratio | ORT f32 2T | ratio |")
    print("|---|---|---|---|---|---|---|")
    for sid in m["order"]:
        gm = ort[(sid, 1)]["gmacs"] * ort[(sid, 1)]["median_ms"]
        cell = lambda ms: (f"{ms:.2f} ({gm / ms:.1f})" if gm else f"{ms:.3f}") if ms else "–"
        s = main_path(m, sid)
        r = ours.get((sid, "reference")) or ours.get((sid, "interval_reference"))
        t1, t2 = ort[(sid, 1)]["median_ms"], ort[(sid, 2)]["median_ms"]
        print(f"| {sid} | {cell(s)} | {cell(r)} | {cell(t1)} | {t1 / s:.2f}× | {cell(t2)} | {t2 / s:.2f}× |")
        # Attention with its exponential table kept across calls (as the interpreter keeps it).
        kept = ours.get((sid, "kept_table"))
        if kept:
            print(f"|   {sid} table kept across calls | {cell(kept)} | | {cell(t1)} | {t1 / kept:.2f}× | {cell(t2)} "
                  f"| {t2 / kept:.2f}× |")
        for base, label in (("naive_scatter", "naive scatter"), ("lss_per_frame", "LSS-style per-frame pooling")):
            t = ours.get((sid, base))
            if t:
                print(f"|   {sid} {label} (xalign int8, same run) | {cell(t)} | | | interval is {t / s:.2f}× faster | | |")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rustflags", default="")
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--bench", default="deform")
    ap.add_argument("--peer", default="ort_deform.py")
    ap.add_argument("--group", default=None, help="criterion group (default: the bench name)")
    a = ap.parse_args()
    print_table(measure(a.rustflags, a.reps, a.bench, a.peer, a.group), a.rustflags)


if __name__ == "__main__":
    main()
