"""`Localizer`: the online pipeline (init -> track -> detect loss -> relocalize) shared by
`rll eval tracking` and the `tracker` node; the per-scan sequence only. Its parts live beside it:
`scan_matching` (a scan matched on the map at a base pose), `verification` (global answers
checked against the map), `track_health` (loss detection, baseline, probation), `relocalization`
(the gate and confirmations while lost), `radar_odometry` (the motion prior without wheel
odometry), `map_window` (map windows as the matcher sees them), `filter` (the EKF).

Frames: the state is the pose of `base_link` in `map`; the radar sits at `base_to_radar` on the
vehicle (`tracking.scan_matching` carries poses and covariances between the two).

Construction: `Localizer(map_store)` on a `mapping.MapStore` finds its first pose (and every
relocalization) by place recognition on the map's keyframes (`FROM_MAP`, the default); pass another
`global_localizer` (the tracker node's topic source), or None for poses from `set_initial_pose` only.

Per scan (`process(frame)`, a session's radar frame: stamp, scan, odometry):
1. Not initialised: ask the global localizer (if any) for a pose; a verified one starts the
   filter, otherwise the result is None ("waiting for initial pose").
2. Predict with the odometry increment (`odom` = base_link pose in the odom frame, any origin) or,
   for a scan without odometry, with the radar's own motion since the previous scan, or, when that
   pair does not match, with the constant-velocity model. `TrackResult.motion_prior` says which.
3. Match (motion-compensated BEV) at the prediction, and, while tracking with an uncertainty past
   the matcher's search (`widen_max_steps`), at a grid of predictions around it; fetch and embed a
   map window when the prediction leaves the current one. A scan whose surroundings the map
   source does not hold is dead-reckoned (`map_missing`), never matched against unknown space.
4. Gate and update unless the match failed (`track_health`); while lost only a match at the
   verification bar may update.
5. Loss of track (`track_health`); while lost, every `relocalization.every` scans, a global answer
   verified (`verification`) and admitted by the gate (`relocalization`) re-initialises the filter
   at the matched pose, followed by probation.
The published covariance is the filter's plus `failure_doubt_*` per failed match in a row.

Over 400 lines with its configuration's documentation: the per-scan sequence itself is `process` and
its helpers; each part it calls lives in its own module (above).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from radar_lidar_loc.errors import BadInputError, BadMapError
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.radar import CTS350X_DOPPLER_BETA_S, PolarScan
from radar_lidar_loc.tracking.filter import FilterConfig, PoseEKF, UpdateOutcome
from radar_lidar_loc.tracking.map_window import MapView, MapWindowConfig
from radar_lidar_loc.tracking.matcher import EmbeddedScan, MatcherConfig, MatchResult
from radar_lidar_loc.tracking.radar_odometry import RadarIncrement, RadarOdometry, RadarOdometryConfig
from radar_lidar_loc.tracking.relocalization import RelocalizationConfig, RelocalizationGate
from radar_lidar_loc.tracking.scan_matching import ScanMatcher, make_embedder
from radar_lidar_loc.tracking.track_health import HealthConfig, TrackHealth
from radar_lidar_loc.tracking.verification import HypothesisVerifier, Verdict, VerificationConfig

METHODS = ("shared_embedding", "handcrafted", "odometry_only")

STATUS_WAITING_POSE = "waiting_for_initial_pose"
STATUS_TRACKING = "tracking"
STATUS_LOST = "lost"
# TrackResult.motion_prior: what predicted the scan.
PRIOR_WHEEL = "wheel_odometry"
PRIOR_RADAR = "radar_odometry"
PRIOR_CONSTANT_VELOCITY = "constant_velocity"
# The variances /radar_odom states for TrackResult.velocity (vx, vy in (m/s)^2, wz in (rad/s)^2):
# fixed, the velocity's uncertainty is not estimated (0.5 m/s, 0.1 rad/s standard deviations).
VELOCITY_VARIANCES = (0.25, 0.25, 0.01)
# Variance (m^2) given to a match's uninformative direction: (1 km)^2, i.e. no information there.
UNINFORMATIVE_VAR_M2 = 1.0e6


@dataclass
class LocalizerConfig:
    """Configuration of the whole online pipeline (YAML: config/tracker.yaml `localizer.*`); each
    part's settings sit in its own section.

    method: "shared_embedding" (learned matcher), "handcrafted" (raw radar vs occupancy) or
      "odometry_only" (dead reckoning from the initial pose, no matching).
    weights: tracking-net weights file; "" = the shipped `nn/weights/tracking.pt`.
    motion_compensation: de-skew each scan with the current velocity before matching.
    doppler_beta_s: the radar's Doppler range shift (s: m per m/s of radial speed; Navtech CTS350-X
      `radar.CTS350X_DOPPLER_BETA_S`), undone with the de-skew's velocity for the handcrafted matcher and for tracking
      weights trained with the correction (their record's `doppler_beta_s` > 0).
    min_confidence: matches below this (1 - normalised entropy) are not used.
    initial_std_m, initial_std_deg: covariance given to a pose from /initialpose without one.
    failure_doubt_m, failure_doubt_deg: per failed match in a row, the published covariance gets
      this standard deviation's square added on x, y (m) and yaw (deg) on top of the filter's.
    uninformative_std_m: a match whose position standard deviation along some direction exceeds
      this (m; a posterior flat over the +-6 m search has 3.5 m) says nothing along it (a straight
      street with nothing across it: its posterior is flat along the street, and its mean there is
      merely where the search sat); the filter takes only the match's other directions (that
      direction's variance is set to `UNINFORMATIVE_VAR_M2`), and a peak at the search edge along
      it is no failed match. 0 = take every match as it is.
    widen_max_steps: while 3 sigma of the filter's position (yaw) exceeds the matcher's search, the
      scan is also matched from predictions 1.6 search ranges apart, up to this many per side and
      axis (1: a 3 x 3 grid, and +-1.6 x the yaw search); 0 = never.
    matcher, filter, radar_odometry, map_window, verification, health, relocalization: the parts'
      own settings (their modules' docstrings).
    """

    method: str = "shared_embedding"
    weights: str = ""
    motion_compensation: bool = True
    doppler_beta_s: float = CTS350X_DOPPLER_BETA_S
    min_confidence: float = 0.1
    initial_std_m: float = 1.0
    initial_std_deg: float = 2.0
    # A failed match is evidence against the prediction: the published covariance (not the
    # filter's) grows, so a pose the matcher no longer confirms is never published as confident.
    failure_doubt_m: float = 1.5
    failure_doubt_deg: float = 2.0
    # A flat posterior's mean is only where the search sat: fused as a position it claims a place
    # nothing measured (docs/tracking.md, "Flat directions carry nothing").
    uninformative_std_m: float = 2.5
    widen_max_steps: int = 1
    matcher: MatcherConfig = field(default_factory=MatcherConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    radar_odometry: RadarOdometryConfig = field(default_factory=RadarOdometryConfig)
    map_window: MapWindowConfig = field(default_factory=MapWindowConfig)
    verification: VerificationConfig = field(default_factory=VerificationConfig)
    health: HealthConfig = field(default_factory=HealthConfig)
    relocalization: RelocalizationConfig = field(default_factory=RelocalizationConfig)

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise BadInputError(f"parameter 'method' must be one of {', '.join(METHODS)}, got '{self.method}'")
        if not 0.0 <= self.min_confidence < 1.0:
            raise BadInputError(f"parameter 'min_confidence' must be in [0, 1), got {self.min_confidence}")
        if not 0.0 <= self.doppler_beta_s < 1.0:
            raise BadInputError(f"parameter 'doppler_beta_s' must be in [0, 1) s, got {self.doppler_beta_s}")
        if self.initial_std_m <= 0 or self.initial_std_deg <= 0:
            raise BadInputError("parameters 'initial_std_m' and 'initial_std_deg' must be > 0")
        if self.uninformative_std_m < 0:
            raise BadInputError(f"parameter 'uninformative_std_m' must be >= 0, got {self.uninformative_std_m}")
        if self.widen_max_steps < 0:
            raise BadInputError(f"parameter 'widen_max_steps' must be >= 0, got {self.widen_max_steps}")
        if self.failure_doubt_m < 0 or self.failure_doubt_deg < 0:
            raise BadInputError("parameters 'failure_doubt_m' and 'failure_doubt_deg' must be >= 0")


class ScanFrame(Protocol):
    """What `Localizer.process` takes: one radar scan with its stamp and odometry, as a session's
    radar frames (`datasets.RadarFrame`, `for frame in Session(path)`) are.

    stamp_ns: the scan's stamp (int ns, its middle azimuth's time); scan: the polar scan (radar
    frame); odom: base_link's pose in the odometry frame (any origin) at that stamp, or None
    (no wheel odometry: the scan is predicted by radar odometry).
    """

    @property
    def stamp_ns(self) -> int: ...

    @property
    def scan(self) -> PolarScan: ...

    @property
    def odom(self) -> Pose2 | None: ...


class _FromMap:
    """The type of `FROM_MAP`."""

    def __repr__(self) -> str:
        return "FROM_MAP"


# Localizer's default global localizer: place recognition on the map store's keyframes.
FROM_MAP: Any = _FromMap()


@dataclass
class TrackResult:
    """What the localizer made of one scan.

    stamp_ns: the scan's stamp (ns); pose: base_link in map (`pose.x`, `pose.y` m, `pose.yaw` rad);
    covariance (3, 3) over (x m, y m, yaw rad): the filter's, widened while matches fail
    (`LocalizerConfig.failure_doubt_m`); status: "tracking" or "lost" (`STATUS_TRACKING`,
    `STATUS_LOST`); velocity: (vx m/s, vy m/s, wz rad/s) of base_link in its own frame; match/update: the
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


def make_verifier(map_store, cfg: LocalizerConfig | None = None, base_to_radar: Pose2 = Pose2(),
                  embedder=None) -> HypothesisVerifier:
    """A `HypothesisVerifier` on `map_store` from the same configuration as the tracker's (the
    global localizer verifies exactly as the tracker does); `embedder`: None = from `cfg`."""
    cfg = cfg or LocalizerConfig()
    if cfg.method == "odometry_only":
        raise BadInputError("hypothesis verification needs a matcher: method 'odometry_only' has none")
    return HypothesisVerifier(_scan_matcher(cfg, MapView(map_store, cfg.map_window), base_to_radar, embedder),
                              cfg.verification)


def _scan_matcher(cfg: LocalizerConfig, map_view: MapView, base_to_radar: Pose2, embedder) -> ScanMatcher:
    return ScanMatcher(embedder if embedder is not None else make_embedder(cfg), cfg.matcher, map_view,
                       base_to_radar, cfg.motion_compensation, cfg.doppler_beta_s)


class Localizer:
    """The online localizer (docs/internal-api.md; public API: docs/contracts.md §5).

    map_store: anything with `.window(x, y, yaw, size_px, resolution_m) -> (W, W) float32`
      (a `MapStore`, or the tracker node's window on `/map/local`); may be None until a map arrives
      (`set_map_source`).
    config: the pipeline's settings (None = the defaults, those of config/tracker.yaml `localizer.*`).
    global_localizer: where first poses and relocalizations come from: `FROM_MAP` (the default) =
      a `place_recognition.GlobalLocalizer` on `map_store`'s keyframes (with `global_weights`,
      None = the shipped ones) when the map source has keyframes (a `MapStore`), else none; or
      anything with `.localize(scan, base_to_radar) -> GlobalPose | None` (None: no new answer);
      or None: no global localization (poses from `set_initial_pose`).
    base_to_radar: the radar's mounting pose on base_link (m, rad; a session's
      `info.base_to_radar`).
    embedder: the matcher's network (None = from `config`); shared by callers that build several.
    Raises `BadMapError` when the default global localizer cannot be built (a map without keyframes).
    """

    def __init__(self, map_store, config: LocalizerConfig | None = None, global_localizer: Any = FROM_MAP,
                 base_to_radar: Pose2 = Pose2(), embedder=None, global_weights: str | Path | None = None) -> None:
        self.cfg = config or LocalizerConfig()
        if global_localizer is FROM_MAP:
            global_localizer = _place_recognition(map_store, global_weights)
        self.global_localizer = global_localizer
        self.base_to_radar = base_to_radar
        self.map_view = MapView(map_store, self.cfg.map_window)
        self.ekf = PoseEKF(self.cfg.filter)
        self.health = TrackHealth(self.cfg.health)
        self.gate = RelocalizationGate(self.cfg.relocalization)
        self.scan_matcher: ScanMatcher | None = None
        self.verifier: HypothesisVerifier | None = None
        self.radar_odometry: RadarOdometry | None = None
        if self.cfg.method != "odometry_only":
            self.scan_matcher = _scan_matcher(self.cfg, self.map_view, base_to_radar, embedder)
            self.verifier = HypothesisVerifier(self.scan_matcher, self.cfg.verification)  # on the same matcher
            if self.cfg.radar_odometry.enabled:
                # Its own matcher (its window is the previous scan), the same network.
                sm = self.scan_matcher
                self.radar_odometry = RadarOdometry(sm.embedder, self.cfg.matcher, base_to_radar,
                                                    self.cfg.radar_odometry, self.cfg.motion_compensation,
                                                    sm.doppler_beta_s)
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
        self._since_reloc_try = 0
        self._scan_embedding: EmbeddedScan | None = None  # this scan's, when radar odometry made it
        self._last_dt_s = 0.0  # the last scan interval (s): how far ahead `prepare_next` looks
        self.health.reset()
        self.gate.clear()
        self.last_verdict: Verdict | None = None
        self._gate_note = ""  # the relocalization gate's note on the last verdict
        if self.scan_matcher is not None:
            self.scan_matcher.clear()
        if self.radar_odometry is not None:
            self.radar_odometry.reset()

    def warm_up(self) -> None:
        """Run the matcher's network at each image size it will see (`ScanMatcher.warm_up`), and
        embed the map's windows for verification (`HypothesisVerifier.prepare`)."""
        if self.scan_matcher is not None:
            self.scan_matcher.warm_up()
        if self.verifier is not None:
            self.verifier.prepare(embed=True)

    @property
    def map_store(self):
        """The current map source (None until one arrives)."""
        return self.map_view.source

    def set_map_source(self, map_store) -> None:
        """Replace the map (e.g. a new /map/local window); the embedded window is refreshed."""
        self.map_view.source = map_store
        if self.scan_matcher is not None:
            self.scan_matcher.clear()

    @property
    def initialized(self) -> bool:
        return self.ekf.initialized

    @property
    def lost(self) -> bool:
        return self.health.lost

    @property
    def awaiting_confirmation(self) -> bool:
        """While lost: a verified place outside the track's gate waits for an agreeing answer."""
        return self.gate.pending is not None

    @property
    def last_verification(self) -> str:
        """The last verdict in one line, with the relocalization gate's note (logs, /diagnostics)."""
        return (self.last_verdict.text + self._gate_note) if self.last_verdict is not None else ""

    @property
    def confidence_baseline(self) -> float:
        """Median confidence of the recent good matches (nan before there are a few)."""
        return self.health.baseline

    def set_initial_pose(self, pose: Pose2, cov3: np.ndarray | None = None) -> None:
        """Start tracking at `pose` (base_link in map) with `cov3` (3x3; None = the configured one).

        Raises BadInputError for a non-finite pose or a covariance that is not positive definite.
        """
        if cov3 is None:
            cov3 = np.diag([self.cfg.initial_std_m ** 2, self.cfg.initial_std_m ** 2,
                            math.radians(self.cfg.initial_std_deg) ** 2])
        self.ekf.initialize(pose, cov3)
        self.gate.clear()
        self.health.restart()
        self._velocity = np.zeros(3)
        self._last_odom = None

    # ------------------------------------------------------------------ per scan
    def process(self, frame: ScanFrame) -> TrackResult | None:
        """Track one radar frame (`ScanFrame`: `stamp_ns`, `scan`, `odom`; a session's frames are).

        Returns the scan's pose of base_link in map with its covariance and status, or None while
        there is no initial pose (and global localization could not give one). A stamp earlier
        than the previous one resets the localizer (a looping bag). A frame without those fields,
        or with a non-integer stamp, a scan that is not a `PolarScan` or an odometry pose that is
        not (x, y, yaw), raises `BadInputError`.
        """
        t0 = time.perf_counter()
        stamp_ns, scan, odom = _frame_fields(frame)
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
        # The radar odometry embedded this scan de-skewed with (nearly) the motion the filter just
        # predicted with: the map match reuses that embedding instead of running the network again.
        last = self.radar_odometry.last_scan if self.radar_odometry is not None else None
        self._scan_embedding = last[1] if prior == PRIOR_RADAR and last is not None and last[0] == stamp_ns else None
        self._last_odom = odom
        dt = (stamp_ns - self._last_stamp_ns) * 1e-9 if self._last_stamp_ns is not None else 0.0
        self._last_stamp_ns = stamp_ns
        self._last_dt_s = dt

        health = self.health
        match = update = None
        map_missing = self.scan_matcher is not None and not relocalized and not self.covers(self.ekf.pose)
        if self.scan_matcher is not None and not map_missing and not relocalized:
            match, update = self._match_and_update(scan)
            health.record(update is not None and update.accepted, match.confidence if match is not None else None,
                          update.mahalanobis_sq if update is not None else None)
        if self.scan_matcher is not None and not health.lost and not relocalized:
            reason = health.check(math.sqrt(max(self.ekf.covariance[0, 0], self.ekf.covariance[1, 1])))
            if reason:
                health.declare_lost(reason)
                self._since_reloc_try = self.cfg.relocalization.every  # try global localization at once
        if health.lost:
            self.lost_scans += 1
            self._since_reloc_try += 1
            if self._since_reloc_try >= self.cfg.relocalization.every:
                self._since_reloc_try = 0
                if self._try_global(scan):
                    relocalized = True
        if relocalized and increment is not None:
            self._velocity = np.array(increment.velocity)  # the motion is known: not from standstill
        elif odom is None and increment is None and not relocalized and prev_pose is not None and dt > 0:
            # Constant-velocity model: velocity from the filtered track, lightly smoothed.
            step = prev_pose.inverse() @ self.ekf.pose
            self._velocity = 0.5 * self._velocity + 0.5 * np.array([step.x, step.y, step.yaw]) / dt
        vx, vy, wz = (float(v) for v in self._velocity)
        return TrackResult(stamp_ns, self.ekf.pose, self.published_covariance(),
                           STATUS_LOST if health.lost else STATUS_TRACKING,
                           (vx, vy, wz), match, update, relocalized, health.failures,
                           self.lost_scans, self.relocalizations, (time.perf_counter() - t0) * 1000.0,
                           health.loss_reason, health.baseline, map_missing, "" if relocalized else prior)

    def prepare_next(self) -> bool:
        """Between scans (after a result is published, an initial pose is set or a new map source
        arrives): fetch and embed now the map window that the next scan's match needs, when the
        current window (if any) will not reach the pose the track reaches in one more scan interval
        at its velocity (the current pose before a second scan), so that `process` does not on the
        next scan (a new window is ~45 ms of the p95 scan; docs/performance.md). True when it
        prepared one. Optional: without it `process` fetches the window when the prediction needs
        it; the tracker node and `rll eval tracking` call it after every scan, the node also on
        `/initialpose` and on every `/map/local`."""
        sm = self.scan_matcher
        if sm is None or not self.ekf.initialized or self.health.lost or self.map_store is None:
            return False
        v, dt = self._velocity, self._last_dt_s

        def ahead(k: float) -> Pose2:
            return self.ekf.pose @ Pose2(float(v[0]) * k * dt, float(v[1]) * k * dt, float(v[2]) * k * dt)

        # Judged half an interval further on: the next prediction (odometry, not this velocity)
        # may land a little beyond the one-interval guess; the window is centred on that guess.
        if not sm.matcher.needs_map(ahead(1.5) @ self.base_to_radar) or not self.covers(ahead(1.0)):
            return False
        radar = ahead(1.0) @ self.base_to_radar
        sm.matcher.set_map(sm.window(radar, sm.cfg.anchor_px), radar)
        return True

    def published_covariance(self) -> np.ndarray:
        """The filter's covariance widened by `failure_doubt_*` per failed match in a row (3x3)."""
        k = self.health.failures
        return self.ekf.covariance + np.diag([k * self.cfg.failure_doubt_m ** 2, k * self.cfg.failure_doubt_m ** 2,
                                              k * math.radians(self.cfg.failure_doubt_deg) ** 2])

    def map_radius_m(self) -> float:
        """Radius (m) around the radar that a match reads from the map: the scored disc plus the search."""
        c = self.cfg.matcher
        return (c.disc_radius_px + c.search_px) * c.resolution_m

    def covers(self, base: Pose2) -> bool:
        """Whether the map source holds the map a match at base pose `base` needs (a map store always
        does; a window received from the map server only around its centre)."""
        return self.map_view.covers(base @ self.base_to_radar, self.map_radius_m())

    def relocalize(self, scan: PolarScan) -> bool:
        """Ask the global localizer now (the `~/relocalize` service); True if it gave a pose."""
        return self._try_global(scan)

    def verify(self, scan: PolarScan, gp, velocity: tuple[float, float, float] | None = None) -> Verdict:
        """Check a global answer with this localizer's verifier, at its confidence baseline;
        `velocity` None = the track's (zero before it tracks). Kept as `last_verdict`."""
        if self.verifier is None or self.map_store is None:
            raise BadInputError("hypothesis verification needs the tracking matcher and a map")
        self._gate_note = ""
        self.last_verdict = self.verifier.verify(scan, gp, self._velocity if velocity is None else velocity,
                                                 self.health.baseline)
        return self.last_verdict

    # ------------------------------------------------------------------ internals
    def _try_global(self, scan: PolarScan) -> bool:
        if self.global_localizer is None:
            return False
        gp = self.global_localizer.localize(scan, self.base_to_radar)
        if gp is None:  # the source has no new answer (e.g. a topic's answer was used already)
            gp = self._pending_answer()
            if gp is None:
                return False
        if self.verifier is None or self.map_store is None:  # nothing to verify with: trust a confident answer
            if not gp.confident:
                return False
            pose, cov = gp.pose, np.asarray(gp.covariance, dtype=np.float64)
        else:
            verdict = self.verify(scan, gp)
            if not verdict.accepted:
                self.gate.clear()
                return False
            assert verdict.pose is not None and verdict.covariance is not None  # set when accepted
            pose, cov = verdict.pose, verdict.covariance
        if self.ekf.initialized:
            decision = self.gate.admit(pose, self.ekf.pose, self.published_covariance())
            self._gate_note = decision.note
            if not decision.take:
                return False
        was_initialized = self.ekf.initialized
        velocity = self._velocity.copy()
        base = self.health.baseline
        self.set_initial_pose(pose, cov)
        self._velocity = velocity  # the vehicle's motion is still known from odometry
        if was_initialized:
            self.relocalizations += 1
            if not math.isnan(base):
                self.health.start_probation(self.cfg.verification.bar(base))
        return True

    def _pending_answer(self) -> _Hypothesis | None:
        """The place waiting for a confirmation, carried by the filter's motion to this scan, as
        this scan's hypothesis (`RelocalizationGate.pending_hypothesis`); if it fails, it is dropped."""
        if self.verifier is None or self.map_store is None:
            return None
        carried = self.gate.pending_hypothesis(self.ekf.pose)
        return _Hypothesis(carried) if carried is not None and self.covers(carried) else None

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

    def _search_poses(self) -> list[Pose2]:
        """Base poses to match from: the prediction, and (not while lost) when its uncertainty (3
        sigma of the filter, which grows with the motion since the last match) reaches past the
        matcher's search, a grid of predictions around it whose searches overlap (at most
        `widen_max_steps` per side and axis), and a turn either way when the yaw's does."""
        pred = self.ekf.pose
        poses = [pred]
        if self.cfg.widen_max_steps < 1 or self.health.lost:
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

    def _usable(self, match: MatchResult) -> bool:
        """Off the search edge, at `min_confidence` and not weak: a match the filter may take."""
        return not self._at_edge(match) and match.confidence >= self.cfg.min_confidence and not self.health.is_weak(
            match.confidence)

    def _at_edge(self, match: MatchResult) -> bool:
        """At the search edge in yaw or along a position direction the match informs: a flat
        direction's peak may sit anywhere along it (a car stopped on a straight street), and that
        direction is not taken anyway (`informative_part`)."""
        if not match.at_edge:
            return False
        c = self.cfg.matcher
        if abs(math.degrees(float(match.offset[2]))) > 0.9 * c.search_deg or self.cfg.uninformative_std_m <= 0:
            return True
        w, v = np.linalg.eigh(np.asarray(match.covariance, dtype=np.float64)[:2, :2])  # predicted radar frame
        along = v.T @ np.asarray(match.offset[:2], dtype=np.float64)
        informative = w <= self.cfg.uninformative_std_m ** 2
        return bool(np.any(np.abs(along[informative]) > 0.9 * c.search_m))

    def _match_and_update(self, scan: PolarScan) -> tuple[MatchResult | None, UpdateOutcome | None]:
        sm = self.scan_matcher
        assert sm is not None  # called only with a scan matcher
        poses = self._search_poses()
        self.searched_poses = len(poses)
        bev = self._scan_embedding  # embedded once for every search
        if bev is None:
            bev = sm.embed(sm.bev(scan, sm.cfg.radar_px, self._velocity))
        best = sm.match_at(bev, poses[0], refine=False)
        if not self._usable(best[0]):
            # The prediction's own search failed: a neighbouring one may hold the place. Only then,
            # as the widened cells also see look-alikes 10 m along a straight street that can match
            # better than the right place does.
            for base in poses[1:]:
                if not self.covers(base):
                    continue
                cand = sm.match_at(bev, base, refine=False)
                best_edge, cand_edge = self._at_edge(best[0]), self._at_edge(cand[0])
                if (best_edge and not cand_edge) or (cand_edge == best_edge and cand[0].confidence > best[0].confidence):
                    best = cand
        match, z, r = best
        if not self._usable(match):
            return match, None  # at the edge, too flat, or weak (a flatter posterior than this place gives)
        baseline = self.health.baseline
        if self.health.lost and not math.isnan(baseline) and match.confidence < self.cfg.verification.bar(baseline):
            # While lost the covariance is wide and the gate lets look-alike matches through: only a
            # match as strong as a verified place may pull the dead-reckoned track (or end the loss).
            return match, None
        return match, self.ekf.update(z, informative_part(r, self.cfg.uninformative_std_m))


def _place_recognition(map_store, weights: str | Path | None):
    """The default global localizer: place recognition on the map source's keyframes, or None
    when it has none to offer (no map yet, or a map window that holds no keyframes)."""
    if map_store is None or not callable(getattr(map_store, "keyframes", None)):
        return None
    # Imported here: place recognition loads its network; a Localizer given its poses never needs it.
    from radar_lidar_loc.place_recognition.localizer import GlobalLocalizer

    try:
        return GlobalLocalizer(map_store, weights=weights or None)
    except BadMapError as exc:
        raise BadMapError(f"{exc} (or pass global_localizer=None and give poses with set_initial_pose)") from exc


def _frame_fields(frame: ScanFrame) -> tuple[int, PolarScan, Pose2 | None]:
    """(stamp ns, scan, odometry pose) of a frame, checked."""
    try:
        stamp_ns, scan, odom = frame.stamp_ns, frame.scan, frame.odom
    except AttributeError as exc:
        raise BadInputError(f"Localizer.process takes a radar frame with stamp_ns, scan and odom (a Session's "
                            f"frames), got {type(frame).__name__}") from exc
    if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, (int, np.integer)):
        raise BadInputError(f"frame.stamp_ns must be an integer (ns), got {stamp_ns!r}")
    if not isinstance(scan, PolarScan):
        raise BadInputError(f"frame.scan must be a radar_lidar_loc.radar.PolarScan, got {type(scan).__name__}")
    if odom is not None and not isinstance(odom, Pose2):
        try:
            odom = Pose2.from_array(odom)
        except (TypeError, ValueError, IndexError) as exc:
            raise BadInputError(f"frame.odom must be a Pose2 (x m, y m, yaw rad) or None, got {odom!r}") from exc
    return int(stamp_ns), scan, odom


def informative_part(r: np.ndarray, max_std_m: float) -> np.ndarray:
    """A match covariance (3x3, x m, y m, yaw rad) with each position direction (eigenvector of its
    xy block) whose standard deviation exceeds `max_std_m` made uninformative (`UNINFORMATIVE_VAR_M2`);
    `max_std_m` 0 = unchanged."""
    r = 0.5 * (np.asarray(r, dtype=np.float64) + np.asarray(r, dtype=np.float64).T)
    if max_std_m <= 0:
        return r
    w, v = np.linalg.eigh(r[:2, :2])
    flat = w > max_std_m ** 2
    if not flat.any():
        return r
    # Decouple the flat direction from the rest (its correlations carry no information either).
    t = np.eye(3)
    t[:2, :2] = v
    rot = t.T @ r @ t  # in the eigenbasis
    for i in np.flatnonzero(flat):
        rot[i, :] = 0.0
        rot[:, i] = 0.0
        rot[i, i] = UNINFORMATIVE_VAR_M2
    out = t @ rot @ t.T
    return 0.5 * (out + out.T)


@dataclass(frozen=True)
class _Hypothesis:
    """One place to verify (what the verifier reads of a global answer)."""

    pose: Pose2
    candidates: tuple = ()
