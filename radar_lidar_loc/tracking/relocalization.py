"""While lost: may the track jump to a verified place? The gate and its confirmations.

While lost the filter still holds the dead-reckoned pose. A verified place inside its uncertainty
(the published covariance, with the failed matches' doubt; chi-square gate at `gate_probability`
on x, y) is taken at once. One outside it (a kidnap, or a look-alike place while the vehicle drives
where the map has nothing) only after `confirmations` verified answers in a row, taken at least
`spacing_m` of travel apart, agree with each other once carried forward by the filter's motion
(within `agree_m`, `agree_deg`). With no new answer, the waiting place carried by the filter's
motion is offered to be verified again on a scan that far on (`pending_hypothesis`): two scans
that far apart matching the map at poses odometry links, without waiting seconds for the global
localizer's next answer. Global localization is asked every `every` scans while lost.

Frames: poses are base_link in `map` (m, rad).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2, wrap_angle


@dataclass
class RelocalizationConfig:
    """The gate and confirmations (module docstring)."""

    every: int = 2
    gate_probability: float = 0.999
    confirmations: int = 2
    spacing_m: float = 4.0
    agree_m: float = 3.0
    agree_deg: float = 5.0

    def __post_init__(self) -> None:
        if self.every < 1 or self.confirmations < 1 or self.spacing_m < 0:
            raise BadInputError("parameters 'relocalization.every' >= 1, 'confirmations' >= 1 and 'spacing_m' >= 0 "
                                f"are needed, got {self.every}, {self.confirmations}, {self.spacing_m}")
        if not 0.5 < self.gate_probability < 1.0 or self.agree_m <= 0 or self.agree_deg <= 0:
            raise BadInputError("parameters 'relocalization.gate_probability' in (0.5, 1), 'agree_m' > 0 and "
                                "'agree_deg' > 0 are needed")


@dataclass(frozen=True)
class GateDecision:
    """`RelocalizationGate.admit`'s answer: take the place or not, and why (a note for the log)."""

    take: bool
    note: str = ""


class RelocalizationGate:
    """The confirmations a far verified place is waiting for (module docstring)."""

    def __init__(self, cfg: RelocalizationConfig | None = None) -> None:
        self.cfg = cfg or RelocalizationConfig()
        # (verified pose, filter pose then, agreeing answers so far) of a far answer.
        self.pending: tuple[Pose2, Pose2, int] | None = None

    def clear(self) -> None:
        self.pending = None

    def _carried(self, track: Pose2) -> Pose2 | None:
        """The waiting place moved as the filter moved since, once it moved `spacing_m`."""
        if self.pending is None:
            return None
        prev, track_then, _ = self.pending
        if track_then.distance(track) < self.cfg.spacing_m:
            return None
        return prev @ (track_then.inverse() @ track)

    def pending_hypothesis(self, track: Pose2) -> Pose2 | None:
        """The waiting place carried to the filter's pose `track`, to verify again on this scan
        (None: nothing waits, or the vehicle has not moved `spacing_m` since)."""
        return self._carried(track)

    def admit(self, pose: Pose2, track: Pose2, track_cov: np.ndarray) -> GateDecision:
        """May the track at `track` (published covariance `track_cov`, 3x3) jump to the verified `pose`?"""
        d = np.array([pose.x - track.x, pose.y - track.y])
        m2 = float(d @ np.linalg.solve(track_cov[:2, :2] + np.eye(2) * 1e-6, d))
        if m2 <= chi2.ppf(self.cfg.gate_probability, 2):
            self.pending = None
            return GateDecision(True)
        count = 1
        if self.pending is not None:
            if self.pending[1].distance(track) < self.cfg.spacing_m:
                return GateDecision(False)  # too close to the last answer to be independent evidence: wait
            carried = self._carried(track)
            assert carried is not None  # pending, and the track moved spacing_m since
            if (carried.distance(pose) <= self.cfg.agree_m
                    and abs(wrap_angle(carried.yaw - pose.yaw)) <= math.radians(self.cfg.agree_deg)):
                count = self.pending[2] + 1
        off = f"{float(np.hypot(d[0], d[1])):.1f} m"
        if count >= self.cfg.confirmations:
            self.pending = None
            return GateDecision(True, f"; {off} from the track, confirmed by {count} answers")
        self.pending = (pose, track, count)
        return GateDecision(False, f"; {off} from the track (outside its gate): {count} of "
                                   f"{self.cfg.confirmations} agreeing answers")
