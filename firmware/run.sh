#!/usr/bin/env bash
# Builds the case folders on the host (the models, one recorded input each, and the host's output
# checksums), builds both bare-metal images, runs them under QEMU and fails unless every checksum
# line the images print equals the host's. Needs qemu-system-arm (Debian; it ships
# qemu-system-aarch64 too) and the targets thumbv7em-none-eabihf and aarch64-unknown-none.
#
#   bash firmware/run.sh [WHOLE_MODEL.xam]     (default weights/all/model.xam)
set -euo pipefail
cd "$(dirname "$0")/.."
model=${1:-weights/all/model.xam}
cases=$PWD/target/fw-cases
xalign() { cargo run --release -q -p xalign-cli -- "$@"; }
mkdir -p "$cases"
for c in small_bev small_head small_tokens small_depth small_split small_stem small_normalize small_deform small_pad; do
  d=tests/golden/xam/$c
  xalign compile $d/model.onnx --calib $d/test_data_set_{0,1,2,3} -o target/$c.xam >/dev/null
  xalign firmware-case --model target/$c.xam --onnx $d/model.onnx --inputs $d/test_data_set_4 --out "$cases/$c" >/dev/null
done
# The pose-driven DCN fuser (three inputs: camera BEV, LiDAR BEV, pose), calibrated on its one
# committed data set.
d=tests/golden/onnx/cases/xalign_pose_dcn_fuser
xalign compile $d/model.onnx --calib $d/test_data_set_0 -o target/pose_dcn_fuser.xam >/dev/null
xalign firmware-case --model target/pose_dcn_fuser.xam --onnx $d/model.onnx --inputs $d/test_data_set_0 --out "$cases/pose_dcn_fuser" >/dev/null
# The SDTA fuser (camera BEV, LiDAR BEV; channel attention, a constant positional encoding).
d=tests/golden/onnx/cases/xalign_sdta_fuser
xalign compile $d/model.onnx --calib $d/test_data_set_0 -o target/sdta_fuser.xam >/dev/null
xalign firmware-case --model target/sdta_fuser.xam --onnx $d/model.onnx --inputs $d/test_data_set_0 --out "$cases/sdta_fuser" >/dev/null
xalign synth --out target/fw-frame --frames 1 --seed 2 >/dev/null
xalign firmware-case --model "$model" --frame target/fw-frame/frame_000000 --out "$cases/reference" >/dev/null
# The whole model with the SDTA fuser (channel attention inside the BEV segment).
xalign firmware-case --model weights/sdta/model.xam --frame target/fw-frame/frame_000000 --out "$cases/sdta_model" >/dev/null

export XALIGN_FW_CASES=$cases
export CARGO_TARGET_DIR=$PWD/target/firmware
(cd firmware && cargo build --release --bin m7 --target thumbv7em-none-eabihf \
  && cargo build --release --bin a72 --target aarch64-unknown-none)

run() { # name, expected-files..., -- qemu command...
  local name=$1; shift
  local expected=()
  while [ "$1" != "--" ]; do expected+=("$1"); shift; done
  shift
  local log=target/firmware/$name.log
  timeout 600 "$@" > "$log" 2>&1 || { cat "$log"; echo "$name: QEMU failed"; exit 1; }
  cat "$log"
  if ! diff <(cat "${expected[@]}" | sort) <(grep '^case ' "$log" | sort); then
    echo "$name: checksums differ from the host's"; exit 1
  fi
  echo "$name: every output checksum equals the host's"
}
run m7 "$cases"/{small_bev,small_head,small_tokens,small_depth,small_split,small_stem,small_normalize,small_deform,small_pad,pose_dcn_fuser,sdta_fuser}/expected.txt -- \
  qemu-system-arm -M mps2-an500 -nographic -semihosting -kernel target/firmware/thumbv7em-none-eabihf/release/m7
run a72 "$cases"/{reference,sdta_model,small_split,small_stem,small_normalize,small_deform,pose_dcn_fuser,sdta_fuser}/expected.txt -- \
  qemu-system-aarch64 -M virt -cpu cortex-a72 -m 256M -nographic -semihosting -kernel target/firmware/aarch64-unknown-none/release/a72
