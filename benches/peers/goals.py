#!/usr/bin/env python3
"""Issue #10's goals in one command: every side-by-side comparison (compare.py's conv shapes,
compare_f32.py's DCN, attention and voxel pooling, ort_whole_model.py's whole frame), run back to
back on this machine, then `xalign inspect`'s arena line, and one table that says per goal what
was measured, the ratio it asks for and whether it is met. The comparisons' own tables follow it.

    pip install -r benches/peers/requirements.txt torch pillow   # torch: the whole model's LSS glue
    python3 benches/peers/goals.py                                # native build, every goal (~20 min)
    python3 benches/peers/goals.py --only dcn,arena --json /tmp/goals.json

Ratios > 1 mean xalign is faster (ORT time / xalign time; naive time / interval time for the voxel
pooling). Every figure is a median of one run; the host is shared, so a ratio near its threshold
can fall either side from run to run: the table gives the figures, not only the verdict."""
import argparse
import io
import json
import os
import platform
import re
import subprocess
import sys
from contextlib import redirect_stdout
from statistics import median as med

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import compare  # noqa: E402
import compare_f32  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
ALL = ("conv", "dcn", "attention", "voxel", "whole", "arena")


def build_cli(rustflags):
    """Builds the CLI in the benches' target directory for these flags (their dependencies are
    shared); its path."""
    env, target = compare.cargo_env(rustflags)
    subprocess.run(["cargo", "build", "--release", "-p", "xalign-cli"], cwd=ROOT, env=env, check=True,
                   stdout=sys.stderr)
    return os.path.join(target, "release", "xalign")


def machine_line():
    model, flags, _ = compare.cpu_info()
    wanted = ("avx2", "fma", "avx512f", "avx512bw", "avx512_vnni", "avx_vnni", "amx_int8", "asimddp")
    return f"{model} ({platform.machine()}, {os.cpu_count()} CPUs), flags: {' '.join(f for f in wanted if f in flags) or 'none of ' + ' '.join(wanted)}"


def verdict(ok):
    return "**met**" if ok else "**missed**"


def span(values):
    """'a' or 'a–b' over the ratios."""
    lo, hi = min(values), max(values)
    return f"{lo:.2f}×" if abs(hi - lo) < 0.005 else f"{lo:.2f}–{hi:.2f}×"


# The conv bench shapes that are the shipped model's own (benches/src/lib.rs, `xalign inspect
# weights/all/model.xam`): the goal is "on the model's shapes"; the others (issue #2's paper-size
# 64→64, 1×1 256, depthwise and fuser) are reported beside the verdict.
MODEL_CONV_SHAPES = ("3x3_48to48_100x100", "3x3_24to24_48x88", "3x3_64to48_100x100", "3x3_32to32_100x100",
                     "3x3s2_3to24_96x176", "1x1_112to48_100x100", "1x1_48to6_100x100")


def judged_and_other(order):
    """(the shapes the conv verdicts are over, the rest): the model's shapes where the run has any."""
    judged = [sid for sid in order if sid in MODEL_CONV_SHAPES] or list(order)
    return judged, [sid for sid in order if sid not in judged]


def conv_row(goal, values, judged, other, ok, fmt, summary=""):
    """One conv goal's row: how many of the judged shapes pass `ok`, `summary`, the judged shapes
    that do not, then the other shapes' figures."""
    short = [f"{sid} {fmt(values[sid])}" for sid in judged if not ok(values[sid])]
    text = (f"the model's {sum(ok(values[sid]) for sid in judged)} of {len(judged)} shapes{summary}"
            + (f"; short: {', '.join(short)}" if short else ""))
    if other:
        text += "; other bench shapes: " + ", ".join(f"{sid} {fmt(values[sid])}" for sid in other)
    return (goal, verdict(not short), text)


def goal_conv(m):
    """int8 conv ≥ 1.0× ORT int8 on the model's shapes (both of ORT's int8 schemes), and ≥ 50 % of
    peak; the other bench shapes' figures beside them."""
    judged, other = judged_and_other(m["order"])
    rows = []
    for variant, label in (("s8s8", "ORT s8×s8 (exact)"), ("u8s8", "ORT u8×s8 (inexact without VNNI)")):
        ratios = {sid: m["ort"][(sid, variant, 1)]["median_ms"] / m["ours"][(sid, "simd")] for sid in m["order"]}
        rows.append(conv_row(f"int8 conv ≥ 1.0× {label}", ratios, judged, other, lambda r: r >= 1.0,
                             lambda r: f"{r:.2f}×", f", {span([ratios[sid] for sid in judged])}"))
    pct = {sid: 100 * compare.gmac(m, sid) / m["ours"][(sid, "simd")] / m["peak"] for sid in m["order"]}
    rows.append(conv_row(f"≥ 50 % of int8 peak per core ({m['peak']:.0f} GMAC/s, {m['inst']})", pct, judged, other,
                         lambda p: p >= 50, lambda p: f"{p:.0f} %"))
    return rows


def goal_f32(m, name, need):
    ratios = {sid: m["ort"][(sid, 1)]["median_ms"] / compare_f32.main_path(m, sid) for sid in m["order"]}
    text = ", ".join(f"{sid} {r:.2f}×" for sid, r in ratios.items())
    rows = [(f"{name} ≥ {need:g}× ORT f32", verdict(min(ratios.values()) >= need), text)]
    kept = {sid: m["ort"][(sid, 1)]["median_ms"] / m["ours"][(sid, "kept_table")]
            for sid in m["order"] if (sid, "kept_table") in m["ours"]}
    if kept:
        rows.append((f"{name} ≥ {need:g}× ORT f32, exponential table kept across calls (as the interpreter does)",
                     verdict(min(kept.values()) >= need), ", ".join(f"{sid} {r:.2f}×" for sid, r in kept.items())))
    return rows


def goal_voxel(m):
    ratios = {sid: m["ours"][(sid, "naive_scatter")] / compare_f32.main_path(m, sid)
              for sid in m["order"] if (sid, "naive_scatter") in m["ours"]}
    ort = {sid: m["ort"][(sid, 1)]["median_ms"] / compare_f32.main_path(m, sid) for sid in m["order"]}
    return [("LSS voxel pooling ≥ 10× a naive per-point scatter", verdict(min(ratios.values()) >= 10),
             ", ".join(f"{sid} {r:.2f}×" for sid, r in ratios.items())
             + "; against ORT f32: " + ", ".join(f"{sid} {r:.2f}×" for sid, r in ort.items()))]


def goal_whole(runs):
    """`runs`: ort_whole_model.measure results; the ratios' median over runs (each a median of frames)."""
    ours = [r["xalign int8 (whole frame)"] for r in runs]
    f32 = [next(v for k, v in r.items() if k.startswith("ORT f32")) for r in runs]
    seg = [o[1] / x[0] for x, o in zip(ours, f32)]
    frame = [o[0] / x[0] for x, o in zip(ours, f32)]
    rss = [x[2] / o[2] for x, o in zip(ours, f32)]
    detail = (f"xalign {', '.join(f'{x[0]:.1f}' for x in ours)} ms against ORT f32 segments "
              f"{', '.join(f'{o[1]:.1f}' for o in f32)} ms ({len(runs)} run(s))")
    return [("whole model ≥ 3× ORT f32 (its ONNX segments alone)", verdict(med(seg) >= 3),
             f"{med(seg):.2f}× median ({span(seg)}); {detail}"),
            ("whole model ≥ 3× ORT f32 (its whole frame, with the numpy/torch LSS and pillars)",
             verdict(med(frame) >= 3), f"{med(frame):.2f}× median ({span(frame)})"),
            ("whole model peak RSS ≤ 0.3× ORT f32's", verdict(med(rss) <= 0.3),
             (f"{med(rss):.3f}× ({', '.join(f'{x[2]:.0f}' for x in ours)} MiB against "
              f"{', '.join(f'{o[2]:.0f}' for o in f32)} MiB)"))]


def parse_arena(inspect_output):
    """(arena bytes, liveness lower bound bytes) from `xalign inspect`'s arena line."""
    hit = re.search(r"^arena: (\d+) bytes.*liveness lower bound (\d+) bytes", inspect_output, re.MULTILINE)
    if not hit:
        raise ValueError(f"`xalign inspect` printed no arena line:\n{inspect_output}")
    return int(hit.group(1)), int(hit.group(2))


def goal_arena(arena, bound, model):
    return [("arena ≤ 1.05× the liveness lower bound", verdict(arena <= 1.05 * bound),
             f"{arena / bound:.3f}× ({arena} against {bound} bytes, {model})")]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rustflags", default="-C target-cpu=native")
    ap.add_argument("--only", default=",".join(ALL), help=f"comma-separated subset of {','.join(ALL)}")
    ap.add_argument("--ghz", type=float, default=0.0, help="clock for the conv roofline (compare.py --ghz)")
    ap.add_argument("--model-dir", default=os.path.join(ROOT, "weights", "all"))
    ap.add_argument("--frames", type=int, default=8, help="frames per whole-model run")
    ap.add_argument("--whole-runs", type=int, default=3, help="whole-model runs (their median ratio is the verdict)")
    ap.add_argument("--json", default=None, help="also write the goal rows and raw figures here")
    a = ap.parse_args()
    only = [g for g in a.only.split(",") if g]
    unknown = [g for g in only if g not in ALL]
    if unknown:
        ap.error(f"unknown goal(s) {unknown}; choose from {','.join(ALL)}")
    goals, tables, raw = [], [], {}

    def table(title, printer, *args, fence=False):
        """Keeps a comparison's own table (printed after the goal table); `fence`: it is plain text."""
        buf = io.StringIO()
        with redirect_stdout(buf):
            printer(*args)
        text = buf.getvalue()
        tables.append((title, f"```text\n{text}```\n" if fence else text))

    if "conv" in only:
        m = compare.measure(a.rustflags, "simd", 11, a.ghz)
        goals += goal_conv(m)
        table("conv (compare.py)", compare.print_table, m, a.rustflags)
        raw["conv"] = {f"{k[0]}/{k[1]}": v for k, v in m["ours"].items()}
    for key, bench, peer, group, name, need in (
            ("dcn", "deform", "ort_deform.py", None, "DCNv2 int8", 4),
            ("attention", "attention", "ort_attention.py", None, "self-attention fuser int8", 2),
            ("voxel", "sensors", "ort_bev_pool.py", "voxel_pool", None, None)):
        if key not in only:
            continue
        m = compare_f32.measure(a.rustflags, 7, bench, peer, group)
        goals += goal_voxel(m) if key == "voxel" else goal_f32(m, name, need)
        table(f"{key} (compare_f32.py --bench {bench})", compare_f32.print_table, m, a.rustflags)
        raw[key] = {f"{k[0]}/{k[1]}": v for k, v in m["ours"].items()}
    if "whole" in only or "arena" in only:
        xalign = build_cli(a.rustflags)
        if "whole" in only:
            import ort_whole_model
            runs = [ort_whole_model.measure(a.model_dir, a.frames, 1, xalign) for _ in range(a.whole_runs)]
            goals += goal_whole(runs)
            for i, rows in enumerate(runs):
                table(f"whole model, run {i + 1} of {len(runs)} (ort_whole_model.py)", ort_whole_model.print_rows,
                      rows, a.model_dir, a.frames, 1, fence=True)
            raw["whole"] = runs
        if "arena" in only:
            model = os.path.join(a.model_dir, "model.xam")
            out = subprocess.run([xalign, "inspect", model], check=True, capture_output=True, text=True).stdout
            goals += goal_arena(*parse_arena(out), os.path.relpath(model, ROOT))
    print(f"machine: {machine_line()}")
    print(f"xalign build: RUSTFLAGS={a.rustflags or '(none)'}; one thread on both sides; medians")
    print()
    print("| goal | status | measured |")
    print("|---|---|---|")
    for g in goals:
        print("| " + " | ".join(g) + " |")
    for title, text in tables:
        print(f"\n### {title}\n")
        print(text, end="")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"machine": machine_line(), "rustflags": a.rustflags,
                       "goals": [{"goal": g[0], "status": g[1].strip("*"), "measured": g[2]} for g in goals], "raw": raw},
                      f, indent=1)


if __name__ == "__main__":
    main()
