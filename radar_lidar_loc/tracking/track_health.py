"""Is the track still right? Loss detection, the confidence baseline, and probation.

A match *fails* when it is gated out, at the search edge, below the localizer's `min_confidence`,
or *weak*: its confidence is below `weak_ratio` x the running baseline (the median confidence of
the last `baseline_scans` good matches while tracking). After a kidnap the matcher still finds a
plausible offset at the wrong place, with a flatter posterior (0.25-0.5 x the baseline) that the
gate lets through for tens of scans; a right place stays above ~0.6 x (docs/tracking.md, "Loss of
track"). The track is lost after `lost_after_failures` failures in a row, when the mean NIS
(squared Mahalanobis innovation) of the last `nis_window` updates exceeds chi2_{3 nis_window}
(`nis_probability`) / nis_window, or when the position standard deviation exceeds
`lost_position_std_m`. While lost, `recover_after` good matches in a row end the loss (the track
recovered by itself). After a relocalization the next `probation_scans` matches must keep a median
confidence at the verification bar of before, else the track is declared lost again (single
answers off the map once jumped the track to look-alike places).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from radar_lidar_loc.errors import BadInputError

MIN_BASELINE = 5  # good matches before the confidence baseline is used


@dataclass
class HealthConfig:
    """Loss-of-track criteria (module docstring)."""

    lost_after_failures: int = 3
    lost_position_std_m: float = 5.0
    weak_ratio: float = 0.5
    baseline_scans: int = 30
    nis_window: int = 5
    nis_probability: float = 0.9999999
    recover_after: int = 5
    probation_scans: int = 8

    def __post_init__(self) -> None:
        if min(self.lost_after_failures, self.baseline_scans, self.nis_window, self.recover_after) < 1:
            raise BadInputError("parameters 'health.lost_after_failures', 'baseline_scans', 'nis_window' and "
                                "'recover_after' must be >= 1")
        if self.lost_position_std_m <= 0 or self.probation_scans < 0:
            raise BadInputError("parameters 'health.lost_position_std_m' > 0 and 'probation_scans' >= 0 are needed")
        if not 0.0 <= self.weak_ratio < 1.0:
            raise BadInputError(f"parameter 'health.weak_ratio' must be in [0, 1), got {self.weak_ratio}")
        if not 0.5 < self.nis_probability < 1.0:
            raise BadInputError(f"parameter 'health.nis_probability' must be in (0.5, 1), got {self.nis_probability}")


class TrackHealth:
    """The loss-of-track state of one track (module docstring)."""

    def __init__(self, cfg: HealthConfig | None = None) -> None:
        self.cfg = cfg or HealthConfig()
        self.nis_bound = float(chi2.ppf(self.cfg.nis_probability, 3 * self.cfg.nis_window)) / self.cfg.nis_window
        self.reset()

    def reset(self) -> None:
        """A new drive: no baseline, not lost."""
        self.good_confidences: deque[float] = deque(maxlen=self.cfg.baseline_scans)
        self.restart()

    def restart(self) -> None:
        """The filter starts again at a verified or given pose (the baseline is kept)."""
        self.failures = 0  # failed matches in a row
        self.successes = 0  # accepted matches in a row
        self.lost = False
        self.loss_reason = ""
        self.nis: deque[float] = deque(maxlen=self.cfg.nis_window)
        # After a relocalization: (confidence needed, confidences of the matches since).
        self.probation: tuple[float, list[float]] | None = None

    @property
    def baseline(self) -> float:
        """Median confidence of the recent good matches (nan before there are a few)."""
        if len(self.good_confidences) < MIN_BASELINE:
            return float("nan")
        return float(np.median(self.good_confidences))

    def is_weak(self, confidence: float) -> bool:
        """A flatter posterior than this track's places give (a wrong place?)."""
        base = self.baseline
        return not np.isnan(base) and confidence < self.cfg.weak_ratio * base

    def record(self, accepted: bool, confidence: float | None, nis: float | None) -> None:
        """One matched scan: `accepted` by the filter, the match's confidence (None: no match), the
        update's NIS (None: no update)."""
        self.failures = 0 if accepted else self.failures + 1
        self.successes = self.successes + 1 if accepted else 0
        if nis is not None:
            self.nis.append(nis)
        if self.probation is not None:
            self.probation[1].append(confidence if confidence is not None else 0.0)
        if accepted and confidence is not None and not self.lost and self.probation is None:
            self.good_confidences.append(confidence)
        if self.lost and self.successes >= self.cfg.recover_after:
            self.lost, self.loss_reason = False, ""  # matches agree with the track again

    def start_probation(self, need: float) -> None:
        """After a relocalization: the next matches must keep a median confidence of `need`."""
        if self.cfg.probation_scans:
            self.probation = (need, [])

    def check(self, position_std_m: float) -> str:
        """Why the track is lost now ("" = it is not); the filter's position std in m."""
        if self.probation is not None and len(self.probation[1]) >= self.cfg.probation_scans:
            need, confs = self.probation
            self.probation = None
            if float(np.median(confs)) < need:
                return (f"relocalization not confirmed: median match confidence {np.median(confs):.2f} over "
                        f"{len(confs)} scans < {need:.2f}")
        if self.failures >= self.cfg.lost_after_failures:
            return f"{self.failures} failed or weak matches in a row"
        if len(self.nis) == self.cfg.nis_window and float(np.mean(self.nis)) > self.nis_bound:
            return f"mean NIS {np.mean(self.nis):.1f} of the last {len(self.nis)} updates > {self.nis_bound:.1f}"
        if position_std_m > self.cfg.lost_position_std_m:
            return f"position std {position_std_m:.1f} m > {self.cfg.lost_position_std_m} m"
        return ""

    def declare_lost(self, reason: str) -> None:
        self.lost, self.loss_reason = True, reason
