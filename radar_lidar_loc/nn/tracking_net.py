"""The tracking embedding network: one shared three-level U-Net for radar BEVs and map windows.

The paper's tracking pipeline embeds the radar Cartesian image and the lidar map window with the
SAME network and compares them by Euclidean distance. `TrackingNet` holds that U-Net plus the one
scalar the matcher needs besides it: the softmax temperature that turns distances into candidate
probabilities (learned with the network, stored in the same weights file).
"""

from __future__ import annotations

import math
from dataclasses import asdict
from pathlib import Path

import torch
from torch import nn

from radar_lidar_loc.nn.specs import DEFAULT_TRACKING_WEIGHTS, TrackingNetSpec
from radar_lidar_loc.nn.unet import UNet
from radar_lidar_loc.nn.weights import load_into, save_weights


class TrackingNet(nn.Module):
    """Shared embedding of (N, 1, H, W) BEV images (radar intensity or map occupancy in [0, 1]).

    Output (N, C, H, W) float32 embeddings in the input's pixel grid. `temperature` (> 0, in the
    units of the matcher's mean squared embedding distance) scales distances into logits.
    """

    def __init__(self, spec: TrackingNetSpec = TrackingNetSpec()) -> None:
        super().__init__()
        self.spec = spec
        self.unet = UNet(1, spec.out_channels, base=spec.base_channels, levels=spec.levels)
        self.log_temperature = nn.Parameter(torch.tensor(math.log(0.05)))

    @property
    def temperature(self) -> torch.Tensor:
        return self.log_temperature.exp()

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.unet(images)


def load_tracking_net(path: str | Path | None = None) -> tuple[TrackingNet, dict]:
    """Load a tracking net for inference (eval mode); `None` = the shipped weights."""
    path = Path(path) if path is not None else DEFAULT_TRACKING_WEIGHTS
    from radar_lidar_loc.nn.weights import load_weights

    _, meta = load_weights(path)
    spec = TrackingNetSpec(**meta.get("spec", {}))
    net = TrackingNet(spec)
    meta = load_into(net, path)
    net.eval()
    return net, meta


def save_tracking_net(net: TrackingNet, path: str | Path, meta: dict) -> None:
    """Write the net's weights with its architecture and provenance in `meta` (and their ONNX twin:
    `nn.weights.save_weights`)."""
    save_weights(net.state_dict(), path, {**meta, "spec": asdict(net.spec)})
