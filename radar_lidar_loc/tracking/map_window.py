"""Map windows as the tracking matcher sees them, from any map source.

A map source is anything with `.window(x, y, yaw, size_px, resolution_m) -> (W, W) float32` in
the BEV image convention (docs/internal-api.md): a `MapStore`, or the tracker node's window
received on `/map/local` (which also has `.covers(x, y, radius_m)`: it holds only the map around
its centre). Frames: poses are radar poses in `map` (x, y m, yaw rad).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2


@dataclass
class MapWindowConfig:
    """How a map window becomes the binary occupancy the network was trained on.

    supersample: the window is fetched at resolution / supersample and max-pooled;
    threshold: pooled cells above it become 1 ("any map cell under the pixel", from a map store's
      saturating hit counts; the simulator's training windows are binary the same way).
    """

    supersample: int = 2
    threshold: float = 0.2

    def __post_init__(self) -> None:
        if self.supersample < 1 or not 0.0 <= self.threshold < 1.0:
            raise BadInputError("parameters 'map_window.supersample' >= 1 and 'map_window.threshold' in [0, 1) "
                                f"are needed, got {self.supersample} and {self.threshold}")


def binary_window(map_source, pose: Pose2, size_px: int, resolution_m: float, supersample: int = 2,
                  threshold: float = 0.2) -> np.ndarray:
    """(W, W) float32 in {0, 1}: the map window at `pose` (map frame) as the matcher sees it
    (`MapWindowConfig`); training uses the same function on its map stores."""
    k = supersample
    w = np.asarray(map_source.window(pose.x, pose.y, pose.yaw, size_px * k, resolution_m / k), dtype=np.float32)
    if k > 1:
        # Max over each k x k block, as the maximum of its k^2 strided views: numpy's
        # reshape(...).max(axis=(1, 3)) gives the same and took ~40 x longer (docs/performance.md).
        blocks = w[0::k, 0::k].copy()
        for i in range(k):
            for j in range(k):
                if i or j:
                    np.maximum(blocks, w[i::k, j::k], out=blocks)
        w = blocks
    return (w > threshold).astype(np.float32)


class MapView:
    """The current map source (None until one arrives) and how its windows are read."""

    def __init__(self, source, cfg: MapWindowConfig | None = None) -> None:
        self.source = source
        self.cfg = cfg or MapWindowConfig()

    def window(self, pose: Pose2, size_px: int, resolution_m: float) -> np.ndarray:
        """The binary window of `size_px` at `resolution_m` centred at radar pose `pose`."""
        if self.source is None:
            raise BadInputError("no map source yet: a map store, or a window from the map server, is needed")
        return binary_window(self.source, pose, size_px, resolution_m, self.cfg.supersample, self.cfg.threshold)

    def covers(self, pose: Pose2, radius_m: float) -> bool:
        """Whether the source holds the map within `radius_m` of radar pose `pose` (a map store always
        does; a window from the map server only around its centre)."""
        if self.source is None:
            return False
        covers = getattr(self.source, "covers", None)
        return covers is None or bool(covers(pose.x, pose.y, radius_m))
