"""The networks at inference: the exported U-Nets run by OpenCV's DNN module, without torch.

Every weights file `NAME.pt` that `rll train` writes (`nn.onnx_export`) has a twin `NAME.onnx`: the
same network with batch norm folded into its convolutions (`UNet.folded`), its outputs equal to
torch's to float rounding (test/test_matcher.py, test/test_global_localizer.py). The nodes and the
offline pipeline run the twin with OpenCV (`cv2.dnn`, already imported for the BEVs and the
search; one thread by `nn.weights.set_threads`): torch alone is ~244 MB resident before its first
tensor (docs/performance.md, "Memory"), and OpenCV ran these U-Nets ~5 % faster than torch and
~10 % faster than ONNX Runtime on the 2-core machine. torch stays for training.

The twin carries, in the ONNX model's metadata under `META_KEY`, a JSON object: `kind`
("tracking", "place_recognition" or "joint_place_recognition"), `source_sha256_16` (`nn.weights.weights_hash` of the `.pt`
it was exported from), `meta` (that file's meta: architecture, training record) and, for tracking,
`temperature` (the matcher's softmax temperature, a parameter of the net outside the U-Net).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from radar_lidar_loc.errors import BadWeightsError

META_KEY = "radar_lidar_loc"
_EXPORT_HINT = "export it with `rll export-onnx {pt}` (or retrain with `rll train ...`)"


def onnx_twin(weights: str | Path) -> Path:
    """The ONNX file that runs `weights`: the path itself when it is an `.onnx`, else the `.pt`'s twin."""
    path = Path(weights)
    return path if path.suffix == ".onnx" else path.with_suffix(".onnx")


class OnnxNet:
    """One exported network under OpenCV's DNN module (CPU, OpenCV's threads).

    Args:
        weights: a `.pt` weights file (its `.onnx` twin is run, after checking that it was exported
            from this very file) or an `.onnx` file.
        kind: "tracking", "place_recognition" or "joint_place_recognition": a twin of another
            network is refused (None: any of them).
    Attributes: meta (the `.pt`'s meta), info (the whole metadata object), path (the `.onnx`),
    source_hash (the `.pt`'s content hash the twin records).
    """

    def __init__(self, weights: str | Path, kind: str | None = None) -> None:
        import cv2

        from radar_lidar_loc.nn.onnx_metadata import read_metadata

        pt = Path(weights)
        path = onnx_twin(pt)
        hint = _EXPORT_HINT.format(pt=pt if pt.suffix != ".onnx" else pt.with_suffix(".pt"))
        if not path.is_file():
            if pt.suffix != ".onnx" and not pt.is_file():
                raise BadWeightsError(f"weights file {pt} does not exist: train with `rll train ...` or reinstall the package")
            raise BadWeightsError(f"weights file {pt} has no ONNX twin {path} to run it with: {hint}")
        data = path.read_bytes()
        try:
            raw = read_metadata(data).get(META_KEY)
            info: Any = json.loads(raw) if raw else None
        except (BadWeightsError, ValueError) as exc:
            raise BadWeightsError(f"network file {path} is corrupt or not an ONNX model ({exc}): {hint}") from None
        wanted = (kind,) if kind else ("tracking", "place_recognition", "joint_place_recognition")
        if not isinstance(info, dict) or info.get("kind") not in wanted or not isinstance(info.get("meta"), dict):
            what = f"{kind} network" if kind else "network"
            raise BadWeightsError(f"network file {path} is not a radar_lidar_loc {what} (its metadata "
                                  f"'{META_KEY}' is missing or names another kind): {hint}")
        if pt.suffix != ".onnx":
            from radar_lidar_loc.nn.weights import weights_hash

            if pt.is_file() and weights_hash(pt) != info.get("source_sha256_16"):
                raise BadWeightsError(f"network file {path} was exported from other weights than {pt} "
                                      f"(hash {info.get('source_sha256_16')}, the file's {weights_hash(pt)}): {hint}")
        try:
            self._net = cv2.dnn.readNetFromONNX(np.frombuffer(data, np.uint8))
        except cv2.error as exc:
            first = str(exc).strip().splitlines()[-1][:160] if str(exc).strip() else type(exc).__name__
            raise BadWeightsError(f"network file {path} could not be loaded ({first}): {hint}") from None
        self.path = path
        self.info = info
        self.meta: dict = info["meta"]
        self.source_hash = str(info.get("source_sha256_16", ""))

    def run(self, images: np.ndarray) -> np.ndarray:
        """(N, C_in, H, W) float32 images -> (N, C, H, W) float32 outputs."""
        self._net.setInput(np.ascontiguousarray(images, dtype=np.float32))
        return self._net.forward()
