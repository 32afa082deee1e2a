"""The endurance run's simulated towns (`evaluation.endurance`): the map built from a covering
mapping drive, the query routes, and a query drive streamed scan by scan into the `Localizer`.

Frames and units: poses are base_link in `map` (x, y in m, yaw in rad); stamps in ns; distances
along the true path in m.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from radar_lidar_loc.atomic_files import write_json
from radar_lidar_loc.datasets.session import RadarFrame
from radar_lidar_loc.evaluation.endurance_scoring import NO_POSE, DriveFrames
from radar_lidar_loc.geometry import Pose2, wrap_angle
from radar_lidar_loc.tracking.localizer import STATUS_LOST

if TYPE_CHECKING:
    from radar_lidar_loc.evaluation.endurance import EnduranceConfig


# Bump when the map drive or the build changes: old cached maps are not reused (v2: bicycle-model drives).
MAP_RECIPE = "endurance-map-v2"


def town(name: str, cfg: EnduranceConfig):
    """The world `name` at the run's seed (and town size, when `cfg.world_size_m` overrides it)."""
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
        res = localizer.process(RadarFrame(stamp_us * 1000, scan, truth, Pose2.from_array(odom[k])))
        te = time.perf_counter()
        localizer.prepare_next()  # between scans, as the tracker node does after publishing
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


class WorldRun:
    """What one worker holds for the world it drives in: its simulator, map tour and Localizer."""

    def __init__(self, world_name: str, cfg: EnduranceConfig):
        from radar_lidar_loc.mapping.store import MapStore
        from radar_lidar_loc.sim.samples import SampleGenerator
        from radar_lidar_loc.tracking.localizer import Localizer
        from radar_lidar_loc.tracking.scan_matching import make_embedder

        tw = time.perf_counter()
        self.name = world_name
        self.world = town(world_name, cfg)
        self.gen = SampleGenerator(self.world.preset, cfg.seed, world=self.world)
        self.tour = map_tour(self.world, cfg)
        map_dir, _ = build_town_map(self.gen, self.tour, cfg)  # from the cache: the map phase built it
        store = MapStore(map_dir)
        lcfg = cfg.localizer
        embedder = make_embedder(lcfg) if lcfg.method != "odometry_only" else None
        tg = time.perf_counter()
        # Global localization on the map's keyframes (the Localizer's default): what the timing is of.
        self.localizer = Localizer(store, lcfg, base_to_radar=self.gen.base_to_radar, embedder=embedder,
                                   global_weights=cfg.global_weights)
        gl = self.localizer.global_localizer
        assert gl is not None  # a built town map has keyframes
        self.setup = {"global_localizer_load_s": round(time.perf_counter() - tg, 1), "keyframes_in_database": len(gl)}
        self.localizer.warm_up()
        self.setup["world_setup_s"] = round(time.perf_counter() - tw, 1)
