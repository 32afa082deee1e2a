"""Radar Cartesian BEV for the matcher, optionally motion compensated.

Without motion this is exactly `PolarScan.to_cartesian` (the Oxford SDK's sampling). With a
velocity, every BEV pixel is the point as seen at the scan's reference time `stamp_us`: the
azimuth that looked at it was measured at its own time t, when the sensor had moved by
(vx t, vy t, wz t) under constant velocity; the point is sampled in that sensor frame. This is the
same de-skew model as `PolarScan.motion_compensated` (which has no Doppler term), but evaluated
only at the W x W output pixels, which is far cheaper than resampling the whole polar scan
(65 k pixels instead of 1.5 M cells).

Doppler. An FMCW radar that sweeps its chirp measures range plus `beta` times the radial speed
(m per m/s; Navtech CTS350-X: beta = 0.049 s, Burnett et al. 2021). Driving forward, everything
ahead appears `beta * v` closer and everything behind as much farther: the scan is pushed back and
a scan-to-map match lands ahead of the truth (`beta * v / 2` for a uniform scene; measured +0.39 m
above 8 m/s for the handcrafted matcher on the urban drive) unless the shift is undone, which
`doppler_beta_s` does with the same velocity as the de-skew.
"""

from __future__ import annotations

import cv2
import numpy as np

from radar_lidar_loc.radar import PolarScan

_GRID_CACHE: dict = {}


def _pixel_points(res: float, width: int) -> tuple[np.ndarray, np.ndarray]:
    """REP-103 (x forward, y left) coordinates (m) of the SDK's pixel grid, each (W, W)."""
    key = (res, width)
    if key not in _GRID_CACHE:
        half = (width / 2.0 - 0.5) * res if width % 2 == 0 else (width // 2) * res
        coords = np.linspace(-half, half, width)
        right, fwd = np.meshgrid(coords, -coords)
        _GRID_CACHE[key] = (fwd.astype(np.float32), (-right).astype(np.float32))
    return _GRID_CACHE[key]


def _angle_cw(res: float, width: int) -> np.ndarray:
    """Clockwise angle from forward (rad) of every pixel of the grid, cached."""
    key = ("angle", res, width)
    if key not in _GRID_CACHE:
        px, py = _pixel_points(res, width)
        _GRID_CACHE[key] = np.mod(-np.arctan2(py, px), 2.0 * np.pi).astype(np.float32)
    return _GRID_CACHE[key]


def radar_bev(scan: PolarScan, resolution_m: float, width_px: int,
              velocity: tuple[float, float, float] | None = None, doppler_beta_s: float = 0.0) -> np.ndarray:
    """(W, W) float32 BEV of `scan` in the radar frame at `scan.stamp_us`.

    velocity: (vx m/s, vy m/s, wz rad/s) of the radar in its own frame during the sweep; None or
    zero gives `scan.to_cartesian(resolution_m, width_px)` unchanged.
    doppler_beta_s: the radar's range shift per radial speed (m per m/s); the static scene's
    radial speed under `velocity` is undone with it (0 = no Doppler correction).
    """
    if velocity is None or (abs(velocity[0]) + abs(velocity[1]) < 1e-3 and abs(velocity[2]) < 1e-4):
        return scan.to_cartesian(resolution_m, width_px)
    vx, vy, wz = (float(v) for v in velocity)
    a = scan.intensities.shape[0]
    az = scan.azimuths_cw_rad
    step = float(az[1] - az[0])
    t_rows = (scan.timestamps_us - scan.stamp_us).astype(np.float64) * 1e-6
    px, py = _pixel_points(float(resolution_m), int(width_px))
    # The azimuth (hence time) that saw a pixel is taken from the pixel's own direction: one
    # fixed-point step; the next step would move it by (motion during the sweep) / range, which
    # only matters within a few metres of the sensor. float32 throughout (this runs every scan).
    ang_cw = _angle_cw(float(resolution_m), int(width_px))
    row = np.clip((ang_cw - np.float32(az[0])) / np.float32(step), 0.0, a - 1.0)
    # Linear interpolation of the azimuth times at `row` (>= 0, so astype truncates to the floor);
    # np.interp gives the same and took ~10 x longer on this grid (float64 copies, a binary search).
    i0 = np.minimum(row.astype(np.int32), a - 2)
    t_rows32 = t_rows.astype(np.float32)
    t = t_rows32[i0] + (row - i0) * np.diff(t_rows32)[i0]
    th = np.float32(wz) * t
    dx, dy = px - np.float32(vx) * t, py - np.float32(vy) * t
    c, s = 1.0 - 0.5 * th * th, th  # cos/sin of the small sweep rotation (|th| < 0.1 rad)
    qx, qy = c * dx + s * dy, -s * dx + c * dy  # R(-th) (p - v t)
    # Range and clockwise bearing in one pass: OpenCV's polar transform of (x, -y), bearing in
    # [0, 2 pi) to within 0.01 deg (2 cm at 100 m; an azimuth bin is 0.9 deg), 60 x faster than
    # numpy's hypot and arctan2 (docs/performance.md).
    rng, ang_cw = cv2.cartToPolar(qx, -qy)
    if doppler_beta_s:
        # A static point at q has radial speed -(v . q) / |q|; it was measured at |q| + beta * that.
        rng = rng - np.float32(doppler_beta_s) * (np.float32(vx) * qx + np.float32(vy) * qy) / np.maximum(rng, 1e-3)
    map_u = ((rng - scan.range_resolution_m / 2.0) / scan.range_resolution_m).astype(np.float32)
    map_v = ((ang_cw - az[0]) / step + 1.0).astype(np.float32)
    return cv2.remap(scan.wrapped_rows(), map_u, map_v, cv2.INTER_LINEAR)
