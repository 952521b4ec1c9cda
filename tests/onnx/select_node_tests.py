"""Selects the ONNX backend node tests whose every node is an op the reference engine supports.

Usage: python select_node_tests.py ALL_DIR SELECTED_DIR OP...
Each case of ALL_DIR (written by shared/tools/gen_onnx_node_tests.py) whose graph uses only the
given ai.onnx ops is symlinked into SELECTED_DIR. Cases that use an op outside the list are not
"tests of a supported op" and are left out; the ones kept that we still cannot run are listed with
their reason in node_test_exclusions.txt."""
import os
import sys

import onnx

src, dst, ops = sys.argv[1], sys.argv[2], set(sys.argv[3:])
os.makedirs(dst, exist_ok=True)
kept = 0
for case in sorted(os.listdir(src)):
    model = onnx.load(os.path.join(src, case, "model.onnx"), load_external_data=False)
    used = {n.op_type for n in model.graph.node if n.domain in ("", "ai.onnx")}
    foreign = [n for n in model.graph.node if n.domain not in ("", "ai.onnx")]
    if used <= ops and not foreign:
        os.symlink(os.path.abspath(os.path.join(src, case)), os.path.join(dst, case))
        kept += 1
print(f"{kept} node tests use only supported ops")
