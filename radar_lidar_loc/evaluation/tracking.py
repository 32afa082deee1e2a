"""The offline tracking pipeline: the `Localizer` and its baselines over one session on one map.

`TrackingPipeline(store, session, TrackingEvalConfig()).run()` walks the session's radar frames
(the dataset protocol of `datasets.Session`) and feeds every method's `Localizer` the same scan
and odometry: the main method (the first, by default `shared_embedding`) takes its first pose and
every relocalization from global localization; the baselines `odometry_only` (dead reckoning) and
`handcrafted` (the same search on the raw radar BEV against the occupancy map) start from the
main method's first pose, and `handcrafted` then relocalizes through the same global localizer.
The `TrackingResult` holds each method's trajectory with the ground truth at the same frames, its
figures (docs/contracts.md §3, `TrackingResult.to_json`) and writes them with the TUM files and
plots (`TrackingResult.write`).

Used by `rll eval tracking`, `rll demo` (its offline rows) and `evaluation.real_data` (`make bench`
group real_oxford). `score_recorded` scores a trajectory recorded from the live nodes (the demo)
with the same error figures.

Frames and units: poses are base_link in `map` as (x m, y m, yaw rad); stamps are integer ns (the
radar scan's stamp, its middle azimuth); errors are translation (m) and absolute yaw (deg) against
the ground truth at the scan's stamp. A frame is one radar scan with ground truth. Frames without
an estimate (before the first pose) count as lost; RMSEs are over the frames with an estimate.
A frame is *on the map* when its true position lies within `on_map_m` of the map drive's
keyframes (query drives may leave the mapped streets).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.evaluation.metrics import path_length, pose_errors, rmse, runtime_summary
from radar_lidar_loc.geometry import Pose2, interpolate_poses
from radar_lidar_loc.tracking.localizer import METHODS, LocalizerConfig, TrackResult

if TYPE_CHECKING:
    from radar_lidar_loc.datasets.session import RadarFrame

INITIAL = ("global", "ground_truth")


@dataclass
class TrackingEvalConfig:
    """What the pipeline runs (`rll eval tracking`'s options).

    methods: `Localizer` methods (`tracking.localizer.METHODS`); the first is the main one (its
      trajectory is the TUM file of `TrackingResult.write`).
    initial: "global" (the main method's first pose from global localization) or "ground_truth"
      (every method starts at the first ground-truth pose, standard deviations `initial_std_m` (m)
      and `initial_std_deg` (deg)).
    max_frames: stop after this many radar frames (0 = all).
    on_map_m: frames within this distance (m) of the map drive's keyframes count as on the map.
    global_weights: place-recognition weights for global localization ("" = the shipped ones).
    localizer: the `Localizer`'s configuration; `method` is set per method.
    """

    methods: tuple[str, ...] = ("shared_embedding", "odometry_only", "handcrafted")
    initial: str = "global"
    max_frames: int = 0
    on_map_m: float = 20.0
    initial_std_m: float = 0.5
    initial_std_deg: float = 1.0
    global_weights: str = ""
    localizer: LocalizerConfig = field(default_factory=LocalizerConfig)

    def __post_init__(self) -> None:
        self.methods = tuple(self.methods)
        if not self.methods:
            raise BadInputError(f"no method to run: use {', '.join(METHODS)}")
        for m in self.methods:
            if m not in METHODS:
                raise BadInputError(f"unknown method '{m}': use {', '.join(METHODS)}")
        if self.initial not in INITIAL:
            raise BadInputError(f"initial pose must be one of {', '.join(INITIAL)}, got '{self.initial}'")
        if self.initial_std_m <= 0 or self.initial_std_deg <= 0:
            raise BadInputError("initial_std_m and initial_std_deg must be > 0")


def error_figures(trans_m: np.ndarray, rot_deg: np.ndarray) -> dict:
    """Translation RMSE (m), rotation RMSE (deg) and largest translation error (m) of per-frame
    errors, rounded as every tracking JSON writes them (NaN when there is no frame)."""
    return {"rmse_translation_m": round(rmse(trans_m), 4), "rmse_rotation_deg": round(rmse(rot_deg), 4),
            "max_translation_error_m": round(float(trans_m.max()), 4) if trans_m.size else float("nan")}


@dataclass
class MethodResult:
    """One method's run over the session.

    stamps_ns (N,) int64, poses (N, 3) and truth (N, 3): the frames with an estimate, its pose and
    the ground truth there (base_link in map); runtime_ms (N,): wall time of `Localizer.process`;
    on_map (N,) bool; lost_frames: frames without an estimate or with status "lost";
    relocalizations: the Localizer's count; motion_priors: what predicted the scans -> frames.
    """

    name: str
    stamps_ns: np.ndarray
    poses: np.ndarray
    truth: np.ndarray
    runtime_ms: np.ndarray
    on_map: np.ndarray
    lost_frames: int
    relocalizations: int
    motion_priors: dict[str, int]

    def errors(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-frame translation (m) and rotation (deg) errors, each (N,)."""
        return pose_errors(self.poses, self.truth) if len(self.poses) else (np.zeros(0), np.zeros(0))

    def to_json(self) -> dict:
        """The method's entry of contract 3 (with the `motion_priors` and `on_map` additions)."""
        et, er = self.errors()
        return {
            **error_figures(et, er),
            "lost_frames": int(self.lost_frames), "relocalizations": int(self.relocalizations),
            "runtime_ms": runtime_summary(self.runtime_ms),
            "motion_priors": dict(sorted(self.motion_priors.items())),
            "on_map": {"frames": int(self.on_map.sum()), "rmse_translation_m": round(rmse(et[self.on_map]), 4),
                       "rmse_rotation_deg": round(rmse(er[self.on_map]), 4)},
        }


@dataclass
class TrackingResult:
    """The pipeline's output: every method's run and the ground truth of every frame.

    sequence: the drive's name (`<world>-seed<seed>-<role>` for simulated drives, else the
    session's directory name); truth_stamps_ns (F,), truth (F, 3): every frame with ground truth;
    frames_on_map: how many of them are on the map; methods: name -> run, the main method first.
    """

    sequence: str
    truth_stamps_ns: np.ndarray
    truth: np.ndarray
    frames_on_map: int
    methods: dict[str, MethodResult]

    @property
    def main(self) -> str:
        return next(iter(self.methods))

    def to_json(self) -> dict:
        """The JSON of `rll eval tracking` (docs/contracts.md §3, with `frames_on_map`)."""
        return {"sequence": self.sequence, "frames": len(self.truth),
                "distance_m": round(path_length(self.truth), 2), "frames_on_map": self.frames_on_map,
                "methods": {m: r.to_json() for m, r in self.methods.items()}}

    @staticmethod
    def output_paths(json_path: Path, tum_path: Path) -> list[Path]:
        """The files `write` checks for (JSON, main TUM, ground-truth TUM)."""
        return [json_path, tum_path, _with_stem_suffix(tum_path, "_ground_truth")]

    def write(self, json_path: Path, tum_path: Path) -> dict:
        """Write the outputs of `rll eval tracking`; returns the JSON written.

        `tum_path`: the main method's trajectory (TUM); beside it `<stem>_ground_truth<suffix>` and
        each baseline's `<stem>_<method><suffix>`; beside `json_path` `<stem>_errors.png` (error
        over time) and `<stem>_trajectory.png` (top view). The JSON is written last, so its
        presence means the rest is complete.
        """
        from radar_lidar_loc.atomic_files import write_json
        from radar_lidar_loc.evaluation.plots import plot_errors_over_time, plot_trajectories
        from radar_lidar_loc.evaluation.tum import write_tum

        doc = self.to_json()
        for m, r in self.methods.items():
            write_tum(tum_path if m == self.main else _with_stem_suffix(tum_path, f"_{m}"), r.stamps_ns, r.poses)
        write_tum(_with_stem_suffix(tum_path, "_ground_truth"), self.truth_stamps_ns, self.truth)
        t0 = self.truth_stamps_ns[0]
        series = {m: ((r.stamps_ns - t0) * 1e-9, *r.errors()) for m, r in self.methods.items()}
        stem = json_path.with_suffix("")
        plot_errors_over_time(f"{stem}_errors.png", series, f"{self.sequence}: error over time")
        plot_trajectories(f"{stem}_trajectory.png", self.truth, {m: r.poses for m, r in self.methods.items()},
                          self.sequence)
        write_json(json_path, doc)
        return doc

    def table(self) -> str:
        """One line per method: the whole-drive figures and those on the map (plain text)."""
        doc = self.to_json()
        lines = [f"{'method':<18} {'RMSE m':>8} {'RMSE deg':>9} {'max m':>8} {'lost':>6} {'reloc':>6} "
                 f"{'ms med':>7}   on the map ({doc['frames_on_map']} of {doc['frames']} frames): RMSE m / deg"]
        for m, r in doc["methods"].items():
            lines.append(f"{m:<18} {r['rmse_translation_m']:>8.3f} {r['rmse_rotation_deg']:>9.3f} "
                         f"{r['max_translation_error_m']:>8.2f} {r['lost_frames']:>6} {r['relocalizations']:>6} "
                         f"{r['runtime_ms']['median']:>7.1f}   {r['on_map']['rmse_translation_m']:.3f} / "
                         f"{r['on_map']['rmse_rotation_deg']:.3f}")
        return "\n".join(lines)


def _with_stem_suffix(path: Path, extra: str) -> Path:
    return path.with_name(f"{path.stem}{extra}{path.suffix}")


@dataclass
class _Record:
    """What one method produced so far (lists grow per frame with an estimate)."""

    stamps: list[int] = field(default_factory=list)
    poses: list[np.ndarray] = field(default_factory=list)
    truth: list[np.ndarray] = field(default_factory=list)
    ms: list[float] = field(default_factory=list)
    lost: int = 0
    priors: dict[str, int] = field(default_factory=dict)


class TrackingPipeline:
    """Every method's `Localizer` over one session on one map store (module docstring).

    store: the lidar map (`mapping.MapStore`); session: the query drive (`datasets.Session`, radar
    with ground truth; odometry when it has /odom); config: what to run. Sets torch's threads
    (`nn.weights.set_threads`), as the numbers and timings depend on them.
    """

    def __init__(self, store, session, config: TrackingEvalConfig | None = None) -> None:
        from radar_lidar_loc.nn.weights import set_threads
        from radar_lidar_loc.tracking.localizer import FROM_MAP, Localizer

        self.store, self.session = store, session
        self.config = cfg = config or TrackingEvalConfig()
        set_threads()
        e = session.info.base_to_radar
        # The main method localizes globally on the map (Localizer's default) when the first pose
        # comes from global localization; the baselines only once it has its first pose (see `run`).
        main = Localizer(store, dataclasses.replace(cfg.localizer, method=cfg.methods[0]),
                         FROM_MAP if cfg.initial == "global" else None, base_to_radar=e,
                         global_weights=cfg.global_weights)
        self.global_localizer = main.global_localizer
        self.localizers = {m: main if i == 0 else Localizer(store, dataclasses.replace(cfg.localizer, method=m),
                                                             None, base_to_radar=e)
                           for i, m in enumerate(cfg.methods)}

    def run(self, progress: bool = True,
            on_frame: Callable[[RadarFrame, dict[str, TrackResult | None]], None] | None = None) -> TrackingResult:
        """Process every radar frame (up to `max_frames`) with every method; progress bar on stderr.

        on_frame: called after each frame with ground truth, with every method's `TrackResult`
        (None before its first pose), e.g. to write a result bag of the main method.
        """
        from tqdm import tqdm

        cfg, session, locs = self.config, self.session, self.localizers
        main = cfg.methods[0]
        init_cov = np.diag([cfg.initial_std_m ** 2, cfg.initial_std_m ** 2, math.radians(cfg.initial_std_deg) ** 2])
        records = {m: _Record() for m in cfg.methods}
        gt_stamps, gt_poses = [], []
        n_frames = 0
        total = len(session) if cfg.max_frames <= 0 else min(len(session), cfg.max_frames)
        for frame in tqdm(session.radar_frames(), total=total, desc="tracking", unit="scan", disable=not progress):
            if cfg.max_frames > 0 and n_frames >= cfg.max_frames:
                break
            n_frames += 1
            if frame.gt is None:
                continue
            gt_stamps.append(frame.stamp_ns)
            gt_poses.append(frame.gt.as_array())
            if cfg.initial == "ground_truth" and not locs[main].initialized:
                for loc in locs.values():
                    loc.set_initial_pose(frame.gt, init_cov)
            results: dict[str, TrackResult | None] = {}
            for m, loc in locs.items():
                was = loc.initialized
                res = results[m] = loc.process(frame)
                loc.prepare_next()  # as the tracker node does after publishing (not in runtime_ms)
                rec = records[m]
                if res is None:
                    rec.lost += 1
                    continue
                if m == main and not was and self.global_localizer is not None:
                    # The baselines start here, from the main method's first pose; from then on
                    # they relocalize through the same global localizer (odometry alone cannot).
                    for other in cfg.methods[1:]:
                        locs[other].global_localizer = self.global_localizer if other != "odometry_only" else None
                        locs[other].set_initial_pose(res.pose, res.covariance)
                rec.stamps.append(frame.stamp_ns)
                rec.poses.append(res.pose.as_array())
                rec.truth.append(frame.gt.as_array())
                rec.ms.append(res.runtime_ms)
                rec.lost += int(res.status == "lost")
                if res.motion_prior:
                    rec.priors[res.motion_prior] = rec.priors.get(res.motion_prior, 0) + 1
            if on_frame is not None:
                on_frame(frame, results)
        if not gt_poses:
            raise BadInputError(f"{session.path} has no radar frames with ground truth: cannot evaluate")
        truth = np.asarray(gt_poses)
        on_map = self._on_map_stamps(np.asarray(gt_stamps, dtype=np.int64), truth)
        methods = {}
        for m, rec in records.items():
            stamps = np.asarray(rec.stamps, dtype=np.int64)
            methods[m] = MethodResult(
                name=m, stamps_ns=stamps, poses=np.asarray(rec.poses).reshape(-1, 3),
                truth=np.asarray(rec.truth).reshape(-1, 3), runtime_ms=np.asarray(rec.ms, dtype=np.float64),
                on_map=np.array([int(t) in on_map for t in stamps], dtype=bool), lost_frames=rec.lost,
                relocalizations=int(locs[m].relocalizations), motion_priors=dict(rec.priors))
        return TrackingResult(sequence=self._sequence_name(), truth_stamps_ns=np.asarray(gt_stamps, dtype=np.int64),
                              truth=truth, frames_on_map=len(on_map), methods=methods)

    def _on_map_stamps(self, stamps: np.ndarray, truth: np.ndarray) -> set[int]:
        """Stamps of the frames whose true position lies within `on_map_m` of a map keyframe."""
        from scipy.spatial import cKDTree

        tree = cKDTree(self.store.keyframe_data().poses[:, :2])
        dist = tree.query(truth[:, :2])[0]
        return {int(t) for t, d in zip(stamps, dist, strict=True) if d <= self.config.on_map_m}

    def _sequence_name(self) -> str:
        prov = getattr(self.session.info, "provenance", None) or {}
        name = Path(self.session.path).resolve().name
        if "world" in prov and "seed" in prov:  # simulated: say which world and drive
            name = f"{prov['world']}-seed{prov['seed']}-{prov.get('role', name)}"
        return name


# ------------------------------------------------------------------- trajectories from elsewhere
def dead_reckoning(odom_stamps: np.ndarray, odom_poses: np.ndarray, start: Pose2, start_ns: int,
                   stamps: np.ndarray) -> np.ndarray:
    """Odometry-only trajectory (M, 3): the odometry's motion since `start_ns` applied to `start`.

    map <- base(t) = start @ (odom <- base(t0))^-1 @ (odom <- base(t)); odometry poses are
    base_link in `odom` at `odom_stamps` (ns), interpolated at `stamps` (ns).
    """
    o0 = Pose2.from_array(interpolate_poses(odom_stamps, odom_poses, np.array([start_ns]))[0])
    odo = interpolate_poses(odom_stamps, odom_poses, np.asarray(stamps))
    anchor = start @ o0.inverse()
    return np.array([(anchor @ Pose2.from_array(p)).as_array() for p in odo]).reshape(-1, 3)


@dataclass
class RecordedScore:
    """A trajectory recorded elsewhere (the live nodes' /radar_pose) scored against the session.

    stamps_ns (M,): the recorded poses' stamps; estimate, truth (ground truth interpolated there)
    and odometry_only (dead reckoning from the first recorded pose), each (M, 3) base_link in map;
    frames_in_session: the session's radar scans (those without a recorded pose count as lost).
    """

    stamps_ns: np.ndarray
    estimate: np.ndarray
    truth: np.ndarray
    odometry_only: np.ndarray
    frames_in_session: int

    @staticmethod
    def _figures(stamps_ns: np.ndarray, poses: np.ndarray, truth: np.ndarray) -> dict:
        trans, rot = pose_errors(poses, truth)
        return {"frames": int(len(stamps_ns)), "distance_m": round(path_length(truth), 2), **error_figures(trans, rot),
                "median_translation_error_m": round(float(np.median(trans)) if trans.size else float("nan"), 4)}

    def to_json(self) -> dict:
        """{"frames_in_session", "shared_embedding": figures + lost_frames, "odometry_only": figures}."""
        live = self._figures(self.stamps_ns, self.estimate, self.truth)
        live["lost_frames"] = int(self.frames_in_session - len(self.stamps_ns))
        return {"frames_in_session": self.frames_in_session, "shared_embedding": live,
                "odometry_only": self._figures(self.stamps_ns, self.odometry_only, self.truth)}

    def errors(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Per-pose translation (m) and rotation (deg) errors of the estimate and of odometry only."""
        return {"estimate": pose_errors(self.estimate, self.truth),
                "odometry_only": pose_errors(self.odometry_only, self.truth)}


def score_recorded(stamps_ns: np.ndarray, poses: np.ndarray, session) -> RecordedScore:
    """Score poses (M, 3) (base_link in map) recorded at `stamps_ns` (M,) against `session`'s ground
    truth, beside dead reckoning on its odometry from the first recorded pose."""
    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    gt_t, gt_p = session.ground_truth()
    od_t, od_p, _ = session.odometry()
    odo = dead_reckoning(od_t, od_p, Pose2.from_array(poses[0]), int(stamps_ns[0]), stamps_ns)
    return RecordedScore(stamps_ns=stamps_ns, estimate=np.asarray(poses, dtype=np.float64).reshape(-1, 3),
                         truth=interpolate_poses(gt_t, gt_p, stamps_ns), odometry_only=odo,
                         frames_in_session=len(session.radar_stamps()))
