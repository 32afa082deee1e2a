"""`Localizer`: the online pipeline (init -> track -> detect loss -> relocalize) shared by
`rll eval tracking` and the `tracker` node.

Frames: the state is the pose of `base_link` in `map`; the radar sits at `base_to_radar` on the
vehicle. Scans are matched in the radar frame: the predicted radar pose is P_b @ E; the matched
radar pose T_r gives the base measurement T_r @ E^-1, with the matcher's covariance carried through
the Jacobians of both compositions.

Per scan (`process`):
1. Not initialised: ask the global localizer (if any) for a pose; a confident one starts the
   filter, otherwise the result says "waiting for initial pose".
2. Predict with the odometry increment (`odom` = base_link pose in the odom frame, any origin) or,
   for a scan without odometry, with the radar's own motion since the previous scan
   (`tracking.radar_odometry`, scan-to-scan with the same matcher; `radar_odometry.enabled`), or,
   when that pair does not match, with the constant-velocity model (velocity from the track).
   `TrackResult.motion_prior` says which.
3. Fetch and embed a map window when the prediction leaves the current one.
4. Match (motion-compensated BEV), gate, update.
5. Loss of track. A match fails when it is gated out, at the search edge, below `min_confidence`
   or *weak*: its confidence is below `weak_ratio` x the running baseline (median confidence of
   the last `baseline_scans` good matches while tracking). A weak match is not used (after a
   kidnap the matcher still finds a plausible offset at the wrong place, with a flatter
   posterior: on a simulated urban drive the confidence fell from ~0.9 to 0.2-0.45 at once, while
   the gate kept passing for ~30 scans). Lost after `lost_after_failures` failures in a row, when
   the mean NIS (squared Mahalanobis innovation) of the last `nis_window` updates exceeds its
   chi-square bound at `nis_probability`, or when the position standard deviation exceeds
   `lost_position_std_m`.
6. Relocalization while lost, every `relocalize_every` scans: the global localizer's answer and its
   top candidates (`GlobalPose.candidates`, up to `verify_candidates` places) are each verified
   with the tracking matcher (map window at the candidate, match the scan, once more from the
   matched pose if the first landed at the search edge). A candidate passes with a match not at
   the edge and confidence at the verification bar: `verify_min_confidence` (the global
   localizer's own), or `verify_ratio` x baseline where that is lower. The best passing
   candidate re-initialises the filter at the *matched* pose with the match covariance, unless
   another candidate more than `verify_separation_m` away (passing or not) comes within
   `verify_ambiguity_ratio` of its confidence (the answer is ambiguous). Among such equally
   confident places, the one whose strongest radar returns lie on the map best out to
   `agreement_radius_m` (`tracking.map_agreement`, beyond the matcher's disc) is the answer when
   every other one reaches less than `verify_agreement_ratio` of its agreement and it clears the
   confidence bar itself; a confident but wrong global pose is thus refused. The initial pose from
   global localization goes through the same verification (`verify_hypotheses`, which the
   global_localizer node and `rll eval place-recognition` also use). While lost the filter still
   holds the dead-reckoned pose: a verified place inside its uncertainty (the published one, with
   the failed matches' doubt; chi-square gate at `reloc_gate_probability` on x, y) is taken at
   once; one outside it (a kidnap, or a look-alike place while the vehicle drives where the map
   has nothing) only after `reloc_confirmations` verified answers in a row, taken at least
   `reloc_spacing_m` of travel apart, agree with each other once carried forward by the filter's
   motion (within `reloc_agree_m`, `reloc_agree_deg`); with no new answer, the waiting place
   carried by the filter's motion is verified again on a scan that far on (`_pending_answer`).
   After a relocalization the next
   `probation_scans` matches must keep a median confidence at the verification bar of before,
   else the track is declared lost again (single answers off the map once jumped the track to
   look-alike places; docs/tracking.md). While lost, only matches at the verification bar update
   the filter, and `recover_after` of them in a row end the loss (the track recovered by itself).
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2, compose_jacobian_left, rot3, wrap_angle
from radar_lidar_loc.radar import PolarScan
from radar_lidar_loc.tracking.bev import radar_bev
from radar_lidar_loc.tracking.filter import FilterConfig, PoseEKF, UpdateOutcome
from radar_lidar_loc.tracking.map_agreement import map_agreement, strong_returns
from radar_lidar_loc.tracking.matcher import LearnedEmbedder, Matcher, MatcherConfig, MatchResult, RawEmbedder
from radar_lidar_loc.tracking.radar_odometry import RadarIncrement, RadarOdometry, RadarOdometryConfig

METHODS = ("shared_embedding", "handcrafted", "odometry_only")

STATUS_WAITING_POSE = "waiting_for_initial_pose"
STATUS_TRACKING = "tracking"
STATUS_LOST = "lost"
# TrackResult.motion_prior: what predicted the scan.
PRIOR_WHEEL = "wheel_odometry"
PRIOR_RADAR = "radar_odometry"
PRIOR_CONSTANT_VELOCITY = "constant_velocity"
MIN_BASELINE = 5  # good matches before the confidence baseline is used


@dataclass
class LocalizerConfig:
    """Configuration of the whole online pipeline (YAML: config/tracker.yaml `localizer:`).

    method: "shared_embedding" (learned matcher), "handcrafted" (raw radar vs occupancy) or
      "odometry_only" (dead reckoning from the initial pose, no matching).
    weights: tracking-net weights file; "" = the shipped `nn/weights/tracking.pt`.
    motion_compensation: de-skew each scan with the current velocity before matching.
    doppler_beta_s: the radar's Doppler range shift (m per m/s of radial speed; Navtech CTS350-X
      0.049), undone with the de-skew's velocity for the handcrafted matcher and for tracking
      weights trained with the correction (their record's `doppler_beta_s` > 0); weights trained
      without it (e.g. the shipped ones before 2026-12-15) get the shift left in, as in their training.
    min_confidence: matches below this (1 - normalised entropy) are not used.
    lost_after_failures, lost_position_std_m: loss-of-track criteria (see module docstring).
    weak_ratio, baseline_scans: a match below weak_ratio x the median confidence of the last
      baseline_scans good matches is weak (not used, counts as a failure).
    nis_window, nis_probability: lost when the mean NIS of the last nis_window updates exceeds
      chi2_{3 nis_window}(nis_probability) / nis_window.
    recover_after: good matches in a row that end a loss without a global fix.
    relocalize_every: while lost, scans between global-localization attempts.
    verify_candidates, verify_ratio, verify_min_confidence, verify_separation_m,
      verify_ambiguity_ratio, verify_agreement_ratio: verification of global-localization
      hypotheses with the tracking matcher (see module docstring).
    agreement_radius_m, agreement_quantile, agreement_tolerance_px: the wide map agreement a rival
      is judged by (`tracking.map_agreement`): a window of this radius (m) at the matcher's
      resolution, the BEV's strongest returns (pixels at or above this quantile of the positive
      ones), within this many pixels of an occupied map cell.
    reloc_gate_probability, reloc_confirmations, reloc_spacing_m, reloc_agree_m, reloc_agree_deg,
      probation_scans: while lost, a verified place outside the chi-square gate of the
      dead-reckoned pose needs this many agreeing verified answers in a row; a relocalization is
      undone when the following matches are weak (see module docstring).
    initial_std_m, initial_std_deg: covariance given to a pose from /initialpose without one.
    failure_doubt_m, failure_doubt_deg: per failed match in a row, the published covariance gets
      this standard deviation's square added on x, y (m) and yaw (deg) on top of the filter's.
    widen_max_steps: while 3 sigma of the filter's position (yaw) exceeds the matcher's search, the
      scan is also matched from predictions 1.6 search ranges apart, up to this many per side and
      axis (1: a 3 x 3 grid, and +-1.6 x the yaw search); 0 = never.
    radar_odometry: the motion prior for scans without wheel odometry (`tracking.radar_odometry`).
    map_supersample, map_threshold: map windows are fetched at resolution / map_supersample and
      max-pooled, then cells above map_threshold become 1: the binary "any map cell under the
      pixel" occupancy the net was trained on (the simulator's map windows), from a map store's
      saturating hit counts.
    """

    method: str = "shared_embedding"
    weights: str = ""
    motion_compensation: bool = True
    doppler_beta_s: float = 0.049
    min_confidence: float = 0.1
    lost_after_failures: int = 3
    lost_position_std_m: float = 5.0
    # After a kidnap the matcher still finds a plausible offset at the wrong place, with a flatter
    # posterior (0.25-0.5 x the baseline) that the gate lets through for tens of scans; a right
    # place stays above ~0.6 x (docs/tracking.md, "Loss of track").
    weak_ratio: float = 0.5
    baseline_scans: int = 30
    nis_window: int = 5
    nis_probability: float = 0.9999999
    recover_after: int = 5
    relocalize_every: int = 2
    # Validation-seed drives (950, every 4th scan, with the map agreement below): 15 places (from
    # the descriptor's top 40) instead of 10 took urban / riverside verified R2L from 89.7 / 86.7 %
    # to 94.1 / 89.2 % at precision 99.4 / 100 % (98.2 / 98.6 % with 10): the right place is more
    # often among them, also as the rival that stops a wrong answer. ~60-100 ms per place here.
    verify_candidates: int = 15
    verify_ratio: float = 0.7
    # Validation-seed drives (950, every 8th scan, tracking weights of 2026-12-15): 0.6 instead
    # gave precision 100 / 98.5 / 100 % (urban / riverside / campus) instead of 100 / 95.9 / 100 %
    # for 5-10 points less recall.
    verify_min_confidence: float = 0.5
    verify_separation_m: float = 10.0
    # A rival place as confident as the best within this ratio makes the answer ambiguous, unless
    # one of them agrees with the map out to agreement_radius_m (tracking/map_agreement.py) by
    # more than 1 / verify_agreement_ratio over every other (0 = confidence alone decides).
    # Validation-seed drives (950, every 4th scan, 15 places): 0.9 gave urban / riverside verified
    # R2L 94.1 / 89.2 % at precision 99.4 / 100 % (0.85: 92.4 / 86.7 %, same precision; confidence
    # alone: 89.2 / 81.3 %). With 10 places, 0.85 took urban / riverside / campus from 88.1 / 84.3 /
    # 98.3 % to 90.3 / 87.3 / 98.3 %.
    verify_ambiguity_ratio: float = 0.8
    verify_agreement_ratio: float = 0.9
    agreement_radius_m: float = 100.0
    agreement_quantile: float = 0.97
    agreement_tolerance_px: int = 1
    reloc_gate_probability: float = 0.999
    reloc_confirmations: int = 2
    reloc_spacing_m: float = 4.0
    probation_scans: int = 8
    reloc_agree_m: float = 3.0
    reloc_agree_deg: float = 5.0
    initial_std_m: float = 1.0
    initial_std_deg: float = 2.0
    # A failed match is evidence against the prediction: the published covariance (not the
    # filter's) grows by these variances per failed match in a row, so a pose the matcher no
    # longer confirms is never published as confident.
    failure_doubt_m: float = 1.5
    failure_doubt_deg: float = 2.0
    # While the filter's uncertainty outgrows the matcher's +-6 m / +-6 deg (a gap in the scans or
    # the map, a long loss), the match is searched from a grid of predictions around it.
    widen_max_steps: int = 1
    map_supersample: int = 2
    map_threshold: float = 0.2
    matcher: MatcherConfig = field(default_factory=MatcherConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    radar_odometry: RadarOdometryConfig = field(default_factory=RadarOdometryConfig)

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise BadInputError(f"parameter 'method' must be one of {', '.join(METHODS)}, got '{self.method}'")
        if not 0.0 <= self.min_confidence < 1.0:
            raise BadInputError(f"parameter 'min_confidence' must be in [0, 1), got {self.min_confidence}")
        if self.lost_after_failures < 1 or self.relocalize_every < 1:
            raise BadInputError("parameters 'lost_after_failures' and 'relocalize_every' must be >= 1")
        if self.map_supersample < 1 or not 0.0 <= self.map_threshold < 1.0:
            raise BadInputError("parameters 'map_supersample' >= 1 and 'map_threshold' in [0, 1) are needed")
        if not 0.0 <= self.doppler_beta_s < 1.0:
            raise BadInputError(f"parameter 'doppler_beta_s' must be in [0, 1) s, got {self.doppler_beta_s}")
        if self.lost_position_std_m <= 0 or self.initial_std_m <= 0 or self.initial_std_deg <= 0:
            raise BadInputError("parameters 'lost_position_std_m', 'initial_std_m', 'initial_std_deg' must be > 0")
        if not 0.0 < self.verify_ambiguity_ratio <= 1.0:
            raise BadInputError(f"parameter 'verify_ambiguity_ratio' must be in (0, 1], got {self.verify_ambiguity_ratio}")
        if not 0.0 <= self.verify_agreement_ratio <= 1.0:
            raise BadInputError(f"parameter 'verify_agreement_ratio' must be in [0, 1], got {self.verify_agreement_ratio}")
        if (self.agreement_radius_m <= 0 or not 0.0 < self.agreement_quantile < 1.0
                or self.agreement_tolerance_px < 0):
            raise BadInputError("parameters 'agreement_radius_m' > 0, 'agreement_quantile' in (0, 1) and "
                                "'agreement_tolerance_px' >= 0 are needed")
        for name in ("weak_ratio", "verify_ratio", "verify_min_confidence"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise BadInputError(f"parameter '{name}' must be in [0, 1), got {getattr(self, name)}")
        if min(self.baseline_scans, self.nis_window, self.recover_after, self.verify_candidates,
               self.reloc_confirmations) < 1:
            raise BadInputError("parameters 'baseline_scans', 'nis_window', 'recover_after', 'verify_candidates', "
                                "'reloc_confirmations' must be >= 1")
        if self.widen_max_steps < 0:
            raise BadInputError(f"parameter 'widen_max_steps' must be >= 0, got {self.widen_max_steps}")
        if self.failure_doubt_m < 0 or self.failure_doubt_deg < 0:
            raise BadInputError("parameters 'failure_doubt_m' and 'failure_doubt_deg' must be >= 0")
        if self.reloc_spacing_m < 0 or self.probation_scans < 0:
            raise BadInputError("parameters 'reloc_spacing_m' and 'probation_scans' must be >= 0")
        if not 0.5 < self.reloc_gate_probability < 1.0 or self.reloc_agree_m <= 0 or self.reloc_agree_deg <= 0:
            raise BadInputError("parameters 'reloc_gate_probability' in (0.5, 1), 'reloc_agree_m' > 0 and "
                                "'reloc_agree_deg' > 0 are needed")
        if not 0.5 < self.nis_probability < 1.0 or self.verify_separation_m <= 0:
            raise BadInputError("parameters 'nis_probability' in (0.5, 1) and 'verify_separation_m' > 0 are needed")


@dataclass
class TrackResult:
    """What the localizer made of one scan.

    pose: base_link in map; covariance (3, 3) over (x m, y m, yaw rad): the filter's, widened
    while matches fail (`LocalizerConfig.failure_doubt_m`); status: "tracking" or
    "lost"; velocity: (vx m/s, vy m/s, wz rad/s) of base_link in its own frame; match/update: the
    matcher's and the gate's outcome (None when not run); relocalized: this scan re-initialised
    the filter from global localization; runtime_ms: wall time of `process` for this scan.
    """

    stamp_ns: int
    pose: Pose2
    covariance: np.ndarray
    status: str
    velocity: tuple[float, float, float]
    match: MatchResult | None
    update: UpdateOutcome | None
    relocalized: bool
    failures_in_row: int
    lost_scans: int
    relocalizations: int
    runtime_ms: float
    loss_reason: str = ""  # why the track is (or was just declared) lost; "" while tracking
    confidence_baseline: float = float("nan")  # running median confidence of good matches
    map_missing: bool = False  # the map source does not cover the scan's surroundings: not matched
    motion_prior: str = ""  # PRIOR_*: what predicted this scan; "" when it was not predicted (a fix)


def binary_window(map_source, pose: Pose2, size_px: int, resolution_m: float, supersample: int = 2,
                  threshold: float = 0.2) -> np.ndarray:
    """(W, W) float32 in {0, 1}: the map window at `pose` (map frame) as the matcher sees it.

    Fetched at resolution_m / supersample and max-pooled, then cells above `threshold` become 1:
    "any map cell under the pixel", from a map store's saturating hit counts
    (`LocalizerConfig.map_supersample`, `map_threshold`).
    """
    k = supersample
    w = np.asarray(map_source.window(pose.x, pose.y, pose.yaw, size_px * k, resolution_m / k), dtype=np.float32)
    if k > 1:
        w = w.reshape(size_px, k, size_px, k).max(axis=(1, 3))
    return (w > threshold).astype(np.float32)


def make_embedder(cfg: LocalizerConfig):
    """The matcher's embedder for a method (loads weights for the learned one)."""
    if cfg.method == "handcrafted":
        return RawEmbedder()
    from radar_lidar_loc.nn.tracking_net import load_tracking_net, training_doppler_beta
    from radar_lidar_loc.nn.weights import set_threads

    set_threads()
    net, meta = load_tracking_net(cfg.weights or None)
    return LearnedEmbedder(net, doppler_corrected=training_doppler_beta(meta) > 0)


class Localizer:
    """The online localizer (docs/internal-api.md).

    map_store: anything with `.window(x, y, yaw, size_px, resolution_m) -> (W, W) float32`
      (a `MapStore`, or the tracker node's window on `/map/local`); may be None until a map arrives
      (`set_map_source`).
    global_localizer: anything with `.localize(scan, base_to_radar) -> GlobalPose | None` (None: no new
      answer), or None.
    base_to_radar: the radar's mounting pose on base_link.
    """

    def __init__(self, map_store, config: LocalizerConfig | None = None, global_localizer=None,
                 base_to_radar: Pose2 = Pose2(), embedder=None) -> None:
        self.cfg = config or LocalizerConfig()
        self.map_store = map_store
        self.global_localizer = global_localizer
        self.base_to_radar = base_to_radar
        self.ekf = PoseEKF(self.cfg.filter)
        self.matcher: Matcher | None = None
        self.radar_odometry: RadarOdometry | None = None
        if self.cfg.method != "odometry_only":
            self.matcher = Matcher(embedder if embedder is not None else make_embedder(self.cfg), self.cfg.matcher)
            if self.cfg.radar_odometry.enabled:
                # Its own matcher (its window is the previous scan), the same network.
                self.radar_odometry = RadarOdometry(self.matcher.embedder, self.cfg.matcher, base_to_radar,
                                                    self.cfg.radar_odometry, self.cfg.motion_compensation,
                                                    self._doppler_beta())
        self.relocalizations = 0
        self.lost_scans = 0
        self.searched_poses = 0  # predictions the last match was searched from (1 unless widened)
        self.reset()

    # ------------------------------------------------------------------ control
    def reset(self) -> None:
        """Forget the pose and all motion history (time jump, or before a new drive)."""
        self.ekf = PoseEKF(self.cfg.filter)
        self._last_stamp_ns: int | None = None
        self._last_odom: Pose2 | None = None
        self._velocity = np.zeros(3)
        self._failures = 0
        self._successes = 0
        self._lost = False
        self._loss_reason = ""
        self._since_reloc_try = 0
        self._good_confidences: deque[float] = deque(maxlen=self.cfg.baseline_scans)
        self._nis: deque[float] = deque(maxlen=self.cfg.nis_window)
        self._nis_bound = float(chi2.ppf(self.cfg.nis_probability, 3 * self.cfg.nis_window)) / self.cfg.nis_window
        self.last_verification = ""  # plain-language account of the last hypothesis check
        # While lost: (verified pose, filter pose then, agreeing answers so far) of a far answer.
        self._pending_reloc: tuple[Pose2, Pose2, int] | None = None
        # After a relocalization: (confidence needed, confidences of the matches since).
        self._probation: tuple[float, list[float]] | None = None
        if self.matcher is not None:
            self.matcher.clear_map()
        if self.radar_odometry is not None:
            self.radar_odometry.reset()

    def warm_up(self) -> None:
        """Run the matcher's network at each image size it will see, so the first real scan does
        not pay torch's first-call set-up (~0.15 s on this 2-core machine, quiet)."""
        if self.matcher is None:
            return
        cfg = self.cfg.matcher
        for size, kind in ((cfg.radar_px, "radar"), (cfg.anchor_px, "map")):
            for _ in range(2):
                self.matcher.embedder.embed(np.zeros((size, size), np.float32), kind)

    def set_map_source(self, map_store) -> None:
        """Replace the map (e.g. a new /map/local window); the embedded window is refreshed."""
        self.map_store = map_store
        if self.matcher is not None:
            self.matcher.clear_map()

    @property
    def initialized(self) -> bool:
        return self.ekf.initialized

    @property
    def lost(self) -> bool:
        return self._lost

    @property
    def awaiting_confirmation(self) -> bool:
        """While lost: a verified place outside the track's gate waits for an agreeing answer."""
        return self._pending_reloc is not None

    def set_initial_pose(self, pose: Pose2, cov3: np.ndarray | None = None) -> None:
        """Start tracking at `pose` (base_link in map) with `cov3` (3x3; None = the configured one).

        Raises BadInputError for a non-finite pose or a covariance that is not positive definite.
        """
        if cov3 is None:
            cov3 = np.diag([self.cfg.initial_std_m ** 2, self.cfg.initial_std_m ** 2,
                            math.radians(self.cfg.initial_std_deg) ** 2])
        self.ekf.initialize(pose, cov3)
        self._pending_reloc = None
        self._probation = None
        self._failures = 0
        self._successes = 0
        self._lost = False
        self._loss_reason = ""
        self._nis.clear()
        self._velocity = np.zeros(3)
        self._last_odom = None

    # ------------------------------------------------------------------ per scan
    def process(self, stamp_ns: int, scan: PolarScan, odom: Pose2 | tuple | None = None) -> TrackResult | None:
        """Track one scan (stamp in ns; odom = base_link pose in the odom frame or None).

        Returns None while there is no initial pose (and global localization could not give one).
        A stamp earlier than the previous one resets the localizer (a looping bag).
        """
        t0 = time.perf_counter()
        if odom is not None and not isinstance(odom, Pose2):
            odom = Pose2.from_array(odom)
        if self._last_stamp_ns is not None and stamp_ns < self._last_stamp_ns:
            self.reset()
        relocalized = False
        prev_pose = self.ekf.pose if self.ekf.initialized else None
        # Paired with the previous scan whenever odometry is missing, also before the first fix:
        # the scan after it is then predicted with the motion, not from standstill.
        increment = (self.radar_odometry.step(stamp_ns, scan)
                     if odom is None and self.radar_odometry is not None else None)
        if odom is not None and self.radar_odometry is not None:
            self.radar_odometry.reset()  # a later scan without odometry pairs with no stale scan
        prior = ""
        if not self.ekf.initialized:
            if not self._try_global(scan):
                self._last_stamp_ns = stamp_ns
                return None
            relocalized = True
        else:
            prior = self._predict(stamp_ns, odom, increment)
        self._last_odom = odom
        dt = (stamp_ns - self._last_stamp_ns) * 1e-9 if self._last_stamp_ns is not None else 0.0
        self._last_stamp_ns = stamp_ns

        match = update = None
        map_missing = self.matcher is not None and not relocalized and not self.covers(self.ekf.pose)
        if self.matcher is not None and not map_missing and not relocalized:
            match, update = self._match_and_update(scan)
            ok = update is not None and update.accepted
            self._failures = 0 if ok else self._failures + 1
            self._successes = self._successes + 1 if ok else 0
            if update is not None:
                self._nis.append(update.mahalanobis_sq)
            if self._probation is not None:
                self._probation[1].append(match.confidence if match is not None else 0.0)
            if ok and not self._lost and self._probation is None:
                self._good_confidences.append(match.confidence)
            if self._lost and self._successes >= self.cfg.recover_after:
                self._lost = False  # matches agree with the track again: recovered without a global fix
                self._loss_reason = ""
        if self.matcher is not None and not self._lost and not relocalized:
            reason = self._loss_check()
            if reason:
                self._lost, self._loss_reason = True, reason
                self._since_reloc_try = self.cfg.relocalize_every  # try global localization at once
        if self._lost:
            self.lost_scans += 1
            self._since_reloc_try += 1
            if self._since_reloc_try >= self.cfg.relocalize_every:
                self._since_reloc_try = 0
                if self._try_global(scan):
                    relocalized = True
        if relocalized and increment is not None:
            self._velocity = np.array(increment.velocity)  # the motion is known: not from standstill
        elif odom is None and increment is None and not relocalized and prev_pose is not None and dt > 0:
            # Constant-velocity model: velocity from the filtered track, lightly smoothed.
            step = prev_pose.inverse() @ self.ekf.pose
            self._velocity = 0.5 * self._velocity + 0.5 * np.array([step.x, step.y, step.yaw]) / dt
        return TrackResult(stamp_ns, self.ekf.pose, self.published_covariance(),
                           STATUS_LOST if self._lost else STATUS_TRACKING,
                           tuple(float(v) for v in self._velocity), match, update, relocalized, self._failures,
                           self.lost_scans, self.relocalizations, (time.perf_counter() - t0) * 1000.0,
                           self._loss_reason, self.confidence_baseline, map_missing,
                           "" if relocalized else prior)

    def published_covariance(self) -> np.ndarray:
        """The filter's covariance widened by `failure_doubt_*` per failed match in a row (3x3)."""
        k = self._failures
        return self.ekf.covariance + np.diag([k * self.cfg.failure_doubt_m ** 2, k * self.cfg.failure_doubt_m ** 2,
                                              k * math.radians(self.cfg.failure_doubt_deg) ** 2])

    def map_radius_m(self) -> float:
        """Radius (m) around the radar that a match reads from the map: the scored disc plus the search."""
        c = self.cfg.matcher
        return (c.disc_radius_px + c.search_px) * c.resolution_m

    def covers(self, base: Pose2) -> bool:
        """Whether the map source holds the map a match at base pose `base` needs (a map store always
        does; a window received from the map server only around its centre)."""
        if self.map_store is None:
            return False
        covers = getattr(self.map_store, "covers", None)
        radar = base @ self.base_to_radar
        return covers is None or bool(covers(radar.x, radar.y, self.map_radius_m()))

    @property
    def confidence_baseline(self) -> float:
        """Median confidence of the recent good matches (nan before there are a few)."""
        if len(self._good_confidences) < MIN_BASELINE:
            return float("nan")
        return float(np.median(self._good_confidences))

    def _loss_check(self) -> str:
        """Why the track is lost now ("" = it is not)."""
        if self._probation is not None and len(self._probation[1]) >= self.cfg.probation_scans:
            need, confs = self._probation
            self._probation = None
            if float(np.median(confs)) < need:
                return (f"relocalization not confirmed: median match confidence {np.median(confs):.2f} over "
                        f"{len(confs)} scans < {need:.2f}")
        if self._failures >= self.cfg.lost_after_failures:
            return f"{self._failures} failed or weak matches in a row"
        if len(self._nis) == self.cfg.nis_window and float(np.mean(self._nis)) > self._nis_bound:
            return f"mean NIS {np.mean(self._nis):.1f} of the last {len(self._nis)} updates > {self._nis_bound:.1f}"
        pos_std = math.sqrt(max(self.ekf.covariance[0, 0], self.ekf.covariance[1, 1]))
        if pos_std > self.cfg.lost_position_std_m:
            return f"position std {pos_std:.1f} m > {self.cfg.lost_position_std_m} m"
        return ""

    def relocalize(self, scan: PolarScan) -> bool:
        """Ask the global localizer now (the `~/relocalize` service); True if it gave a pose."""
        return self._try_global(scan)

    # ------------------------------------------------------------------ internals
    def _try_global(self, scan: PolarScan) -> bool:
        if self.global_localizer is None:
            return False
        gp = self.global_localizer.localize(scan, self.base_to_radar)
        if gp is None:  # the source has no new answer (e.g. a topic's answer was used already)
            gp = self._pending_answer()
            if gp is None:
                return False
        if self.matcher is None or self.map_store is None:  # nothing to verify with: trust a confident answer
            if not gp.confident:
                return False
            pose, cov = gp.pose, np.asarray(gp.covariance, dtype=np.float64)
        else:
            verified = self.verify_hypotheses(scan, gp)
            if verified is None:
                self._pending_reloc = None
                return False
            pose, cov = verified
        if self.ekf.initialized and not self._confirmed(pose):
            return False
        was_initialized = self.ekf.initialized
        velocity = self._velocity.copy()
        base = self.confidence_baseline
        self.set_initial_pose(pose, cov)
        self._velocity = velocity  # the vehicle's motion is still known from odometry
        if was_initialized:
            self.relocalizations += 1
            if self.cfg.probation_scans and not math.isnan(base):
                self._probation = (self._verify_bar(base), [])
        return True

    def _pending_answer(self) -> _Hypothesis | None:
        """While a verified place outside the gate waits for an agreeing answer: that place carried
        by the filter's motion, once the vehicle has moved `reloc_spacing_m` since, as this scan's
        hypothesis. Verified again on this later scan it is the agreeing answer the confirmation
        asks for (two scans that far apart matching the map at poses odometry links), without
        waiting seconds for the global localizer's next one; if it fails, the place is dropped."""
        if self._pending_reloc is None or self.matcher is None or self.map_store is None:
            return None
        prev, track_then, _ = self._pending_reloc
        if track_then.distance(self.ekf.pose) < self.cfg.reloc_spacing_m:
            return None
        carried = prev @ (track_then.inverse() @ self.ekf.pose)
        return _Hypothesis(carried) if self.covers(carried) else None

    def _confirmed(self, pose: Pose2) -> bool:
        """While lost: may the track jump to the verified `pose`? (module docstring, step 6)"""
        p = self.published_covariance()[:2, :2]  # the failed matches' doubt included
        d = np.array([pose.x - self.ekf.pose.x, pose.y - self.ekf.pose.y])
        m2 = float(d @ np.linalg.solve(p + np.eye(2) * 1e-6, d))
        if m2 <= chi2.ppf(self.cfg.reloc_gate_probability, 2):
            self._pending_reloc = None
            return True
        count = 1
        if self._pending_reloc is not None:
            prev, track_then, n = self._pending_reloc
            if track_then.distance(self.ekf.pose) < self.cfg.reloc_spacing_m:
                return False  # too close to the last answer to be independent evidence: wait
            carried = prev @ (track_then.inverse() @ self.ekf.pose)  # moved as the filter moved since
            if (carried.distance(pose) <= self.cfg.reloc_agree_m
                    and abs(wrap_angle(carried.yaw - pose.yaw)) <= math.radians(self.cfg.reloc_agree_deg)):
                count = n + 1
        if count >= self.cfg.reloc_confirmations:
            self._pending_reloc = None
            self.last_verification += f"; {_metres(d)} from the track, confirmed by {count} answers"
            return True
        self._pending_reloc = (pose, self.ekf.pose, count)
        self.last_verification += (f"; {_metres(d)} from the track (outside its gate): {count} of "
                                   f"{self.cfg.reloc_confirmations} agreeing answers")
        return False

    def _hypotheses(self, gp) -> list[Pose2]:
        """The global answer and its other candidates, one per place, best first."""
        poses = [gp.pose] + [c[2] for c in getattr(gp, "candidates", ()) or ()]
        out: list[Pose2] = []
        for p in poses:
            if all(p.distance(q) > 2.0 for q in out):
                out.append(p)
            if len(out) >= self.cfg.verify_candidates:
                break
        return out

    def verify_hypotheses(self, scan: PolarScan, gp, velocity: tuple[float, float, float] | None = None
                          ) -> tuple[Pose2, np.ndarray] | None:
        """Check a global answer's hypotheses (`gp.pose`, then `gp.candidates`) with the tracking
        matcher: (verified base_link pose in map, its 3x3 covariance) or None, with the account in
        `last_verification`. Needs a matcher (any method but odometry_only) and a map source.

        velocity: base_link's (vx m/s, vy m/s, wz rad/s) in its own frame while the scan was taken
        (from wheel odometry), for the de-skew and Doppler correction; None = this localizer's own
        track velocity (zero before it tracks)."""
        if self.matcher is None or self.map_store is None:
            raise BadInputError("hypothesis verification needs the tracking matcher and a map")
        base = self.confidence_baseline
        need = self._verify_bar(base)
        matched = []  # (confidence, base pose, covariance, matched radar pose) of every match off the edge
        notes = []
        bev = self._bev(scan, self.cfg.matcher.radar_px, velocity)  # one scan: one BEV for every place
        for hyp in self._hypotheses(gp):
            if not self.covers(hyp):
                notes.append(f"({hyp.x:.1f}, {hyp.y:.1f}): no map there yet")
                continue
            match, pose, cov = self._match_at(scan, hyp, refine=True, bev=bev)
            notes.append(f"({hyp.x:.1f}, {hyp.y:.1f}): confidence {match.confidence:.2f}"
                         + (" at edge" if match.at_edge else ""))
            if not match.at_edge:
                matched.append((match.confidence, pose, cov, match.pose))
        self.matcher.clear_map()  # the anchor is at the last hypothesis: refetch at the track
        matched.sort(key=lambda t: -t[0])
        if not matched or matched[0][0] < need:
            self.last_verification = f"no hypothesis verified (need confidence >= {need:.2f}): " + "; ".join(notes)
            return None
        best = matched[0]
        # Rivals need not pass the bar themselves: a place elsewhere that fits nearly as well makes
        # the answer ambiguous either way (else raising the bar turns refusals into wrong answers).
        rivals = [t for t in matched[1:] if t[1].distance(best[1]) > self.cfg.verify_separation_m
                  and t[0] >= self.cfg.verify_ambiguity_ratio * best[0]]
        if rivals and self.cfg.verify_agreement_ratio > 0:
            # Places that match the matcher's disc about equally: the one whose strong returns lie on
            # the map clearly best out to agreement_radius_m is the answer (if it clears the bar).
            group = [best, *rivals]
            strong = strong_returns(self._bev(scan, 2 * self._agreement_px(), velocity), self.cfg.agreement_quantile)
            agreement = [self._agreement(strong, t[3]) for t in group]
            notes.append("map agreement " + ", ".join(f"({t[1].x:.1f}, {t[1].y:.1f}) {a:.2f}"
                                                      for t, a in zip(group, agreement, strict=True)))
            k = int(np.argmax(agreement))
            best = group[k]
            rivals = [t for t, a in zip(group, agreement, strict=True)
                      if t is not best and t[1].distance(best[1]) > self.cfg.verify_separation_m
                      and a >= self.cfg.verify_agreement_ratio * agreement[k]]
            if best[0] < need:
                self.last_verification = (f"no hypothesis verified: the place that agrees best with the map has "
                                          f"confidence {best[0]:.2f} < {need:.2f}: " + "; ".join(notes))
                return None
        if rivals:
            self.last_verification = (f"ambiguous: {len(rivals) + 1} places match "
                                      f"(need confidence >= {need:.2f}): " + "; ".join(notes))
            return None
        self.last_verification = f"verified (need confidence >= {need:.2f}): " + "; ".join(notes)
        # A little extra uncertainty on top of one scan's match: the filter settles over the next scans.
        cov = best[2] + np.diag([0.25, 0.25, math.radians(1.0) ** 2])
        return best[1], cov

    def _verify_bar(self, base: float) -> float:
        """Confidence a verified place (and, while lost or on probation, a match) needs: the global
        localizer's own bar `verify_min_confidence`, lower on drives whose matches are generally
        weaker (`verify_ratio` x the running baseline `base`; nan = none yet). A bar above the
        global localizer's refused right answers on streets that match less well than the
        baseline's."""
        if math.isnan(base):
            return self.cfg.verify_min_confidence
        return min(self.cfg.verify_ratio * base, self.cfg.verify_min_confidence)

    def _agreement_px(self) -> int:
        """Half-width (pixels) of the wide map-agreement window."""
        return int(math.ceil(self.cfg.agreement_radius_m / self.cfg.matcher.resolution_m))

    def _agreement(self, strong: np.ndarray, radar_pose: Pose2) -> float:
        """Wide map agreement of a scan's strong returns at a matched radar pose (map frame)."""
        window = binary_window(self.map_store, radar_pose, strong.shape[0], self.cfg.matcher.resolution_m,
                               self.cfg.map_supersample, self.cfg.map_threshold)
        return map_agreement(strong, window, self.cfg.agreement_tolerance_px)

    def _bev(self, scan: PolarScan, width_px: int, velocity: tuple[float, float, float] | None) -> np.ndarray:
        """The scan's BEV (radar frame) as the matcher sees it: de-skewed with base_link's `velocity`
        (None = the track's) when motion compensation is on, Doppler undone as the weights expect."""
        v = self._radar_velocity(velocity) if self.cfg.motion_compensation else None
        return radar_bev(scan, self.cfg.matcher.resolution_m, width_px, v, self._doppler_beta())

    def _match_at(self, scan: PolarScan, base: Pose2, refine: bool,
                  bev: np.ndarray | None = None) -> tuple[MatchResult, Pose2, np.ndarray]:
        """Match `scan` around base pose `base` (map window fetched there); (match, matched base pose,
        its covariance). `refine`: match once more from the result when it lands at the search edge.
        `bev`: the scan's matcher BEV when the caller made it already (`_bev`); None = made here with
        the track's velocity."""
        cfg = self.cfg.matcher
        predicted_radar = base @ self.base_to_radar
        if self.matcher.needs_map(predicted_radar):
            self.matcher.set_map(self._fetch_window(predicted_radar), predicted_radar)
        if bev is None:
            bev = self._bev(scan, cfg.radar_px, None)
        match = self.matcher.match(bev, predicted_radar)
        if refine and match.at_edge:
            if self.matcher.needs_map(match.pose):
                self.matcher.set_map(self._fetch_window(match.pose), match.pose)
            match = self.matcher.match(bev, match.pose)
        # Offset covariance -> radar pose (rotate by the predicted yaw) -> base pose (T_r @ E^-1).
        e_inv = self.base_to_radar.inverse()
        j1 = rot3(match.pose.yaw - float(match.offset[2]))
        j2 = compose_jacobian_left(match.pose, e_inv)
        r = j2 @ j1 @ match.covariance @ j1.T @ j2.T
        return match, match.pose @ e_inv, r

    def _predict(self, stamp_ns: int, odom: Pose2 | None, increment: RadarIncrement | None) -> str:
        """Predict the filter to `stamp_ns` -> the prior used (PRIOR_*)."""
        dt = (stamp_ns - self._last_stamp_ns) * 1e-9 if self._last_stamp_ns is not None else 0.0
        if odom is not None and self._last_odom is not None:
            u = self._last_odom.inverse() @ odom
            if dt > 0:
                self._velocity = np.array([u.x, u.y, u.yaw]) / dt
            self.ekf.predict(u)
            return PRIOR_WHEEL
        if odom is None and increment is not None and abs(increment.dt_s - dt) < 1e-6:
            # The pair spans exactly this prediction (same previous scan): its motion and covariance.
            self._velocity = np.array(increment.velocity)
            self.ekf.predict(increment.u, noise_cov=increment.covariance)
            return PRIOR_RADAR
        v = self._velocity
        self.ekf.predict(np.array([v[0] * dt, v[1] * dt, v[2] * dt]), constant_velocity=True)
        return PRIOR_CONSTANT_VELOCITY

    def _doppler_beta(self) -> float:
        """The Doppler constant to undo in this localizer's BEVs: the radar's, unless the matcher's
        network was trained on uncorrected scans (it then expects the shift left in)."""
        if not self.cfg.motion_compensation or not getattr(self.matcher.embedder, "doppler_corrected", True):
            return 0.0
        return self.cfg.doppler_beta_s

    def _radar_velocity(self, base_velocity: tuple[float, float, float] | None = None) -> tuple[float, float, float]:
        """base_link velocity (body frame; None = the track's) carried to the radar, in the radar frame."""
        vx, vy, wz = self._velocity if base_velocity is None else base_velocity
        e = self.base_to_radar
        vrx, vry = vx - wz * e.y, vy + wz * e.x
        c, s = math.cos(e.yaw), math.sin(e.yaw)
        return (c * vrx + s * vry, -s * vrx + c * vry, wz)

    def _fetch_window(self, pose: Pose2) -> np.ndarray:
        """The anchor map window at `pose` (radar frame in map), binary as in training."""
        return binary_window(self.map_store, pose, self.cfg.matcher.anchor_px, self.cfg.matcher.resolution_m,
                             self.cfg.map_supersample, self.cfg.map_threshold)

    def _search_poses(self) -> list[Pose2]:
        """Base poses to match from: the prediction, and (not while lost) when its uncertainty (3
        sigma of the filter, which grows with the motion since the last match) reaches past the
        matcher's search, a grid of predictions around it whose searches overlap (at most
        `widen_max_steps` per side and axis), and a turn either way when the yaw's does."""
        pred = self.ekf.pose
        poses = [pred]
        if self.cfg.widen_max_steps < 1 or self._lost:
            # While lost the global localizer finds the place: a wide search there costs up to 11
            # matches a scan and mostly finds look-alikes.
            return poses
        c = self.cfg.matcher
        p = self.ekf.covariance
        reach_xy = 3.0 * math.sqrt(max(float(np.linalg.eigvalsh(p[:2, :2])[-1]), 0.0))
        if reach_xy > c.search_m:
            step = 1.6 * c.search_m  # neighbouring searches overlap by a fifth
            n = min(self.cfg.widen_max_steps, math.ceil((reach_xy - c.search_m) / step))
            poses += [pred @ Pose2(i * step, j * step, 0.0) for i in range(-n, n + 1) for j in range(-n, n + 1)
                      if (i, j) != (0, 0)]
        if math.degrees(3.0 * math.sqrt(max(float(p[2, 2]), 0.0))) > c.search_deg:
            turn = math.radians(1.6 * c.search_deg)
            poses += [pred @ Pose2(0.0, 0.0, turn), pred @ Pose2(0.0, 0.0, -turn)]
        return poses

    def _match_and_update(self, scan: PolarScan) -> tuple[MatchResult | None, UpdateOutcome | None]:
        poses = self._search_poses()
        self.searched_poses = len(poses)
        best = None
        for base in poses:
            if base is not poses[0] and not self.covers(base):
                continue
            cand = self._match_at(scan, base, refine=False)
            if best is None or (best[0].at_edge and not cand[0].at_edge) or (
                    cand[0].at_edge == best[0].at_edge and cand[0].confidence > best[0].confidence):
                best = cand
        match, z, r = best
        if match.at_edge or match.confidence < self.cfg.min_confidence:
            return match, None
        base = self.confidence_baseline
        if not math.isnan(base) and match.confidence < self.cfg.weak_ratio * base:
            return match, None  # weak: a flatter posterior than this place gives (wrong place?)
        if self._lost and not math.isnan(base) and match.confidence < self._verify_bar(base):
            # While lost the covariance is wide and the gate lets look-alike matches through: only a
            # match as strong as a verified place may pull the dead-reckoned track (or end the loss).
            return match, None
        return match, self.ekf.update(z, r)


@dataclass(frozen=True)
class _Hypothesis:
    """One place to verify (what `verify_hypotheses` reads of a global answer)."""

    pose: Pose2
    candidates: tuple = ()


def _metres(d: np.ndarray) -> str:
    return f"{float(np.hypot(d[0], d[1])):.1f} m"


def pose_error(estimate: Pose2, truth: Pose2) -> tuple[float, float]:
    """(translation error m, absolute yaw error rad) of an estimate against ground truth."""
    return estimate.distance(truth), abs(float(wrap_angle(estimate.yaw - truth.yaw)))
