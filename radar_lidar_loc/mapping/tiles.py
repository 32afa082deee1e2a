"""The map store's tile grid: tile ids, the pixel <-> map-frame convention, the 8-bit encoding.

Convention (written into every `map.yaml`): tiles are squares of `tile_size_m` on a grid anchored
at the map-frame origin, tile (i, j) has `min_x = i * tile_size_m`, `min_y = j * tile_size_m`
and id `x{i}_y{j}`. Each tile is an S x S 8-bit PNG, S = tile_size_m / resolution_m, "north-up":
pixel (row r, column c) covers

    x in [min_x + c * res, min_x + (c + 1) * res)
    y in [min_y + (S - 1 - r) * res, min_y + (S - r) * res)

so column grows with +x, row 0 is the tile's +y edge, and the PNG looks like the map seen from
above with +x to the right and +y up. Pixel centres sit at half-pixel offsets.

Encoding ("scan_hits_saturating"): value = round(255 * min(hits, saturation) / saturation), where
hits is the number of lidar scans that put at least one in-band point into the pixel. Readers use
value / 255 as the occupancy in [0, 1]. The encoding is exactly invertible below saturation, which
lets the builder write a tile out and read it back when the drive returns to it.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from radar_lidar_loc.errors import BadMapError

TILE_ID_RE = re.compile(r"^x(-?\d+)_y(-?\d+)$")
ENCODING_NAME = "scan_hits_saturating"


def tile_id(i: int, j: int) -> str:
    """Id of grid tile (i, j)."""
    return f"x{int(i)}_y{int(j)}"


def parse_tile_id(tid: str) -> tuple[int, int]:
    """(i, j) of a tile id; raises `BadMapError` for anything not of the form `x<i>_y<j>`."""
    m = TILE_ID_RE.match(str(tid))
    if not m:
        raise BadMapError(f"tile id '{tid}' is not of the form x<i>_y<j>: the map.yaml tile list is corrupt")
    return int(m.group(1)), int(m.group(2))


@dataclass(frozen=True)
class TileGrid:
    """Geometry of the tile grid: `resolution_m` per pixel, `tile_size_m` per tile side."""

    resolution_m: float = 0.25
    tile_size_m: float = 100.0

    def __post_init__(self) -> None:
        if not (self.resolution_m > 0 and self.tile_size_m > 0):
            raise BadMapError(f"resolution_m and tile_size_m must be positive, got {self.resolution_m}, "
                              f"{self.tile_size_m}")
        px = self.tile_size_m / self.resolution_m
        if abs(px - round(px)) > 1e-6:
            raise BadMapError(f"tile_size_m {self.tile_size_m} is not a whole number of {self.resolution_m} m pixels")

    @property
    def tile_px(self) -> int:
        """Tile side in pixels."""
        return int(round(self.tile_size_m / self.resolution_m))

    def tile_of(self, x: float, y: float) -> tuple[int, int]:
        """Grid index (i, j) of the tile holding map-frame point (x, y) (metres)."""
        return math.floor(x / self.tile_size_m), math.floor(y / self.tile_size_m)

    def global_pixels(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Global pixel indices (gx along +x, gy along +y; int64) of map-frame points (N, >=2)."""
        gx = np.floor(xy[:, 0] / self.resolution_m).astype(np.int64)
        gy = np.floor(xy[:, 1] / self.resolution_m).astype(np.int64)
        return gx, gy

    def split_global(self, gx: np.ndarray, gy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Global pixel indices -> (tile i, tile j, row, col) in the north-up tile convention."""
        s = self.tile_px
        ti = np.floor_divide(gx, s)
        tj = np.floor_divide(gy, s)
        col = gx - ti * s
        row = (s - 1) - (gy - tj * s)
        return ti, tj, row, col


def encode_hits(hits: np.ndarray, saturation: int) -> np.ndarray:
    """Scan-hit counts -> 8-bit tile values (see module docstring)."""
    h = np.minimum(hits.astype(np.int32), saturation)
    return np.rint(h * (255.0 / saturation)).astype(np.uint8)


def decode_hits(values: np.ndarray, saturation: int) -> np.ndarray:
    """8-bit tile values -> scan-hit counts (uint8), the exact inverse of `encode_hits` up to saturation."""
    return np.rint(values.astype(np.float32) * (saturation / 255.0)).astype(np.uint8)


def write_png(path: Path, image: np.ndarray) -> None:
    """Write an 8-bit single-channel PNG (lossless)."""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image, dtype=np.uint8), [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise BadMapError(f"could not encode tile image for {path}")
    Path(path).write_bytes(buf.tobytes())


def read_tile_png(path: Path, tid: str, tile_px: int) -> np.ndarray:
    """Read tile `tid` from `path` as (S, S) uint8; `BadMapError` naming the tile if missing,
    truncated, corrupt or of the wrong size."""
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as exc:
        raise BadMapError(f"map tile '{tid}' ({path}) cannot be read: {exc}; rebuild the map with rll build-map")\
            from exc
    # A truncated PNG may still decode partially; its IEND chunk is the reliable end marker.
    if len(data) < 20 or data[:8].tobytes() != b"\x89PNG\r\n\x1a\n" or data[-8:-4].tobytes() != b"IEND":
        raise BadMapError(f"map tile '{tid}' ({path}) is truncated or not a PNG; rebuild the map with rll build-map")
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise BadMapError(f"map tile '{tid}' ({path}) is corrupt (PNG does not decode); rebuild the map")
    if img.dtype != np.uint8 or img.shape != (tile_px, tile_px):
        raise BadMapError(f"map tile '{tid}' ({path}) is {img.dtype} {img.shape}, expected uint8 "
                          f"({tile_px}, {tile_px}) per map.yaml")
    return img
