#!/bin/bash
# Old and new bench executables, alternately, on a noisy host: `ab.sh OLD NEW FILTER [ROUNDS]`
# runs each criterion benchmark matching FILTER in OLD (A) then NEW (B), ROUNDS times (default
# 5, `--measurement-time 1.5` each), and prints per benchmark the median and the minimum of the
# rounds' medians. OLD and NEW are the executables `cargo bench -p xalign-bench --bench B
# --no-run` prints for the two commits, copied aside (the second build overwrites the first).
set -euo pipefail
A=$1; B=$2; F=$3; N=${4:-5}
for _ in $(seq "$N"); do
  for x in A B; do
    bin=$A; [ "$x" = B ] && bin=$B
    "$bin" --bench "$F" --warm-up-time 0.5 --measurement-time 1.5 2>&1 \
      | awk -v x="$x" '/^[a-z_]+\//{id=$1} /^ +time:/{ if ($0 !~ /%/) print x, id, $4, $5 }'
  done
done | python3 -c '
import sys, collections, statistics
d = collections.defaultdict(list)
for line in sys.stdin:
    x, i, v, u = line.split()
    d[(i, x)].append(float(v) * {"ns": 1e-3, "µs": 1, "ms": 1e3, "s": 1e6}[u])
for (i, x), vs in sorted(d.items()):
    print(f"{i:45s} {x} median {statistics.median(vs):10.1f} µs  min {min(vs):10.1f}  n={len(vs)}")
'
