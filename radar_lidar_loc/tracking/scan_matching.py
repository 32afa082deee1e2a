"""A radar scan matched against the map around a base_link pose: what tracking and hypothesis
verification both do.

Frames: base poses are base_link in `map`; the radar sits at `base_to_radar` E on the vehicle, so
a base pose P_b is searched as the radar pose P_b @ E, and the matched radar pose T_r gives the
base pose T_r @ E^-1, the match's covariance carried through the Jacobians of both compositions.
Velocities are base_link's (vx m/s, vy m/s, wz rad/s) in its own frame.
"""

from __future__ import annotations

import math

import numpy as np

from radar_lidar_loc.geometry import Pose2, compose_jacobian_left, rot3
from radar_lidar_loc.radar import CTS350X_DOPPLER_BETA_S, PolarScan
from radar_lidar_loc.tracking.bev import radar_bev
from radar_lidar_loc.tracking.map_window import MapView
from radar_lidar_loc.tracking.matcher import (
    EmbeddedScan,
    LearnedEmbedder,
    Matcher,
    MatcherConfig,
    MatchResult,
    RawEmbedder,
)
from radar_lidar_loc.tracking.window_embeddings import VerificationWindows


def make_embedder(cfg):
    """The matcher's embedder for `cfg.method` ("handcrafted", or the learned one with
    `cfg.weights`, "" = shipped; loads the weights)."""
    if cfg.method == "handcrafted":
        return RawEmbedder()
    from radar_lidar_loc.nn.onnx_net import OnnxNet
    from radar_lidar_loc.nn.specs import DEFAULT_TRACKING_WEIGHTS
    from radar_lidar_loc.nn.weights import set_threads

    set_threads()
    return LearnedEmbedder(OnnxNet(cfg.weights or DEFAULT_TRACKING_WEIGHTS, "tracking"))


class ScanMatcher:
    """The tracking matcher on the map: one embedded map window (the anchor), scans matched at base poses.

    motion_compensation: de-skew each BEV with the velocity given; doppler_beta_s: the radar's
    Doppler range shift (s), undone only when the network was trained with it undone (its weights'
    record; the handcrafted matcher always).
    """

    def __init__(self, embedder, matcher_cfg: MatcherConfig, map_view: MapView, base_to_radar: Pose2 = Pose2(),
                 motion_compensation: bool = True, doppler_beta_s: float = CTS350X_DOPPLER_BETA_S) -> None:
        self.matcher = Matcher(embedder, matcher_cfg)
        self.cfg = matcher_cfg
        self.map = map_view
        self.base_to_radar = base_to_radar
        self.motion_compensation = motion_compensation
        corrected = getattr(embedder, "doppler_corrected", True)
        self.doppler_beta_s = doppler_beta_s if motion_compensation and corrected else 0.0

    @property
    def embedder(self):
        return self.matcher.embedder

    def warm_up(self) -> None:
        """Run the network at each image size it will see, so the first real scan does not pay
        the runtime's first-call set-up for that size."""
        for size, kind in ((self.cfg.radar_px, "radar"), (self.cfg.anchor_px, "map")):
            for _ in range(2):
                self.embedder.embed(np.zeros((size, size), np.float32), kind)

    def clear(self) -> None:
        """Drop the embedded window (a new map source, or the anchor left where the track is not)."""
        self.matcher.clear_map()

    def map_radius_m(self) -> float:
        """Radius (m) around the radar that a match reads from the map: the scored disc plus the search."""
        return (self.cfg.disc_radius_px + self.cfg.search_px) * self.cfg.resolution_m

    def covers(self, base: Pose2) -> bool:
        """Whether the map source holds what a match at base pose `base` reads."""
        return self.map.covers(base @ self.base_to_radar, self.map_radius_m())

    def radar_velocity(self, base_velocity) -> tuple[float, float, float]:
        """base_link's velocity (own frame) carried to the radar, in the radar frame."""
        vx, vy, wz = base_velocity
        e = self.base_to_radar
        vrx, vry = vx - wz * e.y, vy + wz * e.x
        c, s = math.cos(e.yaw), math.sin(e.yaw)
        return (c * vrx + s * vry, -s * vrx + c * vry, wz)

    def bev(self, scan: PolarScan, width_px: int, base_velocity) -> np.ndarray:
        """The scan's BEV (radar frame) as the matcher sees it: de-skewed with `base_velocity` when
        motion compensation is on, the Doppler shift undone as the weights expect."""
        v = self.radar_velocity(base_velocity) if self.motion_compensation else None
        return radar_bev(scan, self.cfg.resolution_m, width_px, v, self.doppler_beta_s)

    def window(self, radar_pose: Pose2, size_px: int) -> np.ndarray:
        """The binary map window of `size_px` at the matcher's resolution around a radar pose."""
        return self.map.window(radar_pose, size_px, self.cfg.resolution_m)

    def _set_window(self, radar_pose: Pose2, size_px: int, windows: VerificationWindows | None) -> None:
        """The matcher's window for `radar_pose`: an embedded one that serves it, else fetched there."""
        hit = windows.lookup(radar_pose) if windows is not None else None
        if hit is not None:
            self.matcher.set_map_side(*hit)
            return
        self.matcher.set_map(self.window(radar_pose, size_px), radar_pose)
        side = self.matcher.map_side
        if windows is not None and side is not None:
            windows.remember(side, radar_pose)

    def embed(self, bev: np.ndarray) -> EmbeddedScan:
        """`bev` (`self.bev`'s) embedded once for several `match_at` calls."""
        return self.matcher.embed_scan(bev)

    def match_at(self, scan: np.ndarray | EmbeddedScan, base: Pose2, refine: bool,
                 window_px: int | None = None, snap: bool = False,
                 windows: VerificationWindows | None = None) -> tuple[MatchResult, Pose2, np.ndarray]:
        """Match `scan` (the scan's BEV, `self.bev`, or that BEV embedded, `self.embed`) around base
        pose `base`, a map window of `window_px` (None = `anchor_px`) fetched there when the current
        one does not reach -> (match, matched base pose, its 3x3 covariance). `refine`: match once
        more from the result when it lands at the search edge. `snap`: `Matcher.match`'s.
        `windows`: windows embedded beforehand, used instead of a fetch where one serves the pose
        (a window fetched and embedded here is added to them)."""
        if not isinstance(scan, EmbeddedScan):
            scan = self.embed(scan)
        size = window_px or self.cfg.anchor_px
        predicted_radar = base @ self.base_to_radar
        if self.matcher.needs_map(predicted_radar):
            self._set_window(predicted_radar, size, windows)
        match = self.matcher.match(scan, predicted_radar, snap)
        if refine and match.at_edge:
            if self.matcher.needs_map(match.pose):
                self._set_window(match.pose, size, windows)
            match = self.matcher.match(scan, match.pose, snap)
        # Offset covariance -> radar pose (rotate by the predicted yaw) -> base pose (T_r @ E^-1).
        e_inv = self.base_to_radar.inverse()
        j1 = rot3(match.pose.yaw - float(match.offset[2]))
        j2 = compose_jacobian_left(match.pose, e_inv)
        return match, match.pose @ e_inv, j2 @ j1 @ match.covariance @ j1.T @ j2.T
