"""A Cartesian embedding around the sensor resampled to a ring x sector image.

The joint place-recognition head (`nn.joint_head`, docs/place_recognition.md, "One network for
both jobs") describes a place from the tracking net's embedding of the radar BEV or of a map
window, both in the sensor frame on the tracking matcher's pixel grid (`tracking.bev`: row 0 is
forward, column 0 is left, `resolution_m` per pixel, the sensor at the image centre). Here that
embedding becomes the place-recognition layout (docs/internal-api.md): ring i covers ranges
[i, i + 1) * max_range_m / rings, sector j the clockwise angles [j, j + 1) * 2 pi / sectors from
forward, so a yaw of the sensor is a circular shift along sectors, as in
`PolarScan.to_ring_sector`. Each cell is the mean of `supersample` x `supersample` bilinear
samples spread over it (the outer sectors are ~3 m wide against 0.5 m pixels: one sample per cell
would alias).
"""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np

from radar_lidar_loc.errors import BadInputError


@lru_cache(maxsize=8)
def _sample_maps(width_px: int, resolution_m: float, rings: int, sectors: int, max_range_m: float,
                 supersample: int) -> tuple[np.ndarray, np.ndarray]:
    """cv2.remap's (column, row) maps, (rings * s, sectors * s) float32, of the samples in each cell."""
    s = supersample
    rho = (np.arange(rings * s) + 0.5) * (max_range_m / (rings * s))
    cw = (np.arange(sectors * s) + 0.5) * (2.0 * math.pi / (sectors * s))
    x = rho[:, None] * np.cos(cw)[None, :]        # forward (m)
    y = -rho[:, None] * np.sin(cw)[None, :]       # left (m): clockwise angles point right
    half = (width_px / 2.0 - 0.5) * resolution_m  # the centre of pixel 0 (tracking.bev's grid)
    col = (half - y) / resolution_m
    row = (half - x) / resolution_m
    return col.astype(np.float32), row.astype(np.float32)


def polar_features(embedding: np.ndarray, resolution_m: float, rings: int, sectors: int, max_range_m: float,
                   supersample: int = 4) -> np.ndarray:
    """(C, W, W) Cartesian embedding, sensor at the centre -> (C, rings, sectors) float32.

    Args:
        embedding: the tracking net's output for a radar BEV or a map window (sensor frame).
        resolution_m: its pixel size (m); max_range_m must lie inside the image (<= W / 2 pixels).
        rings, sectors: the output grid (module docstring); supersample: samples per cell and axis.
    """
    emb = np.asarray(embedding, dtype=np.float32)
    if emb.ndim != 3 or emb.shape[1] != emb.shape[2]:
        raise BadInputError(f"polar features need a (C, W, W) embedding, got {emb.shape}")
    w = emb.shape[1]
    if rings < 1 or sectors < 1 or supersample < 1 or not max_range_m > 0:
        raise BadInputError(f"polar features need positive rings, sectors, supersample and range, got {rings}, "
                            f"{sectors}, {supersample}, {max_range_m}")
    if max_range_m > (w / 2.0 - 1.0) * resolution_m:
        raise BadInputError(f"polar range {max_range_m} m exceeds the {w} px image at {resolution_m} m per pixel")
    col, row = _sample_maps(w, float(resolution_m), rings, sectors, float(max_range_m), supersample)
    out = np.empty((emb.shape[0], rings, sectors), np.float32)
    s = supersample
    # cv2.remap takes up to 4 channels per call, channels last.
    for c0 in range(0, emb.shape[0], 4):
        part = np.ascontiguousarray(emb[c0:c0 + 4].transpose(1, 2, 0))
        samples = cv2.remap(part, col, row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        samples = samples.reshape(rings * s, sectors * s, -1)
        cells = samples.reshape(rings, s, sectors, s, -1).mean(axis=(1, 3))
        out[c0:c0 + 4] = cells.transpose(2, 0, 1)
    return out
