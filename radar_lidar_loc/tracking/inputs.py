"""What a live front-end feeds the `Localizer` with, kept free of ROS: recent wheel odometry by
stamp (`OdometryHistory`) and global poses that arrive from elsewhere (`TopicGlobalLocalizer`).

The tracker node (and, for odometry, the global localizer node) fill these from their topics;
the logic sits here so it is tested without a ROS graph. Poses are SE(2) (m, rad, REP-103),
stamps integer nanoseconds.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

import numpy as np

from radar_lidar_loc.geometry import Pose2, interpolate_poses, velocity_around
from radar_lidar_loc.place_recognition.localizer import GlobalPose
from radar_lidar_loc.radar import PolarScan

# Odometry further than this from a scan's stamp is not used (it is extrapolated up to this far:
# under load the player's and the driver's odometry arrive late, and a scan tracked without
# odometry after a gap of 1-2 s is predicted metres off).
ODOM_MAX_GAP_NS = 1_000_000_000


class OdometryHistory:
    """Recent wheel odometry (base_link in the odom frame, m and rad) by stamp (ns), as a node
    receives it.

    `at(stamp)` interpolates between the two messages around a scan's stamp (as the session
    reader does offline), or extrapolates at constant velocity from the last two when the scan is
    newer (messages of two topics arrive in any order), up to `ODOM_MAX_GAP_NS`. A stamp older
    than the newest message clears the history (a time jump: a replay restarted). Entries older
    than `keep_ns` before the newest are dropped.
    """

    def __init__(self, keep_ns: int) -> None:
        self.keep_ns = int(keep_ns)
        self._odom: deque[tuple[int, Pose2]] = deque(maxlen=100_000)  # the cap only bounds memory

    def __len__(self) -> int:
        return len(self._odom)

    def clear(self) -> None:
        self._odom.clear()

    @property
    def last_stamp(self) -> int | None:
        """Stamp (ns) of the newest odometry pose, None when there is none."""
        return self._odom[-1][0] if self._odom else None

    def add(self, stamp_ns: int, pose: Pose2) -> None:
        """Add base_link's odom-frame pose at `stamp_ns`."""
        if self._odom and stamp_ns < self._odom[-1][0]:
            self._odom.clear()  # time jump: old odometry is of no use
        self._odom.append((stamp_ns, pose))
        while stamp_ns - self._odom[0][0] > self.keep_ns:
            self._odom.popleft()

    def due(self, stamp_ns: int) -> bool:
        """True when odometry is flowing but has not reached `stamp_ns` yet (it will shortly)."""
        last = self.last_stamp
        return last is not None and last < stamp_ns <= last + ODOM_MAX_GAP_NS

    def velocity(self, stamp_ns: int, window_s: float) -> tuple[float, float, float] | None:
        """base_link's mean velocity (vx m/s, vy m/s, wz rad/s; own frame) over `window_s` centred
        on `stamp_ns`; None when the odometry does not reach both ends."""
        return velocity_around(self.at, stamp_ns, window_s)

    def at(self, stamp_ns: int) -> Pose2 | None:
        """Odometry pose (odom frame) at `stamp_ns` (class docstring); None when missing or too far away."""
        if len(self._odom) < 2:
            return None
        (s0, p0), (s1, p1) = self._odom[-2], self._odom[-1]
        if stamp_ns > s1:
            if stamp_ns - s1 > ODOM_MAX_GAP_NS or s1 <= s0:
                return None
            step = p0.inverse() @ p1
            f = (stamp_ns - s1) / (s1 - s0)
            return p1 @ Pose2(step.x * f, step.y * f, step.yaw * f)
        first = self._odom[0][0]
        if stamp_ns < first - ODOM_MAX_GAP_NS:
            return None
        if stamp_ns <= first:
            return self._odom[0][1]
        # The bracketing pair, searched from the newest end (scans and carried poses are recent):
        # per scan this costs a few steps, not a pass over the whole history.
        j = len(self._odom) - 2
        while self._odom[j][0] > stamp_ns:
            j -= 1
        (sa, pa), (sb, pb) = self._odom[j], self._odom[j + 1]
        # Relative times, as the session reader: float64 cannot hold UNIX nanoseconds exactly.
        return Pose2.from_array(interpolate_poses(np.array([0.0, float(sb - sa)]),
                                                  np.array([pa.as_array(), pb.as_array()]),
                                                  np.array([float(stamp_ns - sa)]))[0])


class TopicGlobalLocalizer:
    """The `Localizer`'s global localizer, fed with answers that come from elsewhere (the tracker
    node's `/global_localization/pose`): base_link poses in the map frame (m, rad) with their
    (3, 3) covariance, stamped with the scan they answer (ns).

    `localize` hands out the newest pose not used before, carried to the scan's stamp
    (`scan_stamp_ns`, set by the caller before each scan): by odometry
    (`odom_at(stamp_ns) -> Pose2 | None`, base_link in any fixed frame) when it reaches both
    stamps, up to `max_carry_s` apart, else only if the two stamps are within `max_age_s` (the
    global localizer node answers a scan we also see). It answers None when it has nothing new (no
    answer yet, used already, too old: `reason` says which): a used or stale answer is never
    checked again. With `covers(pose) -> bool` (does the map source hold the map there?), an answer
    whose place the map does not cover yet is kept unused and its carried pose left in `wanted`, so
    the map can be asked for.
    """

    def __init__(self, max_age_s: float, odom_at: Callable[[int], Pose2 | None] | None = None,
                 max_carry_s: float | None = None, covers: Callable[[Pose2], bool] | None = None) -> None:
        self.max_age_ns = int(max_age_s * 1e9)
        self.max_carry_ns = int((max_carry_s if max_carry_s is not None else max_age_s) * 1e9)
        self.latest: tuple[int, Pose2, np.ndarray] | None = None
        self.used_stamp: int | None = None
        self.scan_stamp_ns = 0
        self.odom_at = odom_at
        self.covers = covers
        self.wanted: Pose2 | None = None
        self.reason = "no /global_localization/pose received yet"

    def offer(self, stamp_ns: int, pose: Pose2, cov: np.ndarray) -> None:
        """A new answer: base_link `pose` (map frame) for the scan of `stamp_ns`, (3, 3) `cov`."""
        self.latest = (stamp_ns, pose, cov)

    @property
    def has_new(self) -> bool:
        return self.latest is not None and self.latest[0] != self.used_stamp

    def carried(self, stamp_ns: int) -> Pose2 | None:
        """The newest unused answer carried to `stamp_ns` (map frame), or None (nothing new, or too old)."""
        if not self.has_new:
            self.reason = ("no /global_localization/pose received yet" if self.latest is None
                           else "the latest global pose was used already")
            return None
        assert self.latest is not None  # has_new
        stamp, pose, _ = self.latest
        age = abs(stamp_ns - stamp)
        if stamp != stamp_ns and self.odom_at is not None:
            o_g, o_s = self.odom_at(stamp), self.odom_at(stamp_ns)
            if o_g is not None and o_s is not None and age <= self.max_carry_ns:
                return pose @ (o_g.inverse() @ o_s)
        if age > self.max_age_ns:
            self.reason = (f"the latest global pose is {age * 1e-9:.1f} s from the scan and odometry does not "
                           "carry it that far")
            return None
        return pose

    def localize(self, scan: PolarScan | None, base_to_radar: Pose2 = Pose2()) -> GlobalPose | None:
        """The `GlobalLocalizer` interface: the newest unused answer carried to `scan_stamp_ns`
        (`scan` and `base_to_radar` are not looked at: the answer is for base_link already)."""
        latest, pose = self.latest, self.carried(self.scan_stamp_ns)
        if pose is None or latest is None:
            return None
        if self.covers is not None and not self.covers(pose):
            self.wanted = pose
            self.reason = f"waiting for the map around the global pose ({pose.x:.1f}, {pose.y:.1f})"
            return None
        self.wanted = None
        self.used_stamp = latest[0]
        self.reason = "from /global_localization/pose"
        return GlobalPose(pose, latest[2], 0.0, True, self.reason)
