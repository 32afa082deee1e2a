"""Place recognition over a short sequence of radar scans linked by odometry.

One radar scan often matches a look-alike street elsewhere in a town better than its own place
(docs/place_recognition.md: on urban drives the same network finds the map drive's *radar* scan of
the right place for 97 % of the queries, its lidar keyframe for 74 %). A look-alike seldom stays
one along the way there, so each of the newest scan's top candidates is scored by the whole
sequence: the odometry between the scans puts every earlier scan at a position on the map relative
to the candidate, and that scan's descriptor similarity to the keyframe nearest that position is
added in. The candidate with the highest mean similarity wins, and the confidence test of
`GlobalLocalizer` (best distance, ratio to the best place elsewhere) runs on the sequence's mean
distances ``sqrt(2 - 2 mean similarity)``, with the sequence's own ratio bound.

Frames: odometry poses are base_link in the odometry frame (m, rad); keyframe poses base_link in
the map frame; the radar sits at `base_to_radar` in base_link.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.place_recognition.descriptors import estimate_yaw
from radar_lidar_loc.place_recognition.localizer import GlobalLocalizer, GlobalPose, confidence_test
from radar_lidar_loc.radar import PolarScan

# Odometry window (s) centred on a scan's stamp whose mean velocity the verifier de-skews the scan
# with: one 4 Hz sweep.
VELOCITY_WINDOW_S = 0.25


@dataclass
class SequenceConfig:
    """How a sequence is formed and scored.

    scans: scans in a sequence (the newest and `scans - 1` earlier ones).
    step: scans from one used scan to the next (the radar turns at 4 Hz: 12 scans x 3 span 8.25 s).
    candidates: top candidates of the newest scan that are scored.
    match_radius_m: an earlier scan counts at the keyframe nearest its predicted position when
        that keyframe lies within this distance; else it adds similarity 0 (the candidate predicts
        a drive off the mapped roads).
    max_ratio: best mean distance / that of the best candidate `separation_m` away must be below
        this for a confident answer. Validation-seed drives (950): 0.95 (the single-scan bound)
        answered 92.6 / 91.1 / 99.6 % (urban / riverside / campus) at 95.3 / 100 / 100 % precision,
        0.9 answered 84.9 / 85.7 / 99.6 % at 99.2 / 100 / 100 %.
    """

    scans: int = 12
    step: int = 3
    candidates: int = 50
    match_radius_m: float = 3.0
    max_ratio: float = 0.9

    def __post_init__(self) -> None:
        if (self.scans < 2 or self.step < 1 or self.candidates < 1 or not self.match_radius_m > 0
                or not self.max_ratio > 0):
            raise BadInputError(f"sequence needs scans >= 2, step >= 1, candidates >= 1, match_radius_m > 0 and "
                                f"max_ratio > 0, got {self.scans}, {self.step}, {self.candidates}, "
                                f"{self.match_radius_m}, {self.max_ratio}")

    @property
    def span(self) -> int:
        """Scans from the oldest used one to the newest, both included."""
        return (self.scans - 1) * self.step + 1


class SequenceLocalizer:
    """Global localization from the latest `SequenceConfig.span` radar scans and their odometry.

    Args:
        localizer: the `GlobalLocalizer` whose network, keyframes, confidence parameters and
            verifier (when `localize` gets the newest scan) are used.
        config: `SequenceConfig`.
    """

    def __init__(self, localizer: GlobalLocalizer, config: SequenceConfig | None = None) -> None:
        self.gl = localizer
        self.config = config or SequenceConfig()
        self._tree = cKDTree(localizer.poses[:, :2])
        # (embedding (rings, sectors), descriptor (D,), base_link pose in odom) per scan, newest last
        self._history: deque = deque(maxlen=self.config.span)

    def __len__(self) -> int:
        return len(self._history)

    @property
    def ready(self) -> bool:
        return len(self._history) == self.config.span

    def reset(self) -> None:
        self._history.clear()

    def add_image(self, image: np.ndarray, odom_pose: Pose2) -> None:
        """Add a radar ring x sector image (rings, sectors) taken with base_link at `odom_pose`."""
        if not np.all(np.isfinite(image)) or float(np.ptp(image)) == 0.0:
            raise BadInputError("radar ring x sector image is blank or has non-finite values")
        if not all(math.isfinite(v) for v in (odom_pose.x, odom_pose.y, odom_pose.yaw)):
            raise BadInputError(f"odometry pose {odom_pose} is not finite")
        emb, desc = self.gl.model.describe(image)
        self._history.append((emb[0], desc[0], odom_pose))

    def add(self, scan: PolarScan, odom_pose: Pose2) -> None:
        """Add a radar scan (radar frame) taken with base_link at `odom_pose` in the odometry frame."""
        self.add_image(self.gl.model.radar_image(scan), odom_pose)

    def localize(self, base_to_radar: Pose2 = Pose2(), scan: PolarScan | None = None,
                 velocity: tuple[float, float, float] | None = None) -> GlobalPose:
        """Pose of base_link in the map frame at the newest scan, from the whole sequence.

        With the newest scan as `scan` and a verifier on the `GlobalLocalizer`, the answer is
        checked by it: a confident sequence answer hands over only its place (the candidates within
        `separation_m`: the sequence has already told it from the look-alikes), an unconfident one
        all its candidates, as a single scan does; the verifier's decision is the answer.
        `velocity`: base_link's (vx m/s, vy m/s, wz rad/s, own frame) during `scan`, from the same
        odometry, for the verifier's motion compensation (measured: more answers, none more wrong;
        docs/place_recognition.md).
        """
        t0 = time.perf_counter()
        gp = self._sequence_answer(base_to_radar, t0)
        if scan is None or self.gl.verifier is None:
            return gp
        if gp.confident:
            best = gp.candidates[0][2]
            gp = replace(gp, candidates=tuple(c for c in gp.candidates
                                              if c[2].distance(best) < self.gl.config.separation_m))
        result = self.gl.verify(scan, gp, base_to_radar, t0, velocity)
        return replace(result, reason=f"from the sequence of {self.config.scans} scans: {result.reason}")

    def _sequence_answer(self, base_to_radar: Pose2, t0: float) -> GlobalPose:
        """The sequence's own answer (module docstring), before any verification."""
        if not self.ready:
            raise BadInputError(f"the sequence has {len(self._history)} of its {self.config.span} scans: add more")
        cfg, gcfg, gl = self.config, self.gl.config, self.gl
        hist = list(self._history)
        used = [hist[-1 - j * cfg.step] for j in range(cfg.scans)]  # newest first
        emb0, desc0, odo0 = used[0]
        idx, _ = gl.index.search(desc0, cfg.candidates)
        radar_to_base = base_to_radar.inverse()
        radar0 = odo0 @ base_to_radar
        # Each earlier scan's radar pose relative to the newest one's, from odometry.
        rel = [radar0.inverse() @ (odo @ base_to_radar) for _, _, odo in used[1:]]
        descs = gl.index.descriptors
        scores, poses = np.zeros(len(idx)), []
        for c, k in enumerate(idx):
            yaw, _ = estimate_yaw(emb0, gl.embeddings[k])
            radar_map = Pose2.from_array(gl.poses[k]) @ Pose2(0.0, 0.0, yaw)  # the newest radar in the map
            poses.append(radar_map @ radar_to_base)
            total = float(descs[k] @ desc0)
            pts = np.array([[(radar_map @ r).x, (radar_map @ r).y] for r in rel])
            dist, near = self._tree.query(pts)
            for (_, desc, _), d, kk in zip(used[1:], dist, near, strict=True):
                if d <= cfg.match_radius_m:
                    total += float(descs[kk] @ desc)
            scores[c] = total / cfg.scans
        order = np.argsort(-scores, kind="stable")
        dist_seq = np.sqrt(np.maximum(2.0 - 2.0 * scores[order], 0.0))
        # The single-scan test on the sequence's mean distances, with the sequence's ratio bound.
        confident, cov, detail = confidence_test(dist_seq, gl.poses[idx[order], :2], gcfg, cfg.max_ratio,
                                                 "mean descriptor distance")
        cands = tuple((int(gl.ids[idx[o]]), float(dq), poses[o]) for o, dq in zip(order, dist_seq, strict=True))
        reason = (f"sequence of {cfg.scans} scans matched keyframe {cands[0][0]} ({detail})" if confident
                  else f"no confident match for the sequence of {cfg.scans} scans: {detail}")
        return GlobalPose(cands[0][2], cov, float(dist_seq[0]), confident, reason, cands,
                          (time.perf_counter() - t0) * 1e3)
