"""A map source over one axis-aligned occupancy grid (the tracker node's `/map/local`).

Grid convention (nav_msgs/OccupancyGrid, as `mapping.store.GridWindow`): `data` (height, width)
int8 row-major from the origin corner; cell (row i, column j) covers map-frame
x in [origin_x + j res, origin_x + (j + 1) res), y in [origin_y + i res, ...); values 0..100 are
occupancy in percent, -1 unknown. The origin's orientation must be the identity (yaw 0).
`window` gives the same BEV view as `MapStore.window`: occupancy in [0, 1], unknown and outside = 0.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import quaternion_to_yaw


class OccupancyGridMap:
    """`window(x, y, yaw, size_px, resolution_m)` over an occupancy grid (see module docstring)."""

    def __init__(self, occupancy: np.ndarray, origin_x: float, origin_y: float, resolution_m: float) -> None:
        occ = np.asarray(occupancy)
        if occ.ndim != 2 or min(occ.shape) == 0:
            raise BadInputError(f"occupancy grid must be a non-empty 2D array, got shape {occ.shape}")
        if not (resolution_m > 0 and math.isfinite(resolution_m)):
            raise BadInputError(f"occupancy grid resolution must be > 0, got {resolution_m}")
        if not (math.isfinite(origin_x) and math.isfinite(origin_y)):
            raise BadInputError("occupancy grid origin must be finite")
        values = occ.astype(np.float32)
        values[occ < 0] = 0.0  # unknown -> free, as MapStore.window treats area outside the map
        self.image = np.clip(values / 100.0, 0.0, 1.0)
        self.origin_x, self.origin_y, self.resolution_m = float(origin_x), float(origin_y), float(resolution_m)

    @staticmethod
    def from_msg_fields(frame_id: str, width: int, height: int, resolution: float, origin_x: float, origin_y: float,
                        origin_q, data: np.ndarray) -> OccupancyGridMap:
        """Validate OccupancyGrid fields (frame `map`, identity origin rotation, size) and build."""
        if frame_id != "map":
            raise BadInputError(f"occupancy grid header.frame_id is '{frame_id}', expected 'map'")
        if width <= 0 or height <= 0 or data.size != width * height:
            raise BadInputError(f"occupancy grid has {data.size} cells, info says {width} x {height}")
        yaw = quaternion_to_yaw(origin_q.x, origin_q.y, origin_q.z, origin_q.w)
        if abs(yaw) > 1e-6:
            raise BadInputError(f"occupancy grid origin is rotated by {math.degrees(yaw):.2f} deg: only axis-aligned grids")
        return OccupancyGridMap(data.reshape(height, width), origin_x, origin_y, resolution)

    def covers(self, x: float, y: float, radius_m: float) -> bool:
        """Whether the grid holds the square of half-width `radius_m` around (x, y) (map frame, m):
        beyond the grid nothing is known, so a match there would read no map."""
        h, w = self.image.shape
        g = self.resolution_m
        return (x - radius_m >= self.origin_x and x + radius_m <= self.origin_x + w * g
                and y - radius_m >= self.origin_y and y + radius_m <= self.origin_y + h * g)

    def window(self, x: float, y: float, yaw: float, size_px: int, resolution_m: float) -> np.ndarray:
        """(W, W) float32 BEV around the pose (map frame), row 0 = forward, column 0 = left."""
        if size_px <= 0 or not resolution_m > 0:
            raise BadInputError(f"window needs size_px > 0 and resolution_m > 0, got {size_px}, {resolution_m}")
        c, s = math.cos(yaw), math.sin(yaw)
        c0 = (size_px - 1) / 2.0
        r, col = np.meshgrid(np.arange(size_px, dtype=np.float64), np.arange(size_px, dtype=np.float64), indexing="ij")
        bx, by = (c0 - r) * resolution_m, (c0 - col) * resolution_m
        mx = x + c * bx - s * by
        my = y + s * bx + c * by
        g = self.resolution_m
        map_col = ((mx - self.origin_x) / g - 0.5).astype(np.float32)
        map_row = ((my - self.origin_y) / g - 0.5).astype(np.float32)
        src = self.image
        if resolution_m > 1.5 * g:  # coarser output: area-average first so thin walls survive
            k = int(round(resolution_m / g))
            src = cv2.blur(src, (k, k))
        return cv2.remap(src, map_col, map_row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
