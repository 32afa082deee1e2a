"""Synthetic worlds for the tracking tests: a map raster, BEV windows and polar radar scans of it.

The world is a map-frame raster `world[ix, iy]` covering the point (ix * res, iy * res), drawn
with random box outlines (walls, cars). Radar scans sample it along the Oxford azimuth rays, so the
real `PolarScan -> to_cartesian` path is exercised.
"""

from __future__ import annotations

import cv2
import numpy as np

from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.radar import PolarScan

RES = 0.5


def make_world(seed: int, size: int = 1200, boxes: int = 900) -> np.ndarray:
    rng = np.random.default_rng(seed)
    w = np.zeros((size, size), np.float32)
    for _ in range(boxes):
        x, y = rng.integers(0, size, 2)
        a, b = rng.integers(2, 14, 2)
        box = cv2.boxPoints(((float(y), float(x)), (float(a), float(b)), float(rng.uniform(0, 180)))).astype(np.int32)
        cv2.polylines(w, [box], True, 1.0, 1)
    return w


def window(world: np.ndarray, pose: Pose2, size: int, res: float = RES) -> np.ndarray:
    """BEV window of the world at `pose` (docs/internal-api.md convention)."""
    c0 = (size - 1) / 2
    r, c = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
    xb, yb = (c0 - r) * res, (c0 - c) * res
    ca, sa = np.cos(pose.yaw), np.sin(pose.yaw)
    px = pose.x + ca * xb - sa * yb
    py = pose.y + sa * xb + ca * yb
    return cv2.remap(world, (py / RES).astype(np.float32), (px / RES).astype(np.float32), cv2.INTER_LINEAR)


class WorldMap:
    """A map source with the `MapStore.window` signature over a synthetic world."""

    def __init__(self, world: np.ndarray) -> None:
        self.world = world
        self.calls = 0

    def window(self, x: float, y: float, yaw: float, size_px: int, resolution_m: float) -> np.ndarray:
        self.calls += 1
        return window(self.world, Pose2(x, y, yaw), size_px, resolution_m)


def radar_scan(world: np.ndarray, pose: Pose2, stamp_us: int, rng: np.random.Generator,
               bins: int = 1600, range_res: float = 0.0432 * 2) -> PolarScan:
    """A polar scan of the world from `pose` (radar frame), 400 azimuths, speckle and noise floor."""
    a = 400
    enc = np.round(np.arange(a) * 5600 / a).astype(np.uint16)
    az = -enc.astype(np.float64) * 2 * np.pi / 5600  # REP-103
    rng_m = (np.arange(bins) + 0.5) * range_res
    ang = pose.yaw + az[:, None]
    px = pose.x + rng_m[None] * np.cos(ang)
    py = pose.y + rng_m[None] * np.sin(ang)
    vals = cv2.remap(cv2.GaussianBlur(world, (3, 3), 0.7), (py / RES).astype(np.float32),
                     (px / RES).astype(np.float32), cv2.INTER_LINEAR)
    vals = vals * rng.uniform(0.4, 1.0, vals.shape) + rng.uniform(0.0, 0.08, vals.shape)
    stamps = stamp_us + np.round((np.arange(a) - a // 2) * 250000 / a).astype(np.int64)
    return PolarScan(np.clip(vals, 0, 1).astype(np.float32), stamps, enc, range_res, 5600)


class KeyframeGlobalLocalizer:
    """A small global localizer for the tests: the handcrafted matcher tried at each keyframe of
    a keyframe list (pose of the mapping drive), the most confident match wins."""

    def __init__(self, world: np.ndarray, keyframes: list[Pose2], min_confidence: float = 0.3) -> None:
        from radar_lidar_loc.tracking.matcher import Matcher, RawEmbedder

        self.world = world
        self.keyframes = keyframes
        self.matcher = Matcher(RawEmbedder())
        self.min_confidence = min_confidence
        self.calls = 0

    def localize(self, scan: PolarScan, base_to_radar: Pose2 = Pose2()):
        from radar_lidar_loc.place_recognition.localizer import GlobalPose

        self.calls += 1
        bev = scan.to_cartesian(RES, 256)
        best = None
        for kf in self.keyframes:
            radar_kf = kf @ base_to_radar
            self.matcher.set_map(window(self.world, radar_kf, 384), radar_kf)
            r = self.matcher.match(bev, radar_kf)
            if not r.at_edge and (best is None or r.confidence > best.confidence):
                best = r
        if best is None:
            return GlobalPose(Pose2(), np.eye(3), 0.0, False, "no keyframe matched inside its search range")
        pose = best.pose @ base_to_radar.inverse()
        ok = best.confidence >= self.min_confidence
        return GlobalPose(pose, np.diag([0.5, 0.5, 0.001]), -best.confidence, ok, f"confidence {best.confidence:.2f}")
