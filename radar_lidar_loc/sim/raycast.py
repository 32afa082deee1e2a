"""Vectorised 2.5D ray marching shared by the lidar and radar simulators.

A horizontal ray from a sensor position samples the world rasters at fixed range steps; every
elevation angle of that azimuth shares the same height profile (the 2.5D trick), so one march
serves all lidar beams or all radar elevation slabs of an azimuth. Map frame, metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from radar_lidar_loc.sim import materials as M
from radar_lidar_loc.sim.cars import CAR_CLEARANCE_M, Boxes
from radar_lidar_loc.sim.world import GROUND_RES_M, HEIGHT_UNIT_M, World


@dataclass
class Profile:
    """Per ray (R) and range sample (S): absolute heights (m, map z) and materials.

    `occupied` marks samples holding an object; `z_lo`/`z_hi` are meaningful only there.
    `ground_z` is the ground height below each sample, `ground_material` its ground id.
    `cell` is the flat raster index of each sample (-1 outside the world).
    """

    ranges_m: np.ndarray  # (S,) distance of each sample from the ray origin
    z_lo: np.ndarray  # (R, S) float32
    z_hi: np.ndarray  # (R, S) float32
    material: np.ndarray  # (R, S) uint8
    ground_z: np.ndarray  # (R, S) float32
    ground_material: np.ndarray  # (R, S) uint8
    cell: np.ndarray  # (R, S) int64

    @property
    def occupied(self) -> np.ndarray:
        return self.material != M.EMPTY


def march(world: World, origins: np.ndarray, angles: np.ndarray, step_m: float, n_samples: int,
          start_m: float = 0.0) -> Profile:
    """Sample the world along rays from `origins` (R, 2) at map-frame `angles` (R,) (radians).

    Sample k lies at range `start_m + (k + 0.5) * step_m`.
    """
    origins = np.asarray(origins, dtype=np.float64).reshape(-1, 2)
    angles = np.asarray(angles, dtype=np.float64).reshape(-1)
    ranges = (start_m + (np.arange(n_samples) + 0.5) * step_m).astype(np.float32)
    inv_res = 1.0 / world.resolution_m
    cx = (np.cos(angles) * inv_res).astype(np.float32)
    cy = (np.sin(angles) * inv_res).astype(np.float32)
    # Pixel coordinates of every sample (float32 keeps the arrays small and fast).
    fx = (origins[:, 0:1] * inv_res).astype(np.float32) + cx[:, None] * ranges[None, :]
    fy = (origins[:, 1:2] * inv_res).astype(np.float32) + cy[:, None] * ranges[None, :]
    h, w = world.z_hi.shape
    j = np.floor(fx).astype(np.int64)
    i = np.floor(fy).astype(np.int64)
    inside = (i >= 0) & (i < h) & (j >= 0) & (j < w)
    cell = np.where(inside, i * w + j, 0)
    mat = world.material.reshape(-1)[cell]
    mat[~inside] = M.EMPTY
    z_lo = world.z_lo.reshape(-1)[cell].astype(np.float32) * HEIGHT_UNIT_M
    z_hi = world.z_hi.reshape(-1)[cell].astype(np.float32) * HEIGHT_UNIT_M
    scale = int(round(GROUND_RES_M / world.resolution_m))
    hg, wg = world.ground_z.shape
    gcell = np.minimum(i // scale, hg - 1) * wg + np.minimum(j // scale, wg - 1)
    gcell = np.where(inside, gcell, 0)
    ground_z = world.ground_z.reshape(-1)[gcell]
    ground_mat = world.ground_material.reshape(-1)[gcell]
    ground_z[~inside] = 0.0
    ground_mat[~inside] = M.GRASS
    z_lo += ground_z
    z_hi += ground_z
    cell[~inside] = -1
    return Profile(ranges, z_lo, z_hi, mat, ground_z, ground_mat, cell)


def overlay_boxes(profile: Profile, origins: np.ndarray, angles: np.ndarray, boxes: Boxes) -> None:
    """Write car boxes into the profile in place (analytic ray/box intersection in 2D)."""
    if len(boxes) == 0:
        return
    origins = np.asarray(origins, dtype=np.float64).reshape(-1, 2)
    dx, dy = np.cos(angles)[:, None], np.sin(angles)[:, None]
    c, s = np.cos(boxes.yaw)[None, :], np.sin(boxes.yaw)[None, :]
    # Ray origin and direction in each box's frame: (R, K).
    ox = origins[:, 0:1] - boxes.x[None, :]
    oy = origins[:, 1:2] - boxes.y[None, :]
    lox, loy = c * ox + s * oy, -s * ox + c * oy
    ldx, ldy = c * dx + s * dy, -s * dx + c * dy
    with np.errstate(divide="ignore", invalid="ignore"):
        tx1 = (-boxes.half_length[None, :] - lox) / ldx
        tx2 = (boxes.half_length[None, :] - lox) / ldx
        ty1 = (-boxes.half_width[None, :] - loy) / ldy
        ty2 = (boxes.half_width[None, :] - loy) / ldy
    tmin = np.maximum(np.minimum(tx1, tx2), np.minimum(ty1, ty2))
    tmax = np.minimum(np.maximum(tx1, tx2), np.maximum(ty1, ty2))
    hit = (tmax >= np.maximum(tmin, 0.0)) & np.isfinite(tmin) & np.isfinite(tmax)
    r_idx, k_idx = np.nonzero(hit)
    if len(r_idx) == 0:
        return
    ranges = profile.ranges_m
    step = float(ranges[1] - ranges[0]) if len(ranges) > 1 else 1.0
    start = float(ranges[0]) - step / 2
    s0 = np.floor((np.maximum(tmin[r_idx, k_idx], 0.0) - start) / step).astype(np.int64)
    s1 = np.floor((tmax[r_idx, k_idx] - start) / step).astype(np.int64)
    n_s = len(ranges)
    keep = (s0 < n_s) & (s1 >= 0)
    r_idx, k_idx, s0, s1 = r_idx[keep], k_idx[keep], np.clip(s0[keep], 0, n_s - 1), np.clip(s1[keep], 0, n_s - 1)
    counts = s1 - s0 + 1
    rows = np.repeat(r_idx, counts)
    cars = np.repeat(k_idx, counts)
    offs = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    cols = np.repeat(s0, counts) + offs
    g = profile.ground_z[rows, cols]
    profile.z_lo[rows, cols] = g + CAR_CLEARANCE_M
    profile.z_hi[rows, cols] = g + boxes.height[cars].astype(np.float32)
    profile.material[rows, cols] = M.CAR
