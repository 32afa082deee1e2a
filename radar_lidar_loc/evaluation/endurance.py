"""Endurance benchmark: many kilometres of simulated driving streamed into the `Localizer`.

Per world (`urban`, `riverside`, `campus`, evaluation seed >= 1000):

1. Map: one mapping drive (day 0) along a closed tour that covers the town's streets
   (`sim.drives.covering_route`), its simulated lidar sweeps fed in memory to
   `mapping.build.build_map_from_frames` (what `rll build-map` does with a session's sweeps and
   ground truth). The map store is kept in `cache_dir` and reused by later runs. No radar goes into
   it: the map's keyframes are lidar submaps (radar-to-lidar place recognition and tracking use
   nothing else), so its R2R keyframe images stay empty.
2. Query drives on other days (day 1, 2, ...): each goes round the map's tour from another
   intersection, either way round, as many laps as its length needs (`sim.drives.loop_route`),
   with the detours into unmapped streets `rll simulate` gives its query drive
   (`sim.drives.query_route`), and that day's lane offsets, speeds, stops, odometry errors,
   parked cars and traffic (`sim.sessions.plan_drive`, as `rll simulate` writes its drives).
3. Each radar scan (4 Hz) is rendered at the true pose and passed straight to
   `Localizer.process(stamp_ns, scan, odom)` with the wheel odometry interpolated at the scan's
   stamp: no bag is written. Global localization gives the first pose and every relocalization,
   as in `rll eval tracking`.

Frames and units: poses are base_link in `map` (x, y in m, yaw in rad); errors are against the
simulator's true pose at the scan's stamp (middle azimuth); a "frame" is one radar scan.

Definitions (per query drive; `EnduranceConfig` holds the thresholds):

- error: translation error (m) and absolute yaw error (deg) of the Localizer's pose; frames with
  no pose (before the first global fix) have none. RMSEs are over the frames with a pose
  (those declared lost included: their dead-reckoned pose is what a user would get).
- lost frame: status "lost"; no-pose frame: `process` returned None (no initial pose yet).
- loss: a *lost* loss begins at a frame whose status is "lost" when no loss is open; a *start*
  loss begins at the first frame of every drive (the initial global localization must succeed
  too). A loss is recovered at the first frame from its beginning on whose status is "tracking"
  and whose position error is <= `recovery_m` (2 m); the track being declared lost again before
  that is the same loss. A loss not recovered when its drive ends is an **unrecovered loss**.
  By default a drive is one segment long (`drive_km == segment_km`), so this is also "before its
  segment ends"; a loss is counted in the segment where it began, and `recovery_m_driven`
  records how far the vehicle drove until the recovery.
- confident wrong pose: a frame with a pose whose position error exceeds `wrong_m` (3 m) while
  the Localizer's position standard deviation sqrt(max(cov[0, 0], cov[1, 1])) is below
  `confident_std_m` (1 m). Counted in frames (and in runs of consecutive frames).
- relocalization: the Localizer re-initialised its filter from a verified global answer while it
  was initialised (its `relocalizations` counter); the first fix of a drive is counted apart as
  a global initialization.
- segment: `segment_km` of true driving distance from the drive's start (the last one of a drive
  may be shorter); per segment: RMSE translation / rotation, max error, lost frames and the rest.
- latency: wall time (ms) of each `Localizer.process` call, global localization included.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import math
import os
import platform
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from radar_lidar_loc.atomic_files import json_safe, write_json
from radar_lidar_loc.errors import BadInputError, RllError
from radar_lidar_loc.evaluation.metrics import rmse
from radar_lidar_loc.geometry import Pose2, wrap_angle
from radar_lidar_loc.provenance import git_commit
from radar_lidar_loc.sim.presets import PRESETS
from radar_lidar_loc.tracking.localizer import STATUS_LOST, STATUS_TRACKING, LocalizerConfig

MIN_EVAL_SEED = 1000  # world seeds below are training / validation seeds (the trainers refuse these)
DEFAULT_CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "radar_lidar_loc" / "endurance"
# Bump when the map drive or the build changes: old cached maps are not reused (v2: bicycle-model drives).
MAP_RECIPE = "endurance-map-v2"
NO_POSE = "no_pose"


@dataclass
class EnduranceConfig:
    """What to drive and how to score it (lengths in km or m as named).

    km: total query driving over all worlds; drives of `drive_km` are dealt round-robin to
      `worlds` in order (100 km, 10 km drives, three worlds: 4 urban, 3 riverside, 3 campus).
    seed: world seed (one per run, every world; >= 1000, the evaluation seeds).
    segment_km: length of a scoring segment within a drive.
    map_coverage: fraction (0..1] of the town's street length the mapping drive covers.
    map_max_km: stop the mapping drive's covering walk after this many km (0 = no limit; tests);
      the way back to its start comes on top.
    world_size_m: override of the presets' town size (0 = the preset's 1.5 km; tests use small towns).
    detour_prob: per intersection, chance that a query turns into a street off its tour (as
      `rll simulate`; only unmapped streets qualify, so with full coverage there are none).
    recovery_m, wrong_m, confident_std_m: thresholds of the module docstring's definitions.
    localizer: the Localizer's configuration; global_weights: place-recognition weights ("" = shipped).
    cache_dir: where map stores are kept between runs; progress: tqdm bars.
    """

    km: float = 100.0
    worlds: list[str] = field(default_factory=lambda: list(PRESETS))
    seed: int = 1010
    drive_km: float = 10.0
    segment_km: float = 10.0
    map_coverage: float = 1.0
    map_max_km: float = 0.0
    world_size_m: float = 0.0
    detour_prob: float = 0.25
    recovery_m: float = 2.0
    wrong_m: float = 3.0
    confident_std_m: float = 1.0
    localizer: LocalizerConfig = field(default_factory=LocalizerConfig)
    global_weights: str = ""
    cache_dir: str = str(DEFAULT_CACHE)
    progress: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.km) and self.km > 0):
            raise BadInputError(f"km must be a positive number of kilometres, got {self.km}")
        if not self.worlds:
            raise BadInputError("worlds must name at least one world")
        for w in self.worlds:
            if w not in PRESETS:
                raise BadInputError(f"unknown world '{w}': use one of {', '.join(PRESETS)}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < MIN_EVAL_SEED:
            raise BadInputError(f"seed must be an integer >= {MIN_EVAL_SEED} (evaluation seeds; lower ones are "
                                f"used in training), got {self.seed!r}")
        if not (self.drive_km > 0 and self.segment_km > 0):
            raise BadInputError("drive_km and segment_km must be positive")
        if not 0.0 < self.map_coverage <= 1.0 or self.map_max_km < 0 or not 0.0 <= self.detour_prob <= 1.0:
            raise BadInputError("need map_coverage in (0, 1], map_max_km >= 0 and detour_prob in [0, 1]")
        if self.world_size_m and not 100.0 <= self.world_size_m <= 5000.0:
            raise BadInputError(f"world_size_m must be 0 (preset) or within 100..5000 m, got {self.world_size_m}")
        if min(self.recovery_m, self.wrong_m, self.confident_std_m) <= 0:
            raise BadInputError("recovery_m, wrong_m and confident_std_m must be positive")


@dataclass
class DriveFrames:
    """Per-frame record of one query drive (arrays of length N, one entry per radar scan).

    t_s: time since the drive's start (s); distance_m: true distance driven since the start (m);
    status: "tracking", "lost" or "no_pose"; error_m / error_deg: pose error (nan without a pose);
    std_m: sqrt(max(cov[0, 0], cov[1, 1])) of the pose (m, nan without one); relocalized: this scan
    re-initialised an initialised filter; initialized_here: this scan gave the drive's first pose;
    latency_ms: wall time of `Localizer.process`; sim_ms: wall time of rendering the scan.
    """

    t_s: np.ndarray
    distance_m: np.ndarray
    status: list[str]
    error_m: np.ndarray
    error_deg: np.ndarray
    std_m: np.ndarray
    relocalized: np.ndarray
    initialized_here: np.ndarray
    latency_ms: np.ndarray
    sim_ms: np.ndarray
    loss_reasons: dict[int, str] = field(default_factory=dict)  # frame index -> the Localizer's reason


def plan_drives(cfg: EnduranceConfig) -> list[tuple[str, float]]:
    """(world, length m) of every query drive, in the round-robin order of `cfg.worlds`."""
    out, left, i = [], cfg.km, 0
    while left > 1e-9:
        length = min(cfg.drive_km, left)
        out.append((cfg.worlds[i % len(cfg.worlds)], length * 1000.0))
        left -= length
        i += 1
    return out


# ---------------------------------------------------------------------------------------- scoring
def score_drive(frames: DriveFrames, cfg: EnduranceConfig, world: str = "", day: int = 0
                ) -> tuple[list[dict], list[dict]]:
    """Segments and losses of one drive (module docstring's definitions) -> (segments, losses)."""
    n = len(frames.status)
    seg_m = cfg.segment_km * 1000.0
    driven = float(frames.distance_m[-1]) if n else 0.0
    # A drive's last stretch shorter than 5 % of a segment (a 10 km drive ends a few metres past
    # 10 km: lane offsets lengthen curves) joins the segment before it.
    n_seg = max(1, int(math.ceil(driven / seg_m - 0.05)))
    seg_of = np.minimum((frames.distance_m // seg_m).astype(int), n_seg - 1)
    losses: list[dict] = []
    open_loss: dict | None = None
    for k in range(n):
        st = frames.status[k]
        if open_loss is None and (k == 0 or st == STATUS_LOST):
            open_loss = {"world": world, "day": day, "kind": "start" if k == 0 and st != STATUS_LOST else "lost",
                         "segment": int(seg_of[k]), "begin_frame": k, "begin_km": round(frames.distance_m[k] / 1e3, 4),
                         "reason": frames.loss_reasons.get(k, "")}
        if open_loss is not None and st == STATUS_TRACKING and frames.error_m[k] <= cfg.recovery_m:
            b = open_loss["begin_frame"]
            open_loss.update(recovered=True, end_frame=k,
                             recovery_m_driven=round(float(frames.distance_m[k] - frames.distance_m[b]), 2),
                             recovery_s=round(float(frames.t_s[k] - frames.t_s[b]), 2))
            losses.append(open_loss)
            open_loss = None
    if open_loss is not None:
        b = open_loss["begin_frame"]
        open_loss.update(recovered=False, end_frame=n - 1,
                         recovery_m_driven=round(float(frames.distance_m[-1] - frames.distance_m[b]), 2),
                         recovery_s=round(float(frames.t_s[-1] - frames.t_s[b]), 2))
        losses.append(open_loss)
    has_pose = np.array([s != NO_POSE for s in frames.status], bool)
    lost = np.array([s == STATUS_LOST for s in frames.status], bool)
    conf_wrong = has_pose & (np.nan_to_num(frames.error_m, nan=0.0) > cfg.wrong_m) & (
        np.nan_to_num(frames.std_m, nan=np.inf) < cfg.confident_std_m)
    wrong = has_pose & (np.nan_to_num(frames.error_m, nan=0.0) > cfg.wrong_m)
    segments = []
    for s in range(n_seg if n else 0):
        m = seg_of == s
        p = m & has_pose
        et, er = frames.error_m[p], frames.error_deg[p]
        seg_losses = [x for x in losses if x["segment"] == s]
        start_m, end_m = s * seg_m, (driven if s == n_seg - 1 else (s + 1) * seg_m)
        segments.append({
            "world": world, "day": day, "segment": s,
            "start_km": round(start_m / 1e3, 3), "end_km": round(end_m / 1e3, 3),
            "distance_m": round(end_m - start_m, 1),
            "frames": int(m.sum()), "frames_with_pose": int(p.sum()), "no_pose_frames": int((m & ~has_pose).sum()),
            "lost_frames": int((m & lost).sum()),
            "rmse_translation_m": _r(rmse(et), 4), "rmse_rotation_deg": _r(rmse(er), 4),
            "max_translation_error_m": _r(float(et.max()) if len(et) else float("nan"), 3),
            "p95_translation_error_m": _r(float(np.percentile(et, 95)) if len(et) else float("nan"), 3),
            "relocalizations": int(frames.relocalized[m].sum()),
            "losses": sum(x["kind"] == "lost" for x in seg_losses),
            "unrecovered_losses": sum(not x["recovered"] for x in seg_losses),
            "confident_wrong_frames": int((m & conf_wrong).sum()), "wrong_frames": int((m & wrong).sum()),
            "latency_ms": _latency(frames.latency_ms[m]),
            "wall_s": round(float((frames.latency_ms[m].sum() + frames.sim_ms[m].sum()) / 1e3), 2),
        })
    return segments, losses


def _runs(mask: np.ndarray) -> int:
    """Number of runs of consecutive True values."""
    m = np.asarray(mask, bool)
    return int(m[0] + np.count_nonzero(m[1:] & ~m[:-1])) if len(m) else 0


def _r(v: float, nd: int) -> float | None:
    return round(float(v), nd) if math.isfinite(v) else None  # JSON has no NaN


def _latency(ms: np.ndarray) -> dict:
    v = np.asarray(ms, float)
    if not v.size:
        return {"median": None, "p95": None, "max": None}
    return {"median": round(float(np.median(v)), 1), "p95": round(float(np.percentile(v, 95)), 1),
            "max": round(float(v.max()), 1)}


# ------------------------------------------------------------------------------------- the world
def _world(name: str, cfg: EnduranceConfig):
    from radar_lidar_loc.sim.presets import load_preset
    from radar_lidar_loc.sim.world import World

    preset = load_preset(name, size_m=float(cfg.world_size_m)) if cfg.world_size_m else load_preset(name)
    return World.generate(preset, cfg.seed)


def _map_key(name: str, cfg: EnduranceConfig, size_m: float) -> str:
    cap = f"-max{cfg.map_max_km:g}km" if cfg.map_max_km else ""
    return f"{name}-seed{cfg.seed}-size{size_m:g}-cov{cfg.map_coverage:g}{cap}-{MAP_RECIPE}"


def map_tour(world, cfg: EnduranceConfig) -> list[int]:
    """The mapping drive's closed tour of `world` (deterministic in world, seed and coverage)."""
    from radar_lidar_loc.sim.drives import covering_route
    from radar_lidar_loc.sim.world import world_rng

    rng = world_rng(cfg.seed, world.preset.name, "endurance-map-tour")
    return covering_route(world, rng, cfg.map_coverage, cfg.map_max_km * 1000.0 if cfg.map_max_km else np.inf)


def build_town_map(gen, tour: list[int], cfg: EnduranceConfig) -> tuple[Path, dict]:
    """The map store of `gen.world` from a day-0 drive round `tour` (built once, then from the
    cache) -> (map directory, account of the mapping drive and its build)."""
    from radar_lidar_loc.mapping.build import LidarSweep, MapBuildConfig, build_map_from_frames
    from radar_lidar_loc.sim.sessions import EPOCH_NS, GT_RATE_HZ, LIDAR_RECORD_HZ, plan_drive

    w = gen.world
    root = Path(cfg.cache_dir).expanduser() / _map_key(w.preset.name, cfg, w.size_m)
    map_dir, account_file = root / "map", root / "map_drive.json"
    if (map_dir / "map.yaml").is_file() and account_file.is_file():
        return map_dir, {**json.loads(account_file.read_text()), "cached": True}
    root.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    plan = plan_drive(w, tour, 0, cfg.seed, np.inf)
    traj = plan.trajectory
    t_lidar = np.arange(0.5 / LIDAR_RECORD_HZ, traj.duration_s, 1.0 / LIDAR_RECORD_HZ)
    t_gt = np.arange(0.0, traj.duration_s, 1.0 / GT_RATE_HZ)
    gt_poses, _ = traj.at(t_gt)
    stamps = EPOCH_NS + np.round(t_gt * 1e9).astype(np.int64)
    sim_s = 0.0

    def sweeps() -> Iterator[LidarSweep]:
        nonlocal sim_s
        poses, _ = traj.at(t_lidar)
        for t, p in zip(t_lidar, poses, strict=True):
            ts = time.perf_counter()
            pose = Pose2.from_array(p)
            pts = gen.lidar_scan(pose, cars=plan.cars_near(pose, float(t)), rng=plan.sensor_rng)
            sim_s += time.perf_counter() - ts
            yield LidarSweep(EPOCH_NS + int(round(t * 1e9)), pts, pose)

    source = {"provenance": {"source": "simulator", "world": w.preset.name, "seed": cfg.seed, "day": 0,
                             "role": "map", "recipe": MAP_RECIPE, "length_m": traj.length_m}}
    report = build_map_from_frames(sweeps(), map_dir, gen.base_to_lidar, gen.lidar_params.mount_height_m,
                                   gen.radar_model.mount_height_m, MapBuildConfig(), source=source, force=True,
                                   progress=cfg.progress, total=len(t_lidar), trajectory=(stamps, gt_poses))
    roads_m = float(w.roads.lengths_m.sum())
    account = {"world": w.preset.name, "seed": cfg.seed, "day": 0, "tour_nodes": len(tour),
               "length_km": round(traj.length_m / 1e3, 3), "duration_s": round(traj.duration_s, 1),
               "town_streets_km": round(roads_m / 1e3, 3), "lidar_sweeps": int(len(t_lidar)),
               "keyframes": report.keyframes, "tiles": report.tiles, "map_mb": round(report.bytes_on_disk / 1e6, 2),
               "simulation_s": round(sim_s, 1), "wall_s": round(time.perf_counter() - t0, 1)}
    write_json(account_file, account)
    return map_dir, {**account, "cached": False}


def query_nodes(world, tour: list[int], day: int, length_m: float, cfg: EnduranceConfig) -> list[int]:
    """Day `day`'s query route: round the tour from another place, with `rll simulate`'s detours."""
    from radar_lidar_loc.sim.drives import loop_route, query_route
    from radar_lidar_loc.sim.world import world_rng

    rng = world_rng(cfg.seed, world.preset.name, f"endurance-query-day-{day}")
    # 25 % more route than needed: detours replace tour streets, and the drive is cut to length anyway.
    route = loop_route(tour, 1.25 * length_m, rng, world)
    return query_route(world, route, rng, detour_prob=cfg.detour_prob) if cfg.detour_prob > 0 else route


def stream_drive(gen, localizer, nodes: list[int], day: int, length_m: float, cfg: EnduranceConfig,
                 bar=None) -> tuple[DriveFrames, dict]:
    """Simulate day `day`'s drive along `nodes` (cut at `length_m`) and feed each radar scan with
    its odometry to `localizer` as it is rendered -> (per-frame record, account of the drive)."""
    from radar_lidar_loc.sim.sessions import EPOCH_NS, plan_drive

    plan = plan_drive(gen.world, nodes, day, cfg.seed, length_m)
    traj = plan.trajectory
    epoch_ns = EPOCH_NS + day * 86_400 * 10**9  # day 1 = `rll simulate`'s query epoch
    period = 1.0 / gen.radar_params.rotation_hz
    t_radar = np.arange(period, traj.duration_s - period, period)
    gt, twist = traj.at(t_radar)
    arc = np.r_[0.0, np.cumsum(np.hypot(*np.diff(traj.poses[:, :2], axis=0).T))]
    dist = np.interp(t_radar, traj.t, arc)
    t_odom, o_poses = plan.odometry[0], plan.odometry[1]
    # Odometry at each scan's stamp, yaw interpolated on the circle (as the session reader does).
    odom = np.stack([np.interp(t_radar, t_odom, o_poses[:, 0]), np.interp(t_radar, t_odom, o_poses[:, 1]),
                     wrap_angle(np.interp(t_radar, t_odom, np.unwrap(o_poses[:, 2])))], 1)
    n = len(t_radar)
    status, reasons = [], {}
    err_m, err_deg, std_m = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    reloc, first, lat, sim = np.zeros(n, bool), np.zeros(n, bool), np.zeros(n), np.zeros(n)
    localizer.reset()
    for k in range(n):
        t = float(t_radar[k])
        ts = time.perf_counter()
        truth = Pose2.from_array(gt[k])
        stamp_us = (epoch_ns + int(round(t * 1e9))) // 1000
        scan = gen.radar_scan(truth, (float(twist[k, 0]), 0.0, float(twist[k, 2])), stamp_us=stamp_us,
                              cars=plan.cars_near(truth, t), rng=plan.sensor_rng)
        tl = time.perf_counter()
        was_init, was_lost, r0 = localizer.initialized, localizer.lost, localizer.relocalizations
        res = localizer.process(stamp_us * 1000, scan, Pose2.from_array(odom[k]))
        te = time.perf_counter()
        sim[k], lat[k] = (tl - ts) * 1e3, (te - tl) * 1e3
        reloc[k] = localizer.relocalizations > r0
        first[k] = not was_init and localizer.initialized
        if res is None:
            status.append(NO_POSE)
        else:
            status.append(res.status)
            err_m[k] = res.pose.distance(truth)
            err_deg[k] = math.degrees(abs(float(wrap_angle(res.pose.yaw - truth.yaw))))
            std_m[k] = math.sqrt(max(float(res.covariance[0, 0]), float(res.covariance[1, 1])))
            if res.status == STATUS_LOST and not was_lost:
                reasons[k] = res.loss_reason
        if bar is not None:
            bar.update((dist[k] - (dist[k - 1] if k else 0.0)) / 1e3)
            if k % 20 == 0:
                bar.set_postfix(world=gen.world.preset.name, day=day, err=f"{err_m[k]:.2f}", status=status[-1],
                                refresh=False)
    if bar is not None and n:
        bar.update((traj.length_m - dist[-1]) / 1e3)  # the stretch after the last scan (the stop)
    frames = DriveFrames(t_radar, dist, status, err_m, err_deg, std_m, reloc, first, lat, sim, reasons)
    account = {"world": gen.world.preset.name, "day": day, "length_km": round(traj.length_m / 1e3, 3),
               "duration_s": round(traj.duration_s, 1), "frames": n,
               "simulation_s": round(float(sim.sum()) / 1e3, 1), "localizer_s": round(float(lat.sum()) / 1e3, 1)}
    return frames, account


# ------------------------------------------------------------------------------ drives as records
@dataclass(frozen=True)
class DriveTask:
    """One query drive of a run: `world`, its `day` (1, 2, ... per world) and its length (m)."""

    world: str
    day: int
    length_m: float

    @property
    def name(self) -> str:
        return f"{self.world}-day{self.day:02d}"


def drive_tasks(cfg: EnduranceConfig) -> list[DriveTask]:
    """Every query drive of `cfg`, world by world (in `cfg.worlds` order), days in order."""
    days: dict[str, int] = {}
    tasks = []
    for world, length in plan_drives(cfg):
        days[world] = days.get(world, 0) + 1
        tasks.append(DriveTask(world, days[world], length))
    order = list(dict.fromkeys(cfg.worlds))
    return sorted(tasks, key=lambda t: (order.index(t.world), t.day))


def config_key(cfg: EnduranceConfig) -> str:
    """Hash of what decides a drive's outcome: everything in `cfg` but the total length (a longer
    run repeats a shorter one's drives, then adds more), the cache folder and the progress bars."""
    plain = {k: v for k, v in _plain(asdict(cfg)).items() if k not in ("km", "cache_dir", "progress")}
    return hashlib.sha256(json.dumps(plain, sort_keys=True).encode()).hexdigest()[:16]


def records_dir(out_json: str | Path) -> Path:
    """Where a run keeps one JSON record per finished drive: `<out stem>.drives/` beside `out_json`."""
    out = Path(out_json)
    return out.with_name(out.stem + ".drives")


FRAME_ARRAYS = ("t_s", "distance_m", "error_m", "error_deg", "std_m", "relocalized", "initialized_here",
                "latency_ms", "sim_ms")


def frames_to_json(frames: DriveFrames) -> dict:
    """`frames` as plain JSON values (NaN becomes null)."""
    out = {name: json_safe(np.asarray(getattr(frames, name)).tolist()) for name in FRAME_ARRAYS}
    out["status"] = list(frames.status)
    out["loss_reasons"] = {str(k): v for k, v in frames.loss_reasons.items()}
    return out


def frames_from_json(d: dict) -> DriveFrames:
    """Inverse of `frames_to_json` (null becomes NaN)."""
    arrays = {name: np.array(d[name], dtype=float) for name in FRAME_ARRAYS}
    for name in ("relocalized", "initialized_here"):
        arrays[name] = arrays[name].astype(bool)
    return DriveFrames(status=list(d["status"]), loss_reasons={int(k): v for k, v in d["loss_reasons"].items()},
                       **arrays)


def _write_record(path: Path, data: dict) -> None:
    """Strict JSON (NaN as null), one space per level: records are large and read by machines."""
    write_json(path, data, indent=1, nan_as_null=True)


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        raise BadInputError(f"{path} is not a readable endurance record ({exc}): delete it and run again") from exc


# ------------------------------------------------------------------------------------ the workers
def prepare_map(world_name: str, cfg: EnduranceConfig, directory: Path) -> dict:
    """Build (or take from the cache) `world_name`'s map; its account goes to
    `directory/map-<world>.json` the first time (so a cached rebuild does not hide its cost)."""
    world = _world(world_name, cfg)
    from radar_lidar_loc.sim.samples import SampleGenerator

    gen = SampleGenerator(world.preset, cfg.seed, world=world)
    map_dir, account = build_town_map(gen, map_tour(world, cfg), cfg)
    path = directory / f"map-{world_name}.json"
    if not path.is_file():
        _write_record(path, {**account, "map_dir": str(map_dir)})
    return account


class _WorldRun:
    """What one worker holds for the world it drives in: its simulator, map tour and Localizer."""

    def __init__(self, world_name: str, cfg: EnduranceConfig):
        from radar_lidar_loc.mapping.store import MapStore
        from radar_lidar_loc.place_recognition.localizer import GlobalLocalizer
        from radar_lidar_loc.sim.samples import SampleGenerator
        from radar_lidar_loc.tracking.localizer import Localizer
        from radar_lidar_loc.tracking.scan_matching import make_embedder

        tw = time.perf_counter()
        self.name = world_name
        self.world = _world(world_name, cfg)
        self.gen = SampleGenerator(self.world.preset, cfg.seed, world=self.world)
        self.tour = map_tour(self.world, cfg)
        map_dir, _ = build_town_map(self.gen, self.tour, cfg)  # from the cache: the map phase built it
        store = MapStore(map_dir)
        tg = time.perf_counter()
        gl = GlobalLocalizer(store, weights=cfg.global_weights or None)
        self.setup = {"global_localizer_load_s": round(time.perf_counter() - tg, 1), "keyframes_in_database": len(gl)}
        lcfg = cfg.localizer
        embedder = make_embedder(lcfg) if lcfg.method != "odometry_only" else None
        self.localizer = Localizer(store, lcfg, gl, base_to_radar=self.gen.base_to_radar, embedder=embedder)
        self.localizer.warm_up()
        self.setup["world_setup_s"] = round(time.perf_counter() - tw, 1)


def run_drive(wr: _WorldRun, task: DriveTask, cfg: EnduranceConfig, commit: str, bar=None) -> dict:
    """Drive `task` in `wr`'s world and score it -> its record (plain JSON values); `commit` is the
    code the worker started with (`git_commit()` then: the checkout may move on during a run)."""
    nodes = query_nodes(wr.world, wr.tour, task.day, task.length_m, cfg)
    frames, account = stream_drive(wr.gen, wr.localizer, nodes, task.day, task.length_m, cfg, bar)
    segments, losses = score_drive(frames, cfg, task.world, task.day)
    account.update(_totals(frames, cfg, segments, losses))
    return {"config_key": config_key(cfg), "world": task.world, "day": task.day, "length_m": task.length_m,
            "commit": commit, "finished_utc": _now(), "world_setup": wr.setup, "account": account,
            "segments": segments, "losses": losses, "frames": frames_to_json(frames)}


def work_on_drives(cfg: EnduranceConfig, directory: Path, start: int = 0, bar=None, on_record=None) -> None:
    """Drive every task of `cfg` that has no record in `directory` yet and that no other worker has
    claimed, going round the task list from index `start` (two workers start apart, so each keeps
    to its worlds). A drive is claimed by creating `<name>.claim` exclusively, and its record is
    written atomically to `<name>.json`; `on_record(record)` is called after each."""
    tasks, commit = drive_tasks(cfg), git_commit()
    wr: _WorldRun | None = None
    for i in range(len(tasks)):
        task = tasks[(start + i) % len(tasks)]
        record_file, claim = directory / f"{task.name}.json", directory / f"{task.name}.claim"
        if record_file.is_file():
            continue
        try:
            os.close(os.open(claim, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        except FileExistsError:
            continue  # another worker drives it
        if wr is None or wr.name != task.world:
            wr = None  # one world in memory at a time
            wr = _WorldRun(task.world, cfg)
        record = run_drive(wr, task, cfg, commit, bar)
        _write_record(record_file, record)
        claim.unlink(missing_ok=True)
        if on_record is not None:
            on_record(record)


# ---------------------------------------------------------------------------------------- the run
def run_endurance(cfg: EnduranceConfig, out_json: str | Path, jobs: int = 1) -> dict:
    """Drive, localize and score everything `cfg` asks for with `jobs` worker processes (1: in this
    process) and write `out_json`, also after every drive; return the same dict (`format_table`
    prints it). Each finished drive is kept as a record in `records_dir(out_json)`: a run that was
    stopped goes on where it stopped when started again with the same configuration."""
    if isinstance(jobs, bool) or not isinstance(jobs, int) or not 1 <= jobs <= 16:
        raise BadInputError(f"jobs must be an integer within 1..16 (worker processes), got {jobs!r}")
    from tqdm import tqdm

    from radar_lidar_loc.nn.weights import set_threads

    run = {"t_start": time.perf_counter(), "started_utc": _now(), "load": os.getloadavg(), "jobs": jobs}
    directory = records_dir(out_json)
    _open_records(directory, cfg)
    tasks = drive_tasks(cfg)
    pending = [t for t in tasks if not (directory / f"{t.name}.json").is_file()]
    total_km = sum(t.length_m for t in tasks) / 1e3
    bar = tqdm(total=round(total_km, 3), unit="km", desc="endurance", disable=not cfg.progress, mininterval=1.0,
               bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} km [{elapsed}<{remaining}{postfix}]")
    bar.update(round(total_km - sum(t.length_m for t in pending) / 1e3, 3))
    try:
        worlds = list(dict.fromkeys(t.world for t in tasks))
        if jobs == 1:
            set_threads()
            for w in worlds:
                prepare_map(w, cfg, directory)
            work_on_drives(cfg, directory, 0, bar,
                           on_record=lambda _: _aggregate(cfg, directory, tasks, run, out_json))
        else:
            _run_workers([["map", w] for w in worlds], jobs, directory, cfg, tasks, run, out_json, bar)
            _run_workers([["drives", "--start", str(round(k * len(tasks) / jobs))] for k in range(jobs)], jobs,
                         directory, cfg, tasks, run, out_json, bar)
    finally:
        bar.close()
    return _aggregate(cfg, directory, tasks, run, out_json)


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def _open_records(directory: Path, cfg: EnduranceConfig) -> None:
    """Make `directory` the records of `cfg`'s run: new, or one of the same configuration (its
    drives are kept); claims left by a stopped run are cleared."""
    directory.mkdir(parents=True, exist_ok=True)
    key, meta_file = config_key(cfg), directory / "config.json"
    meta = _read_json(meta_file)
    if meta is not None and meta.get("config_key") != key:
        raise BadInputError(f"{directory} holds the drives of a run with another configuration: delete it, or "
                            f"pass another --out to keep both")
    _write_record(meta_file, {"config_key": key, "config": _plain(asdict(cfg))})
    for claim in directory.glob("*.claim"):
        claim.unlink()


def load_config_record(directory: Path) -> EnduranceConfig:
    """The configuration `_open_records` wrote into `directory` (how a worker process gets it)."""
    from radar_lidar_loc.config import load_config

    meta = _read_json(directory / "config.json")
    if meta is None:
        raise BadInputError(f"{directory} has no config.json: it is not the records folder of an endurance run")
    return load_config(EnduranceConfig, {**meta["config"], "progress": False})


def _run_workers(commands: list[list[str]], jobs: int, directory: Path, cfg: EnduranceConfig,
                 tasks: list[DriveTask], run: dict, out_json: str | Path, bar) -> None:
    """Run `radar_lidar_loc.evaluation.endurance_worker` with each of `commands`, at most `jobs` at
    a time, each with one torch thread (two cores, two workers); rewrite `out_json` as records come."""
    import subprocess
    import sys

    env = {**os.environ, "RLL_TORCH_THREADS": "1"}
    waiting, seen = list(commands), {p.name for p in directory.glob("*-day*.json")}
    running: list[tuple[subprocess.Popen[bytes], Path, list[str]]] = []  # (worker, its log, its arguments)
    try:
        while waiting or running:
            while waiting and len(running) < jobs:
                args = waiting.pop(0)
                log = directory / f"worker-{'-'.join(args)}.log"
                with open(log, "ab") as fh:
                    proc = subprocess.Popen([sys.executable, "-m", "radar_lidar_loc.evaluation.endurance_worker",
                                             *args, "--dir", str(directory)], stdout=fh, stderr=subprocess.STDOUT,
                                            env=env)
                running.append((proc, log, args))
            time.sleep(2.0)
            for proc, log, args in list(running):
                if proc.poll() is None:
                    continue
                running.remove((proc, log, args))
                if proc.returncode != 0:
                    tail = log.read_text(errors="replace").strip().splitlines()[-1:] or ["(no output)"]
                    raise RllError(f"endurance worker '{' '.join(args)}' exited with {proc.returncode}: "
                                   f"{tail[0]} (log: {log}); run again to go on from the drives already done")
            new = {p.name for p in directory.glob("*-day*.json")} - seen
            if new:
                seen |= new
                result = _aggregate(cfg, directory, tasks, run, out_json)
                bar.n = round(result["totals"]["km_planned_done"], 3)
                bar.refresh()
    finally:
        for proc, _, _ in running:
            proc.terminate()
        for proc, _, _ in running:
            proc.wait(timeout=30)


def _aggregate(cfg: EnduranceConfig, directory: Path, tasks: list[DriveTask], run: dict,
               out_json: str | Path) -> dict:
    """The run's result from the drive records in `directory` (in task order), written to `out_json`."""
    records = [r for t in tasks if (r := _read_json(directory / f"{t.name}.json")) is not None]
    frames_by_world: dict[str, list[DriveFrames]] = {}
    for r in records:
        frames_by_world.setdefault(r["world"], []).append(frames_from_json(r["frames"]))
    maps = []
    for w in dict.fromkeys(t.world for t in tasks):
        account = _read_json(directory / f"map-{w}.json")
        if account is None:
            continue
        first = next((r for r in records if r["world"] == w), None)
        maps.append({**account, **(first["world_setup"] if first else {})})
    result = {
        "benchmark": "endurance", "complete": len(records) == len(tasks),
        "started_utc": run["started_utc"], "updated_utc": _now(),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "jobs": run["jobs"],
                    "torch_threads": "1" if run["jobs"] > 1 else os.environ.get("RLL_TORCH_THREADS", "1"),
                    "load_average_at_start": [round(x, 2) for x in run["load"]],
                    "load_average_now": [round(x, 2) for x in os.getloadavg()]},
        "config": _plain(asdict(cfg)), "config_key": config_key(cfg), "records": str(directory),
        "drives_from_earlier_runs": sum(r["finished_utc"] < run["started_utc"] for r in records),
        "commits": sorted({r["commit"] for r in records}),
        "maps": maps, "drives": [r["account"] for r in records],
        "segments": [s for r in records for s in r["segments"]], "losses": [x for r in records for x in r["losses"]],
    }
    everything = [f for fs in frames_by_world.values() for f in fs]
    t = result["totals"] = _totals_all(result["drives"], maps, everything)
    t["segments"] = len(result["segments"])
    t["km_planned_done"] = round(sum(r["length_m"] for r in records) / 1e3, 3)
    t["wall_s"] = round(time.perf_counter() - run["t_start"], 1)  # this run's (a resumed run: since it resumed)
    t["wall_s_per_km_query"] = round(t["query_wall_s"] / t["km_driven"], 1) if t["km_driven"] > 0 else None
    result["per_world"] = {w: _totals_all([r["account"] for r in records if r["world"] == w],
                                          [m for m in maps if m["world"] == w], fs)
                           for w, fs in frames_by_world.items()}
    _write_record(Path(out_json), result)
    return result


def _totals(frames: DriveFrames, cfg: EnduranceConfig, segments: list[dict], losses: list[dict]) -> dict:
    """Whole-drive figures from its frames, segments and losses."""
    has_pose = np.array([s != NO_POSE for s in frames.status], bool)
    et, er = frames.error_m[has_pose], frames.error_deg[has_pose]
    conf_wrong = has_pose & (np.nan_to_num(frames.error_m) > cfg.wrong_m) & (
        np.nan_to_num(frames.std_m, nan=np.inf) < cfg.confident_std_m)
    first = np.flatnonzero(frames.initialized_here)
    return {
        "frames_with_pose": int(has_pose.sum()),
        "lost_frames": int(sum(s == STATUS_LOST for s in frames.status)),
        "no_pose_frames": int((~has_pose).sum()),
        "rmse_translation_m": _r(rmse(et), 4), "rmse_rotation_deg": _r(rmse(er), 4),
        "max_translation_error_m": _r(float(et.max()) if len(et) else float("nan"), 3),
        "losses": sum(x["kind"] == "lost" for x in losses),
        "unrecovered_losses": sum(not x["recovered"] for x in losses),
        "confident_wrong_poses": int(conf_wrong.sum()), "confident_wrong_runs": _runs(conf_wrong),
        "wrong_frames": sum(s["wrong_frames"] for s in segments),
        "relocalizations": int(frames.relocalized.sum()),
        "global_initializations": int(frames.initialized_here.sum()),
        "first_pose_after_m": _r(float(frames.distance_m[first[0]]) if len(first) else float("nan"), 1),
    }


def _totals_all(drives: list[dict], maps: list[dict], frames: list[DriveFrames]) -> dict:
    """Figures over `drives` (their accounts), the `maps` they used and their frames."""

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(f, name) for f in frames]) if frames else np.zeros(0)

    status = [s for f in frames for s in f.status]
    has_pose = np.array([s != NO_POSE for s in status], bool)
    err_m, err_deg, lat = cat("error_m"), cat("error_deg"), cat("latency_ms")
    # Steady tracking: not the scans that ran a global localization (a fix or a relocalization).
    track = (np.array([s == STATUS_TRACKING for s in status], bool) & ~cat("relocalized").astype(bool)
             & ~cat("initialized_here").astype(bool))
    km = sum(d["length_km"] for d in drives)
    query_wall = sum(d["simulation_s"] + d["localizer_s"] for d in drives)
    return {
        "km_driven": round(km, 3), "drives": len(drives),
        "frames": len(status), "frames_with_pose": int(has_pose.sum()),
        "lost_frames": sum(d["lost_frames"] for d in drives), "no_pose_frames": sum(d["no_pose_frames"] for d in drives),
        "rmse_translation_m": _r(rmse(err_m[has_pose]), 4), "rmse_rotation_deg": _r(rmse(err_deg[has_pose]), 4),
        "max_translation_error_m": _r(float(err_m[has_pose].max()) if has_pose.any() else float("nan"), 3),
        "losses": sum(d["losses"] for d in drives), "unrecovered_losses": sum(d["unrecovered_losses"] for d in drives),
        "confident_wrong_poses": sum(d["confident_wrong_poses"] for d in drives),
        "wrong_frames": sum(d["wrong_frames"] for d in drives),
        "relocalizations": sum(d["relocalizations"] for d in drives),
        "global_initializations": sum(d["global_initializations"] for d in drives),
        "latency_ms": _latency(lat), "latency_tracking_ms": _latency(lat[track]),
        "simulation_s": round(sum(d["simulation_s"] for d in drives), 1),
        "localizer_s": round(sum(d["localizer_s"] for d in drives), 1),
        "query_wall_s": round(query_wall, 1),
        "map_wall_s": round(sum(m["wall_s"] for m in maps if not m["cached"]), 1),
    }


def _plain(v):
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def format_table(result: dict) -> str:
    """The per-segment table and the totals of a `run_endurance` result, as plain text."""
    def f(v, fmt: str) -> str:
        return "-" if v is None else format(v, fmt)

    head = (f"{'world':<10} {'day':>3} {'seg':>3} {'km':>6} {'frames':>6} {'RMSE m':>7} {'RMSE deg':>8} "
            f"{'max m':>6} {'lost':>5} {'reloc':>5} {'unrec':>5} {'confwr':>6} {'ms med':>6} {'ms p95':>6}")
    lines = [head, "-" * len(head)]
    for s in result["segments"]:
        lat = s["latency_ms"]
        lines.append(f"{s['world']:<10} {s['day']:>3} {s['segment']:>3} {s['distance_m'] / 1e3:>6.2f} {s['frames']:>6} "
                     f"{f(s['rmse_translation_m'], '.3f'):>7} {f(s['rmse_rotation_deg'], '.3f'):>8} "
                     f"{f(s['max_translation_error_m'], '.2f'):>6} {s['lost_frames']:>5} {s['relocalizations']:>5} "
                     f"{s['unrecovered_losses']:>5} {s['confident_wrong_frames']:>6} {f(lat['median'], '.0f'):>6} "
                     f"{f(lat['p95'], '.0f'):>6}")
    t = result["totals"]
    lines.append("-" * len(head))
    lines.append(f"{'total':<10} {'':>3} {t['segments']:>3} {t['km_driven']:>6.2f} {t['frames']:>6} "
                 f"{f(t['rmse_translation_m'], '.3f'):>7} {f(t['rmse_rotation_deg'], '.3f'):>8} "
                 f"{f(t['max_translation_error_m'], '.2f'):>6} {t['lost_frames']:>5} {t['relocalizations']:>5} "
                 f"{t['unrecovered_losses']:>5} {t['confident_wrong_poses']:>6} {f(t['latency_ms']['median'], '.0f'):>6} "
                 f"{f(t['latency_ms']['p95'], '.0f'):>6}")
    per_km = t.get("wall_s_per_km_query")
    lines.append(f"{t['km_driven']:.2f} km in {t['drives']} drives: {t['unrecovered_losses']} unrecovered losses "
                 f"({t['losses']} losses), {t['confident_wrong_poses']} confident wrong poses, "
                 f"{t['relocalizations']} relocalizations; wall {t['wall_s']:.0f} s (maps {t['map_wall_s']:.0f} s, "
                 f"query {t['query_wall_s']:.0f} s = {f(per_km, '.1f')} s/km: simulation {t['simulation_s']:.0f} s, "
                 f"localizer {t['localizer_s']:.0f} s)")
    return "\n".join(lines)
