"""Scan-to-scan radar odometry: the motion prior when no wheel odometry comes with a scan.

Each scan is matched with the tracking matcher against the previous scan, which plays the map:
the previous scan's BEV (anchor size) is the window, anchored at the previous radar pose (the
origin of the pair's frame). The prediction is the last pair's motion scaled to the new time step
(constant velocity; zero motion for the first pair: the matcher's search, +-6 m, covers a car's
step at 4 Hz); both BEVs are de-skewed with the predicted velocity. When the estimate's velocity
differs from the one the BEVs were de-skewed with by more than `redo_mps` / `redo_degps` (the
first pair, a change of speed or turn), the pair is matched once more with the estimate's own
velocity. The later scan's embedding of the last pass is kept (`last_scan`): the `Localizer`'s
match of the same scan on the map reuses it (de-skewed within `redo_*` of the estimate it then
predicts with) instead of running the network once more.

Frames: the estimate m is the later radar pose in the earlier radar frame (x forward, y left, yaw
counter-clockwise; m, rad). The increment handed to the filter is base_link's,
u = E @ m @ E^-1 for the radar's mounting E = base_to_radar, with its covariance (body frame of
the earlier base_link) from the match's, plus a per-step floor (`noise_floor_m`,
`noise_floor_deg`): the matcher's posterior is tight on its own candidate grid, while real
Oxford pairs err 0.08 m / 0.10 deg median (`rll eval radar-odometry`, docs/tracking.md).

The increments are also chained into a trail of base_link poses (an odometry frame of the radar's
own, origin at the trail's first scan), kept for `trail_s`: what carries a global answer for an
earlier scan to the current one when there is no wheel odometry (`pose_at`). A pair that does not
match breaks the chain; the trail starts again from that scan.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2, compose_jacobian_left, rot3
from radar_lidar_loc.radar import PolarScan
from radar_lidar_loc.tracking.bev import radar_bev
from radar_lidar_loc.tracking.matcher import EmbeddedScan, Matcher, MatcherConfig, MatchResult


@dataclass
class RadarOdometryConfig:
    """When and how the radar's own scan-to-scan motion is the filter's prediction.

    enabled: used for every scan that comes without wheel odometry (False: the constant-velocity
      model).
    min_confidence: a pair matched below this confidence (or at the search edge) gives no
      increment; the constant-velocity model predicts that scan.
    max_gap_s: scans further apart than this are not paired (they share too little; a dropped
      scan or two at 4 Hz still pair).
    redo_mps, redo_degps: match a pair again with the estimate's velocity when it differs from
      the de-skew's by more than this (m/s on x or y, deg/s on yaw).
    noise_floor_m, noise_floor_deg: standard deviations per pair added to the match covariance
      on x, y (m) and yaw (deg).
    trail_s: how far back the chained poses are kept (s of scan time; the tracker node carries
      global answers this far, as with wheel odometry up to its `global_pose_max_carry_s`).
    """

    enabled: bool = True
    min_confidence: float = 0.1
    max_gap_s: float = 1.0
    redo_mps: float = 0.5
    redo_degps: float = 2.0
    noise_floor_m: float = 0.05
    noise_floor_deg: float = 0.1
    trail_s: float = 60.0

    def __post_init__(self) -> None:
        for name in ("min_confidence", "max_gap_s", "redo_mps", "redo_degps", "noise_floor_m", "noise_floor_deg",
                     "trail_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise BadInputError(f"parameter 'radar_odometry.{name}' must be a number >= 0, got {v!r}")
        if self.max_gap_s <= 0:
            raise BadInputError(f"parameter 'radar_odometry.max_gap_s' must be > 0, got {self.max_gap_s}")


@dataclass(frozen=True)
class RadarIncrement:
    """base_link's motion between two scans from the radar alone.

    u: base_link pose at the later scan in the earlier base_link frame (m, rad); covariance: (3, 3)
    of (u.x, u.y, u.yaw) in that frame; dt_s: time between the scans; match: the pair's match
    (its pose is the radar's motion m); passes: 1, or 2 when the pair was matched again.
    """

    u: Pose2
    covariance: np.ndarray
    dt_s: float
    match: MatchResult
    passes: int

    @property
    def velocity(self) -> tuple[float, float, float]:
        """(vx m/s, vy m/s, wz rad/s) of base_link in its own frame over the pair."""
        return (self.u.x / self.dt_s, self.u.y / self.dt_s, self.u.yaw / self.dt_s)


class RadarOdometry:
    """Pairs each scan with the one before (`step`) and estimates base_link's motion between them.

    embedder: the tracking matcher's embedder (shared with the `Localizer`'s matcher: one network);
    doppler_beta_s: the Doppler constant to undo in the BEVs (0 when the weights expect it left in);
    motion_compensation: de-skew the BEVs with the predicted velocity.
    """

    def __init__(self, embedder, matcher_cfg: MatcherConfig, base_to_radar: Pose2 = Pose2(),
                 cfg: RadarOdometryConfig | None = None, motion_compensation: bool = True,
                 doppler_beta_s: float = 0.0) -> None:
        self.cfg = cfg or RadarOdometryConfig()
        self.matcher = Matcher(embedder, matcher_cfg)
        self.base_to_radar = base_to_radar
        self.motion_compensation = motion_compensation
        self.doppler_beta_s = doppler_beta_s
        self.pairs = 0  # pairs matched (an increment or not)
        self.refused = 0  # pairs whose match was too weak or at the search edge
        self.last_match: MatchResult | None = None  # the last pair's match, refused or not
        self.last_passes = 0
        self.reset()

    def reset(self) -> None:
        """Forget the previous scan, the motion and the trail (a time jump, a new drive)."""
        self._prev: tuple[int, PolarScan] | None = None
        # The last scan embedded: (stamp, radar-side embedding, radar velocity of its de-skew).
        self.last_scan: tuple[int, EmbeddedScan, tuple[float, float, float] | None] | None = None
        self._motion: Pose2 | None = None  # last pair's radar motion m
        self._motion_dt = 0.0
        self._last: RadarIncrement | None = None  # the last scan's increment
        self._trail: deque[tuple[int, Pose2]] = deque()

    def pose_at(self, stamp_ns: int) -> Pose2 | None:
        """base_link's pose in the trail's frame at a scan stamp of the unbroken chain (linear
        between its scans), or None outside it."""
        trail = self._trail
        if not trail or not trail[0][0] <= stamp_ns <= trail[-1][0]:
            return None
        i = bisect.bisect_left([t for t, _ in trail], stamp_ns)
        t1, p1 = trail[i]
        if t1 == stamp_ns:
            return p1
        t0, p0 = trail[i - 1]
        f = (stamp_ns - t0) / (t1 - t0)
        d = p0.inverse() @ p1
        return p0 @ Pose2(d.x * f, d.y * f, d.yaw * f)

    def _extend_trail(self, stamp_ns: int, u: Pose2 | None) -> None:
        """Chain the increment to the scan at `stamp_ns` (None: the chain breaks here)."""
        if u is None or not self._trail:
            self._trail.clear()
            self._trail.append((stamp_ns, Pose2()))
            return
        self._trail.append((stamp_ns, self._trail[-1][1] @ u))
        while self._trail[-1][0] - self._trail[0][0] > self.cfg.trail_s * 1e9:
            self._trail.popleft()

    def step(self, stamp_ns: int, scan: PolarScan) -> RadarIncrement | None:
        """Pair `scan` (stamped `stamp_ns`) with the previous one -> base_link's increment, or None
        (first scan, a gap over `max_gap_s`, a time jump backwards, or a weak match)."""
        if self._prev is not None and stamp_ns == self._prev[0]:
            return self._last  # the same scan again (tracked once more when its global pose came)
        prev, self._prev = self._prev, (stamp_ns, scan)
        self.last_match, self._last = None, None
        dt = (stamp_ns - prev[0]) * 1e-9 if prev is not None else 0.0
        if prev is None or not 0.0 < dt <= self.cfg.max_gap_s:
            self._motion = None
            self._extend_trail(stamp_ns, None)
            return None
        predicted = Pose2()
        if self._motion is not None and self._motion_dt > 0:
            k = dt / self._motion_dt
            predicted = Pose2(self._motion.x * k, self._motion.y * k, self._motion.yaw * k)
        vel = (predicted.x / dt, predicted.y / dt, predicted.yaw / dt)
        match, passes = self._match(prev[1], stamp_ns, scan, predicted, vel), 1
        m = match.pose
        if self.motion_compensation and (
                max(abs(m.x / dt - vel[0]), abs(m.y / dt - vel[1])) > self.cfg.redo_mps
                or math.degrees(abs(m.yaw / dt - vel[2])) > self.cfg.redo_degps):
            match, passes = self._match(prev[1], stamp_ns, scan, predicted, (m.x / dt, m.y / dt, m.yaw / dt)), 2
        self.pairs += 1
        self.last_match, self.last_passes = match, passes
        if match.at_edge or match.confidence < self.cfg.min_confidence:
            self.refused += 1
            self._motion = None
            self._extend_trail(stamp_ns, None)
            return None
        m = match.pose
        self._motion, self._motion_dt = m, dt
        e = self.base_to_radar
        u = e @ m @ e.inverse()
        # offset -> m (rotate by the prediction's yaw) -> m @ E^-1 -> E @ (.) (rotate by E's yaw).
        j = rot3(e.yaw) @ compose_jacobian_left(m, e.inverse()) @ rot3(predicted.yaw)
        cov = j @ match.covariance @ j.T + np.diag([self.cfg.noise_floor_m ** 2, self.cfg.noise_floor_m ** 2,
                                                    math.radians(self.cfg.noise_floor_deg) ** 2])
        self._extend_trail(stamp_ns, u)
        self._last = RadarIncrement(u, 0.5 * (cov + cov.T), dt, match, passes)
        return self._last

    def _match(self, earlier: PolarScan, stamp_ns: int, later: PolarScan, predicted: Pose2,
               radar_velocity: tuple[float, float, float]) -> MatchResult:
        """Match `later` (stamped `stamp_ns`) against `earlier` (the window, at the origin) around
        `predicted`, both de-skewed with `radar_velocity` (radar frame, m/s and rad/s); the later
        scan's embedding is kept as `last_scan`."""
        c = self.matcher.cfg
        vel = radar_velocity if self.motion_compensation else None
        beta = self.doppler_beta_s if vel is not None else 0.0
        self.matcher.set_map(radar_bev(earlier, c.resolution_m, c.anchor_px, vel, beta), Pose2())
        radar = self.matcher.embed_scan(radar_bev(later, c.resolution_m, c.radar_px, vel, beta))
        self.last_scan = (stamp_ns, radar, vel)
        return self.matcher.match(radar, predicted)
