"""The model-zoo subset that CI compiles: timm backbones, random-initialised, exported by
benches/peers/zoo.py's `export_case` (smooth random images, the ONNX backend-test layout).

Usage: python tests/golden/zoo/generate.py   (torch, timm, onnx, numpy; CPU, seconds)."""
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "..", "..", "benches", "peers"))
import zoo  # noqa: E402

# (timm name, exporter, input size): small enough to commit and to calibrate in seconds.
# EdgeNeXt (the SDTA family: split + depthwise conv, cross-covariance attention, the Fourier
# positional encoding) through the TorchScript exporter, whose unbind is a Split.
CASES = [("mobilenetv3_small_100", "dynamo", 64), ("edgenext_xx_small", "legacy", 64)]

for name, exporter, size in CASES:
    why = zoo.export_case(name, exporter, size, 4, os.path.join(HERE, f"{name}-{exporter}"))
    if why:
        sys.exit(f"{name}: {why}")
