#!/usr/bin/env bash
# The panic-free proof: links firmware/src/bin/panic_never.rs (the core's whole interpreter path on
# bytes the optimizer cannot see; thumbv7em-none-eabihf, release, LTO) against a panic handler that
# calls an undefined symbol, so the link fails if any panic path survives optimization.
#
# On failure it rebuilds with `--features panic-report` (a handler that links) and lists every call
# to a panic entry point with its inlined source chain, innermost first, so the site can be fixed
# (a slicing pattern that cannot fail, `get`, `checked_div`), not hidden.
set -euo pipefail
cd "$(dirname "$0")"
export CARGO_TARGET_DIR=$PWD/../target/firmware
export XALIGN_FW_CASES=${XALIGN_FW_CASES:-$PWD/../target/fw-cases}
target=thumbv7em-none-eabihf
mkdir -p "$CARGO_TARGET_DIR"
if cargo build -q --release --bin panic_never --target $target 2>"$CARGO_TARGET_DIR/panic_never.link.log"; then
  echo "panic_never links: no panic path is left on the interpreter path ($target, release, LTO)"
  exit 0
fi
grep -m 3 "undefined symbol\|^error" "$CARGO_TARGET_DIR/panic_never.link.log" || true
cargo build -q --release --bin panic_never --features panic-report --target $target
bin=$CARGO_TARGET_DIR/$target/release/panic_never
tools=$(dirname "$(ls "$(rustc --print sysroot)"/lib/rustlib/*/bin/llvm-objdump | head -n 1)")
"$tools/llvm-objdump" -d --no-show-raw-insn -C "$bin" > "$CARGO_TARGET_DIR/panic_never.asm"
python3 - "$CARGO_TARGET_DIR/panic_never.asm" "$bin" <<'PY'
import re, shutil, subprocess, sys
asm, binary = sys.argv[1], sys.argv[2]
entry = re.compile(r"core::panicking::|core::slice::index::slice_|core::result::unwrap_failed|core::option::(unwrap|expect)_failed|core::cell::panic_")
branch = re.compile(r"^\s*([0-9a-f]+):\s+(?:bl|b|blx|beq|bne|bhs|blo|bhi|bls|bge|blt|bgt|ble|bmi|bpl|bvs|bvc|bcs|bcc)(?:\.w)?\s+0x[0-9a-f]+ <([^>+]*)")
sites, cur = [], None
for line in open(asm):
    m = re.match(r"^[0-9a-f]+ <(.*)>:", line)
    if m:
        cur = m.group(1)
        continue
    m = branch.search(line)
    if m and cur and entry.search(m.group(2)) and not entry.search(cur):
        sites.append((m.group(1), m.group(2).split("::")[-1], cur))
print(f"{len(sites)} calls to a panic entry point remain:")
symbolizer = shutil.which("llvm-symbolizer")
for addr, kind, func in sites:
    chain = func
    if symbolizer:
        out = subprocess.run([symbolizer, f"--obj={binary}", "-i", "-C", "-f", "0x" + addr],
                             capture_output=True, text=True).stdout.split("\n")
        frames = [l.split("/")[-1] for l in out[1::2] if l]
        chain = " <- ".join(frames) or func
    print(f"  {kind:28} {chain}")
PY
exit 1
