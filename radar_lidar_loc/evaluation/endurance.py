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
import json
import math
import os
import platform
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.evaluation.metrics import rmse
from radar_lidar_loc.geometry import Pose2, wrap_angle
from radar_lidar_loc.sim.presets import PRESETS
from radar_lidar_loc.tracking.localizer import STATUS_LOST, STATUS_TRACKING, LocalizerConfig

MIN_EVAL_SEED = 1000  # world seeds below are training / validation seeds (the trainers refuse these)
DEFAULT_CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "radar_lidar_loc" / "endurance"
MAP_RECIPE = "endurance-map-v1"  # bump when the map drive or the build changes: old cached maps are not reused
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
    account_file.write_text(json.dumps(account, indent=2))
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


# ---------------------------------------------------------------------------------------- the run
def run_endurance(cfg: EnduranceConfig, out_json: str | Path | None = None) -> dict:
    """Drive, localize and score everything `cfg` asks for; write `out_json` (when given) and
    return the same dict (see `format_table` for the printed form)."""
    from tqdm import tqdm

    from radar_lidar_loc.mapping.store import MapStore
    from radar_lidar_loc.nn.weights import set_threads
    from radar_lidar_loc.place_recognition.localizer import GlobalLocalizer
    from radar_lidar_loc.sim.samples import SampleGenerator
    from radar_lidar_loc.tracking.localizer import Localizer, make_embedder

    t_start = time.perf_counter()
    started = datetime.datetime.now(datetime.timezone.utc)
    load_before = os.getloadavg()
    set_threads()
    drives = plan_drives(cfg)
    total_km = sum(length for _, length in drives) / 1e3
    result: dict = {"benchmark": "endurance", "complete": False, "started_utc": started.isoformat(timespec="seconds"),
                    "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                                "torch_threads": os.environ.get("RLL_TORCH_THREADS", "1"),
                                "load_average_at_start": [round(x, 2) for x in load_before]},
                    "config": _plain(asdict(cfg)), "maps": [], "drives": [], "segments": [], "losses": []}
    frames_by_world: dict[str, list[DriveFrames]] = {}
    bar = tqdm(total=round(total_km, 3), unit="km", desc="endurance", disable=not cfg.progress, mininterval=1.0,
               bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} km [{elapsed}<{remaining}{postfix}]")
    try:
        for world_name in dict.fromkeys(cfg.worlds):  # each world once, its drives together
            lengths = [length for w, length in drives if w == world_name]
            if not lengths:
                continue
            tw = time.perf_counter()
            world = _world(world_name, cfg)
            gen = SampleGenerator(world.preset, cfg.seed, world=world)
            tour = map_tour(world, cfg)
            map_dir, map_account = build_town_map(gen, tour, cfg)
            store = MapStore(map_dir)
            tg = time.perf_counter()
            gl = GlobalLocalizer(store, weights=cfg.global_weights or None)
            map_account.update(map_dir=str(map_dir), global_localizer_load_s=round(time.perf_counter() - tg, 1),
                               keyframes_in_database=len(gl), world_setup_s=round(time.perf_counter() - tw, 1))
            result["maps"].append(map_account)
            lcfg = cfg.localizer
            embedder = make_embedder(lcfg) if lcfg.method != "odometry_only" else None
            loc = Localizer(store, lcfg, gl, base_to_radar=gen.base_to_radar, embedder=embedder)
            loc.warm_up()
            for i, length in enumerate(lengths):
                day = i + 1
                nodes = query_nodes(world, tour, day, length, cfg)
                frames, account = stream_drive(gen, loc, nodes, day, length, cfg, bar)
                segments, losses = score_drive(frames, cfg, world_name, day)
                account.update(_totals(frames, cfg, segments, losses))
                result["drives"].append(account)
                result["segments"] += segments
                result["losses"] += losses
                frames_by_world.setdefault(world_name, []).append(frames)
                # Written after every drive: a run of hours keeps what it measured if it stops.
                _finish(result, frames_by_world, t_start, out_json)
            del gl, loc, store, gen, world  # one world in memory at a time
    finally:
        bar.close()
    result["complete"] = True
    return _finish(result, frames_by_world, t_start, out_json)


def _finish(result: dict, frames_by_world: dict[str, list[DriveFrames]], t_start: float,
            out_json: str | Path | None) -> dict:
    """Totals (overall and per world) into `result`, which is written to `out_json` when given."""
    everything = [f for fs in frames_by_world.values() for f in fs]
    result["totals"] = _totals_all(result["drives"], result["maps"], everything)
    t = result["totals"]
    t["segments"] = len(result["segments"])
    t["wall_s"] = round(time.perf_counter() - t_start, 1)
    t["wall_s_per_km_query"] = round(t["query_wall_s"] / t["km_driven"], 1) if t["km_driven"] > 0 else None
    result["per_world"] = {w: _totals_all([d for d in result["drives"] if d["world"] == w],
                                          [m for m in result["maps"] if m["world"] == w], fs)
                           for w, fs in frames_by_world.items()}
    result["machine"]["load_average_at_end"] = [round(x, 2) for x in os.getloadavg()]
    if out_json is not None:
        out = Path(out_json)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_text(json.dumps(_json_safe(result), indent=2, allow_nan=False))
        os.replace(tmp, out)
    return result


def _json_safe(v):
    """`v` with every non-finite float replaced by None (strict JSON has no NaN or Infinity)."""
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_safe(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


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
