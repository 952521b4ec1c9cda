#!/usr/bin/env python3
"""One command, both engines, same run: xalign's criterion conv benches, then ONNX Runtime on the
same shapes (ort_conv.py), then a ratio table of medians.

    pip install -r benches/peers/requirements.txt
    python3 benches/peers/compare.py                         # default target (x86-64 baseline: SSE2)
    python3 benches/peers/compare.py --rustflags "-C target-cpu=native"

Ratios > 1 mean xalign is faster. Criterion's median point estimate is used for xalign, the
median of repeated session.run calls for ONNX Runtime. "% peak" is the roofline: xalign's GMAC/s
against the int8 peak of the instructions its build uses on one core (`peak_macs_per_cycle`
below × the clock in /proc/cpuinfo).
"""
import argparse
import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def cargo_env(rustflags, **extra):
    """(environment, target directory) of a cargo build with `rustflags`: one target directory
    per flag set (`target/peers-<flags>`), so builds for different CPUs do not overwrite each
    other; `extra` adds variables. The peer scripts' one place for it."""
    env = dict(os.environ, **extra)
    target = os.path.join(ROOT, "target")
    if rustflags:
        env["RUSTFLAGS"] = rustflags
        target = os.path.join(ROOT, "target", "peers-" + "".join(c if c.isalnum() else "_" for c in rustflags))
    env["CARGO_TARGET_DIR"] = target
    return env, target


def run_ours(rustflags, paths):
    env, target = cargo_env(rustflags, XALIGN_BENCH_PATHS=paths)
    subprocess.run(["cargo", "bench", "-p", "xalign-bench", "--bench", "conv"], cwd=ROOT, env=env, check=True,
                   stdout=sys.stderr)
    res = {}
    base = os.path.join(target, "criterion", "conv")
    for sid in os.listdir(base):
        for path in paths.split(","):  # only this run's paths: criterion keeps older estimates
            f = os.path.join(base, sid, path, "new", "estimates.json")
            if os.path.exists(f):
                res[(sid, path)] = json.load(open(f))["median"]["point_estimate"] / 1e6  # ms
    return res


def cpu_info():
    """(model name, flags, GHz of 'cpu MHz') of the first CPU in /proc/cpuinfo ("?", empty, 0
    where it cannot be read)."""
    model, flags, mhz = "?", set(), 0.0
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name") and model == "?":
                    model = line.split(":", 1)[1].strip()
                elif line.startswith("flags") and not flags:
                    flags = set(line.split(":", 1)[1].split())
                elif line.startswith("cpu MHz") and not mhz:
                    mhz = float(line.split(":", 1)[1])
    except OSError:
        pass
    return model, flags, mhz / 1000.0


def peak_macs_per_cycle(rustflags, flags):
    """int8 MACs per cycle of the conv kernel's inner instruction: the AMX tile (tdpbusd: 16x16x64
    MACs, one per 16 cycles = 1024 MAC/cycle; a probe of four independent tdpbusd chains ran
    2.4-3.0 TMAC/s here) when the build has the AVX-512 VNNI tile, the CPU has AMX-INT8 and
    XALIGN_NO_AMX is unset (the benches then switch it on); else, two issued per cycle, the
    AVX-512 VNNI tile (vpdpbusd zmm: 64 MACs) when the build targets this CPU and it has VNNI;
    otherwise `wide`'s i16 pmaddwd: 16 MACs per ymm with AVX2, 8 per xmm on the SSE2 baseline.
    Shapes the AMX tile does not take (short kernel rows, weights past 128 KiB, depthwise) run on
    the VNNI or portable paths, so their percentage is of a peak they cannot reach."""
    native = "target-cpu=native" in rustflags
    vnni = native and "avx512_vnni" in flags and "avx512bw" in flags
    if vnni and "amx_int8" in flags and os.environ.get("XALIGN_NO_AMX", "0") in ("", "0"):
        return 1024, "AMX tdpbusd"
    if vnni:
        return 128, "AVX-512 VNNI vpdpbusd"
    if (native and "avx2" in flags) or "+avx2" in rustflags:
        return 32, "AVX2 vpmaddwd"
    return 16, "SSE2 pmaddwd"


def measure(rustflags="", paths="simd,reference", reps=11, ghz=0.0):
    """Both engines on the conv shapes: {"ours": {(id, path): ms}, "ort": {(id, variant, threads): row},
    "order": [id], "peak": GMAC/s, "inst": str, "ghz": float}."""
    ours = run_ours(rustflags, paths)
    out = subprocess.run([sys.executable, os.path.join(os.path.dirname(__file__), "ort_conv.py"), str(reps)],
                         check=True, capture_output=True, text=True).stdout
    ort, order = {}, []
    for line in out.splitlines():
        r = json.loads(line)
        ort[(r["id"], r["variant"], r["threads"])] = r
        if r["id"] not in order:
            order.append(r["id"])
    _, flags, cpu_ghz = cpu_info()
    ghz = ghz or cpu_ghz
    per_cycle, inst = peak_macs_per_cycle(rustflags, flags)
    return {"ours": ours, "ort": ort, "order": order, "peak": per_cycle * ghz, "per_cycle": per_cycle,
            "inst": inst, "ghz": ghz}


def gmac(m, sid):
    """The shape's MACs in G (GMAC/s × ms of ORT's f32 row, as ort_conv.py reports them) per ms."""
    r = m["ort"][(sid, "f32", 1)]
    return r["gmacs"] * r["median_ms"]


def print_table(m, rustflags):
    ours, ort, peak = m["ours"], m["ort"], m["peak"]
    print(f"xalign build: RUSTFLAGS={rustflags or '(none)'}; medians in ms, GMAC/s in brackets; ratio = ORT time / xalign time")
    print(f"roofline: {m['inst']}, {m['per_cycle']} MAC/cycle x {m['ghz']:.2f} GHz = {peak:.0f} GMAC/s per core")
    print()
    print("| shape | xalign simd | % peak | xalign reference | ORT s8×s8 1T | ratio | ORT u8×s8 1T | ratio | ORT f32 1T | ratio | ORT s8×s8 2T | ORT u8×s8 2T |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for sid in m["order"]:
        gm = gmac(m, sid)

        def cell(ms):
            return f"{ms:.2f} ({gm / ms:.1f})" if ms else "–"
        s = ours.get((sid, "simd"))
        r = ours.get((sid, "reference"))
        pct = f"{100 * gm / s / peak:.0f} %" if s and peak else "–"
        row = [sid, cell(s), pct, cell(r)]
        for v in ("s8s8", "u8s8", "f32"):
            t = ort[(sid, v, 1)]["median_ms"]
            row += [cell(t), f"{t / s:.2f}×" if s else "–"]
        row += [cell(ort[(sid, "s8s8", 2)]["median_ms"]), cell(ort[(sid, "u8s8", 2)]["median_ms"])]
        print("| " + " | ".join(row) + " |")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rustflags", default="")
    ap.add_argument("--paths", default="simd,reference")
    ap.add_argument("--reps", type=int, default=11)
    ap.add_argument("--ghz", type=float, default=0.0,
                    help="clock for the roofline (default: /proc/cpuinfo's 'cpu MHz', which a VM may "
                         "report as the nominal clock: the AMD EPYC Zen 3 said 2.45 while a dependent "
                         "add chain ran at 3.2 GHz; the Zen 5 says 2.60, its add chain 3.3-3.6)")
    a = ap.parse_args()
    print_table(measure(a.rustflags, a.paths, a.reps, a.ghz), a.rustflags)


if __name__ == "__main__":
    main()
