"""Export a trained network to its ONNX twin (`nn.onnx_net`): the U-Net with batch norm folded,
dynamic batch and image size, the weights file's meta in the model's metadata. Needs torch and the
metadata written by `nn.onnx_metadata`; running the twin needs no torch.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import torch

from radar_lidar_loc.atomic_files import atomic_path
from radar_lidar_loc.errors import BadWeightsError
from radar_lidar_loc.nn.onnx_metadata import with_metadata
from radar_lidar_loc.nn.onnx_net import META_KEY, onnx_twin
from radar_lidar_loc.nn.weights import load_weights, weights_hash

OPSET = 17


def export_unet(unet, example: torch.Tensor, path: str | Path, info: dict[str, Any]) -> Path:
    """Write `unet` (a `UNet`; folded here) as ONNX to `path` with `info` (JSON) under `META_KEY`."""
    folded = unet.folded().eval()
    with atomic_path(path) as tmp:
        with warnings.catch_warnings(), torch.inference_mode(False), torch.no_grad():
            warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
            torch.onnx.export(folded, (example,), str(tmp), dynamo=False, opset_version=OPSET,
                              input_names=["image"], output_names=["embedding"],
                              dynamic_axes={"image": {0: "n", 2: "h", 3: "w"}, "embedding": {0: "n", 2: "h", 3: "w"}})
        model = with_metadata(Path(tmp).read_bytes(), META_KEY, json.dumps(info, sort_keys=True))
        Path(tmp).write_bytes(model)
    return Path(path)


def export_weights(weights: str | Path, out: str | Path | None = None) -> Path:
    """The ONNX twin of a tracking, place-recognition or joint-head weights file (default: beside it)."""
    weights = Path(weights)
    _, meta = load_weights(weights)
    info: dict[str, Any] = {"source_sha256_16": weights_hash(weights), "source_name": weights.name, "meta": meta}
    if meta.get("architecture") == "PlaceRecognitionNet":
        from radar_lidar_loc.nn.place_recognition_net import PlaceRecognitionNet
        from radar_lidar_loc.nn.weights import load_into

        pr_net = PlaceRecognitionNet.from_meta(meta)
        load_into(pr_net, weights)
        cfg = pr_net.config
        info["kind"] = "place_recognition"
        return export_unet(pr_net.unet, torch.zeros(1, 1, cfg.rings, cfg.sectors), out or onnx_twin(weights), info)
    if meta.get("architecture") == "JointPlaceHead":
        from radar_lidar_loc.nn.joint_head import JointPlaceHead
        from radar_lidar_loc.nn.weights import load_into

        head = JointPlaceHead.from_meta(meta)
        load_into(head, weights)
        hc = head.config
        info["kind"] = "joint_place_recognition"
        return export_unet(head.unet, torch.zeros(1, hc.unet_channels, hc.rings, hc.sectors), out or onnx_twin(weights),
                           info)
    if "spec" in meta:
        from radar_lidar_loc.nn.tracking_net import load_tracking_net

        tracking_net, _ = load_tracking_net(weights)
        info["kind"] = "tracking"
        info["temperature"] = float(tracking_net.temperature.detach())
        return export_unet(tracking_net.unet, torch.zeros(1, 1, 256, 256), out or onnx_twin(weights), info)
    raise BadWeightsError(f"weights file {weights} is neither a tracking nor a place-recognition network "
                          "(its meta has no 'spec' or 'architecture'): pass a file `rll train` wrote")
