"""`rll export-onnx WEIGHTS.pt [...]`: write the ONNX twin that inference runs (`nn.onnx_net`)
beside each tracking or place-recognition weights file. `rll train` writes it itself; this is
for weights made before the twins existed, or copied without them."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("weights", type=Path, nargs="+", help="tracking or place-recognition .pt files")


def run(args: argparse.Namespace) -> int:
    from radar_lidar_loc.nn.onnx_export import export_weights
    from radar_lidar_loc.nn.onnx_net import OnnxNet

    for weights in args.weights:
        out = export_weights(weights)
        net = OnnxNet(weights)  # read back: the twin loads and names the file it came from
        print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB, {net.info['kind']} network, from {weights}, "
              f"sha256/16 {net.source_hash})")
    return 0
