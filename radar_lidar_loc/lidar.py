"""Lidar point clouds: height band, BEV occupancy rasters, ring x sector images.

Frames: functions take points in whatever frame the caller states (usually `base_link` of a pose,
or `map`); all of them use REP-103 axes (x forward, y left, z up) and metres.

Image conventions (docs/internal-api.md), shared with the radar so the two modalities line up:
- BEV: a W x W image, row 0 = forward (+x), column 0 = left (+y); with `c0 = (W - 1) / 2`, pixel
  (r, c) is the point `x = (c0 - r) * res`, `y = (c0 - c) * res`.
- Ring x sector: shape (rings, sectors); ring i covers range `[i, i+1) * max_range_m / rings`;
  sector j covers the angle measured CLOCKWISE from forward (seen from above)
  `[j, j+1) * 2*pi / sectors`, exactly as `PolarScan.to_ring_sector` bins radar azimuths.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from radar_lidar_loc.errors import BadInputError


@dataclass(frozen=True)
class HeightBand:
    """Which lidar points a radar would also see, as heights relative to the radar's mounting.

    `z_min_m` / `z_max_m` are metres above (positive) or below (negative) the radar's mounting
    height. The released radar-to-lidar code keeps points in a band such as 0.2..0.8 m in the
    radar frame on MulRan (REFERENCE.md); the radar's wide elevation beam (cosec^2 fill-in) sees
    low and high objects alike, so the default here is wider: -1.6..+1.1 m, which with the
    simulated radar at 1.9 m is 0.3..3.0 m above the ground (the band the simulator's training
    map windows use): it drops the ground and kerbs, keeps cars, walls, trunks, fences and poles,
    and leaves out roofs and tree crowns that the radar does not resolve.
    """

    z_min_m: float = -1.6
    z_max_m: float = 1.1

    def __post_init__(self) -> None:
        if not (np.isfinite(self.z_min_m) and np.isfinite(self.z_max_m)) or self.z_min_m >= self.z_max_m:
            raise BadInputError(f"height band needs finite z_min_m < z_max_m, got {self.z_min_m}, {self.z_max_m}")


def _check_points(points: np.ndarray, min_cols: int, what: str) -> np.ndarray:
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < min_cols:
        raise BadInputError(f"{what} must be an (N, >={min_cols}) array of points, got shape {pts.shape}")
    return pts


def height_band(points: np.ndarray, z_min: float, z_max: float) -> np.ndarray:
    """The rows of `points` (N, >=3) whose z (column 2, metres, caller's frame) is in [z_min, z_max).

    To apply a `HeightBand` to lidar-frame points, pass `z_min = radar_height - lidar_height +
    band.z_min_m` (heights above the ground), i.e. express the band in the lidar frame.
    """
    pts = _check_points(points, 3, "height_band input")
    z = pts[:, 2]
    return pts[(z >= z_min) & (z < z_max)]


def bev_pixel_indices(points_xy: np.ndarray, resolution_m: float, width_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Row and column (int64) of body-frame points (N, >=2) in the W x W BEV convention.

    Points that fall outside the image are dropped; returns (rows, cols) of the kept points.
    """
    pts = _check_points(points_xy, 2, "BEV points")
    if resolution_m <= 0 or width_px <= 0:
        raise BadInputError(f"BEV raster needs resolution_m > 0 and width_px > 0, got {resolution_m}, {width_px}")
    c0 = (width_px - 1) / 2.0
    rows = np.floor(c0 - pts[:, 0] / resolution_m + 0.5).astype(np.int64)
    cols = np.floor(c0 - pts[:, 1] / resolution_m + 0.5).astype(np.int64)
    keep = (rows >= 0) & (rows < width_px) & (cols >= 0) & (cols < width_px)
    return rows[keep], cols[keep]


def bev_counts(points_xy: np.ndarray, resolution_m: float, width_px: int) -> np.ndarray:
    """Points per pixel, (W, W) int32, body frame, BEV convention (row 0 = forward, col 0 = left)."""
    rows, cols = bev_pixel_indices(points_xy, resolution_m, width_px)
    flat = np.bincount(rows * width_px + cols, minlength=width_px * width_px)
    return flat.reshape(width_px, width_px).astype(np.int32)


def bev_occupancy(points_xy: np.ndarray, resolution_m: float, width_px: int, min_points: int = 1) -> np.ndarray:
    """Binary BEV occupancy (W, W) float32 in {0, 1}: 1 where a pixel holds >= `min_points` points."""
    return (bev_counts(points_xy, resolution_m, width_px) >= min_points).astype(np.float32)


def ring_sector_indices(points_xy: np.ndarray, rings: int, sectors: int,
                        max_range_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ring, sector, keep) of body-frame points (N, >=2).

    `keep` (N,) bool marks points with range < `max_range_m`; ring and sector are given for the kept
    points only. Sector = clockwise angle from forward, as `PolarScan.to_ring_sector`.
    """
    pts = _check_points(points_xy, 2, "ring x sector points")
    if rings <= 0 or sectors <= 0 or max_range_m <= 0:
        raise BadInputError("ring x sector needs positive rings, sectors, max_range_m; "
                            f"got {rings}, {sectors}, {max_range_m}")
    x = pts[:, 0].astype(np.float64)
    y = pts[:, 1].astype(np.float64)
    rng = np.hypot(x, y)
    keep = rng < max_range_m
    ring = np.minimum((rng[keep] * (rings / max_range_m)).astype(np.int64), rings - 1)
    # Clockwise angle from forward: REP-103 azimuth is counter-clockwise, so negate it.
    cw = np.mod(-np.arctan2(y[keep], x[keep]), 2.0 * np.pi)
    sector = np.floor(cw * (sectors / (2.0 * np.pi))).astype(np.int64) % sectors
    return ring, sector, keep


def ring_sector_counts(points_xy: np.ndarray, rings: int = 40, sectors: int = 120,
                       max_range_m: float = 80.0) -> np.ndarray:
    """Points per ring x sector cell, (rings, sectors) int32."""
    ring, sector, _ = ring_sector_indices(points_xy, rings, sectors, max_range_m)
    return np.bincount(ring * sectors + sector, minlength=rings * sectors).reshape(rings, sectors).astype(np.int32)


def ring_sector_occupancy(points_xy: np.ndarray, rings: int = 40, sectors: int = 120, max_range_m: float = 80.0,
                          min_points: int = 3, inner_rings_zeroed: int = 2) -> np.ndarray:
    """Lidar-submap place-recognition image, (rings, sectors) float32 in {0, 1}.

    A cell is 1 where it holds >= `min_points` points (after the caller's 0.5 m voxel
    downsampling, REFERENCE.md); the `inner_rings_zeroed` innermost rings (the default 2 rings of
    2 m = the inner 4 m, where the vehicle itself and the radar's near-range ring sit) are 0.
    Points: (N, >=2) in the submap's base_link (or radar) frame, metres.
    """
    counts = ring_sector_counts(points_xy, rings, sectors, max_range_m)
    occ = (counts >= min_points).astype(np.float32)
    occ[: max(0, int(inner_rings_zeroed))] = 0.0
    return occ


def scan_context_max_height(points: np.ndarray, rings: int = 40, sectors: int = 120, max_range_m: float = 80.0,
                            ground_z: float = 0.0) -> np.ndarray:
    """Scan Context image: max point height above `ground_z` per ring x sector cell, (rings, sectors) float32.

    Points (N, >=3) in a body frame, metres; heights are clipped at 0 (points below the ground
    count as 0) and empty cells are 0, as Scan Context does after lifting the cloud to the ground.
    """
    pts = _check_points(points, 3, "Scan Context points")
    ring, sector, keep = ring_sector_indices(pts, rings, sectors, max_range_m)
    h = np.maximum(pts[keep, 2].astype(np.float32) - np.float32(ground_z), 0.0)
    out = np.zeros(rings * sectors, dtype=np.float32)
    np.maximum.at(out, ring * sectors + sector, h)
    return out.reshape(rings, sectors)


def voxel_downsample(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """One point per occupied voxel (the voxel centre), (M, 3) float32; columns x, y, z only.

    Used before counting points per ring x sector cell, so a cell's count says how much of it is
    occupied rather than how close the sensor was.
    """
    pts = _check_points(points, 3, "voxel_downsample input")
    if voxel_m <= 0:
        raise BadInputError(f"voxel size must be positive, got {voxel_m}")
    if len(pts) == 0:
        return np.zeros((0, 3), dtype=np.float32)
    # Per-column work: reductions over a short inner axis are slow in numpy.
    cols = [np.floor(pts[:, k] * (1.0 / voxel_m)).astype(np.int64) for k in range(3)]
    lo = [int(c.min()) for c in cols]
    dims = tuple(int(c.max()) - c_lo + 1 for c, c_lo in zip(cols, lo, strict=True))
    if dims[0] * dims[1] * dims[2] <= _DENSE_LIMIT:
        # Dense occupancy grid over the points' box: O(N), no sort.
        flat = ((cols[0] - lo[0]) * dims[1] + (cols[1] - lo[1])) * dims[2] + (cols[2] - lo[2])
        occ = np.zeros(dims[0] * dims[1] * dims[2], dtype=bool)
        occ[flat] = True
        uniq = np.stack(np.unravel_index(np.flatnonzero(occ), dims), axis=1) + np.array(lo)
    else:
        uniq = _unpack(np.unique(_pack(np.stack(cols, axis=1))), 3)
    return ((uniq + 0.5) * voxel_m).astype(np.float32)


def max_height_cells(points: np.ndarray, cell_m: float) -> np.ndarray:
    """Per 2D cell, (M, 3) float32 rows (cell centre x, cell centre y, max z) of the points (N, >=3)."""
    pts = _check_points(points, 3, "max_height_cells input")
    if cell_m <= 0:
        raise BadInputError(f"cell size must be positive, got {cell_m}")
    if len(pts) == 0:
        return np.zeros((0, 3), dtype=np.float32)
    cx = np.floor(pts[:, 0] * (1.0 / cell_m)).astype(np.int64)
    cy = np.floor(pts[:, 1] * (1.0 / cell_m)).astype(np.int64)
    lo = (int(cx.min()), int(cy.min()))
    dims = (int(cx.max()) - lo[0] + 1, int(cy.max()) - lo[1] + 1)
    z = pts[:, 2].astype(np.float32)
    if dims[0] * dims[1] <= _DENSE_LIMIT:
        flat = (cx - lo[0]) * dims[1] + (cy - lo[1])
        zmax = np.full(dims[0] * dims[1], -np.inf, dtype=np.float32)
        np.maximum.at(zmax, flat, z)
        cells = np.flatnonzero(zmax > -np.inf)
        uniq = np.stack(np.unravel_index(cells, dims), axis=1) + np.array(lo)
        zc = zmax[cells]
    else:
        uniq_keys, inv = np.unique(_pack(np.stack([cx, cy], axis=1)), return_inverse=True)
        uniq = _unpack(uniq_keys, 2)
        zc = np.full(len(uniq), -np.inf, dtype=np.float32)
        np.maximum.at(zc, inv.reshape(-1), z)
    out = np.empty((len(uniq), 3), dtype=np.float32)
    out[:, :2] = (uniq + 0.5) * cell_m
    out[:, 2] = zc
    return out


# Largest box (cells) the O(N) dense-grid paths allocate (bytes: 1 per voxel, 4 per 2D cell).
_DENSE_LIMIT = 1 << 24


# Integer cell coordinates packed into one int64 (21 bits each, offset so negatives fit), so
# np.unique runs on a flat array (much faster than unique over rows). +-2^20 cells of 0.25 m or
# more covers +-262 km around the map origin.
_BITS = 21
_OFFSET = 1 << (_BITS - 1)
_MASK = (1 << _BITS) - 1


def _pack(keys: np.ndarray) -> np.ndarray:
    if keys.size and (keys.min() < -_OFFSET or keys.max() >= _OFFSET):
        raise BadInputError("points are too far from the origin (beyond +-2^20 cells) to grid")
    out = np.zeros(len(keys), dtype=np.int64)
    for k in range(keys.shape[1]):
        out |= (keys[:, k] + _OFFSET) << (_BITS * k)
    return out


def _unpack(packed: np.ndarray, dims: int) -> np.ndarray:
    out = np.empty((len(packed), dims), dtype=np.int64)
    for k in range(dims):
        out[:, k] = ((packed >> (_BITS * k)) & _MASK) - _OFFSET
    return out
