#!/usr/bin/env bash
# Generates the official ONNX backend node tests (onnx 1.23.2), keeps the ones whose every node is
# an op the reference engine supports, and runs them with `xalign onnx-test --strict`: every kept
# case must pass unless node_test_exclusions.txt lists it with a reason, and a listed case that
# passes fails the run. Needs python3 with onnx and numpy (tests/onnx/requirements.txt).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
shared="${XALIGN_SHARED:-$repo/../shared}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
python3 "$shared/tools/gen_onnx_node_tests.py" "$work/all" >/dev/null 2>&1
cargo build --release -q -p xalign-cli --manifest-path "$repo/Cargo.toml"
xalign="$repo/target/release/xalign"
# shellcheck disable=SC2046
python3 "$here/select_node_tests.py" "$work/all" "$work/selected" $("$xalign" onnx-ops)
"$xalign" onnx-test --strict --exclude "$here/node_test_exclusions.txt" "$work/selected" > "$work/report.txt" || status=$?
grep -v '^PASS\|^EXCLUDED' "$work/report.txt" || true
exit "${status:-0}"
