"""Simulated session pairs: a map drive and a query drive of one world on two different days.

Writes through `radar_lidar_loc.datasets.session.SessionWriter` only (docs/contracts.md §1).
No wall-clock time anywhere: stamps start at a fixed epoch, so the same (world, seed, length)
gives byte-identical bags.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from radar_lidar_loc.datasets.session import SessionInfo, SessionWriter
from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.sim.cars import Boxes, Traffic, parked_cars
from radar_lidar_loc.sim.drives import (
    OdometryModel,
    Trajectory,
    drive_rngs,
    map_route,
    offset_legs,
    query_route,
    route_legs,
    simulate_odometry,
    trajectory,
)
from radar_lidar_loc.sim.samples import SampleGenerator
from radar_lidar_loc.sim.world import World

EPOCH_NS = 1_700_000_000 * 10**9  # fixed start of every simulated drive (2023-11-14T22:13:20Z)
QUERY_EPOCH_NS = EPOCH_NS + 86_400 * 10**9  # the query drive: one day later
LIDAR_RECORD_HZ = 2.0  # lidar simulated at 10 Hz sweeps, recorded every 5th sweep to keep bags small
GT_RATE_HZ = 20.0
ODOM_RATE_HZ = 20.0


def session_info(gen: SampleGenerator, world_name: str, seed: int, day: int, role: str, length_m: float) -> SessionInfo:
    lp = gen.lidar_params
    lidar = {"model": "simulated HDL-32E-like", "beams": lp.beams, "rate_hz": lp.rate_hz,
             "recorded_rate_hz": LIDAR_RECORD_HZ, "azimuth_step_deg": lp.azimuth_step_deg,
             "elevation_deg": [lp.min_elevation_deg, lp.max_elevation_deg], "max_range_m": lp.max_range_m,
             "mount_z_m": lp.mount_height_m,
             "note": f"sweeps are simulated at {lp.rate_hz:g} Hz; every {int(lp.rate_hz / LIDAR_RECORD_HZ)}th is "
                     "recorded; points are de-skewed (lidar frame at the message stamp)"}
    prov = {"source": "simulator", "world": world_name, "seed": int(seed), "day": int(day), "role": role,
            "length_m": float(length_m), "radar_model": {k: (list(v) if isinstance(v, (list, tuple)) else v)
                                                         for k, v in asdict(gen.radar_model).items()},
            "radar_mount_z_m": gen.radar_model.mount_height_m}
    return SessionInfo(radar=gen.radar_params, base_to_radar=gen.base_to_radar, base_to_lidar=gen.base_to_lidar,
                       lidar=lidar, provenance=prov)


@dataclass
class DrivePlan:
    """One simulated drive before any sensor is rendered: what a day's drive along a route is.

    trajectory: true base_link motion in `map` (times in s from the drive's start); odometry:
    `simulate_odometry`'s (t (M,) s, poses (M, 3) base_link in `odom`, twists (M, 3), pose covs
    (M, 3, 3), twist covs (M, 3, 3)); parked / traffic: the day's cars; sensor_rng: the sensor
    noise stream of the drive (radar and lidar draw from it in time order).
    """

    trajectory: Trajectory
    odometry: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    parked: Boxes
    traffic: Traffic
    sensor_rng: np.random.Generator

    def cars_near(self, pose: Pose2, t_s: float, radius_m: float = 170.0) -> Boxes:
        """Parked and moving cars within `radius_m` of `pose` (map frame) at `t_s` (s)."""
        return Boxes.concat([self.parked.near(pose.x, pose.y, radius_m),
                             self.traffic.at(t_s).near(pose.x, pose.y, radius_m)])


def plan_drive(world: World, nodes: list[int], day: int, seed: int, max_length_m: float) -> DrivePlan:
    """The drive along route `nodes` on `day` (lane, speed profile, stops, odometry errors and cars
    of that day), cut at `max_length_m` of driving line (turnarounds come on top). The car follows
    the lane line as a bicycle model with a minimum turning radius (`sim.drives.trajectory`).
    Deterministic in (world, seed, day, nodes)."""
    rng = drive_rngs(world, seed, day)
    legs = route_legs(world, nodes)
    n = sum(len(leg) for leg in legs)
    # Lane offset of the day: a constant part plus a slow wander within the lane (m).
    wander = np.convolve(rng.normal(0, 1.0, n + 200), np.ones(200) / 200, "same")[100:100 + n]
    lane = np.clip(rng.normal(0, 0.3) + 2.0 * wander, -0.8, 0.8)
    traj = trajectory(offset_legs(legs, lane, max_length_m), rng, v_max=float(rng.uniform(9.0, 12.0)))
    parked = parked_cars(world, day)
    traffic = Traffic(world, day)
    sensor_rng = np.random.default_rng([seed, day, 99])
    odometry = simulate_odometry(traj, rng, OdometryModel(), ODOM_RATE_HZ)
    return DrivePlan(traj, odometry, parked, traffic, sensor_rng)


def write_drive(gen: SampleGenerator, path: Path, nodes: list[int], day: int, seed: int, epoch_ns: int,
                storage: str, info: SessionInfo, max_length_m: float, progress: Callable[[float], None] | None = None) -> dict:
    """Simulate one drive along route `nodes` on `day` and write its session bag to `path`."""
    plan = plan_drive(gen.world, nodes, day, seed, max_length_m)
    traj, sensor_rng = plan.trajectory, plan.sensor_rng
    t_odom, o_poses, o_twists, o_covs, o_tcovs = plan.odometry
    period = 1.0 / gen.radar_params.rotation_hz
    t_radar = np.arange(period, traj.duration_s - period, period)
    t_lidar = np.arange(0.5 / LIDAR_RECORD_HZ, traj.duration_s, 1.0 / LIDAR_RECORD_HZ)
    t_gt = np.arange(0.0, traj.duration_s, 1.0 / GT_RATE_HZ)
    events = sorted([(t, 0) for t in t_radar] + [(t, 1) for t in t_lidar])
    counts = {"radar": 0, "lidar": 0}
    with SessionWriter(path, info, storage) as w:
        gp, _ = traj.at(t_gt)
        for t, p in zip(t_gt, gp, strict=True):
            w.write_ground_truth(epoch_ns + int(round(t * 1e9)), Pose2.from_array(p))
        for k in range(len(t_odom)):
            w.write_odom(epoch_ns + int(round(t_odom[k] * 1e9)), Pose2.from_array(o_poses[k]), o_twists[k],
                         o_covs[k], o_tcovs[k])
        for n, (t, kind) in enumerate(events):
            pose_a, tw = traj.at(np.array([t]))
            pose = Pose2.from_array(pose_a[0])
            boxes = plan.cars_near(pose, t)
            if kind == 0:
                stamp_us = (epoch_ns + int(round(t * 1e9))) // 1000
                scan = gen.radar_scan(pose, (float(tw[0, 0]), 0.0, float(tw[0, 2])), stamp_us=stamp_us, cars=boxes,
                                      rng=sensor_rng)
                w.write_radar(scan)
                counts["radar"] += 1
            else:
                pts = gen.lidar_scan(pose, cars=boxes, rng=sensor_rng)
                w.write_lidar(epoch_ns + int(round(t * 1e9)), pts)
                counts["lidar"] += 1
            if progress is not None:
                progress((n + 1) / len(events))
    return {"length_m": traj.length_m, "duration_s": traj.duration_s, **counts}


def simulate_session_pair(world: str | World, seed: int, length_m: float, out_dir: str | Path,
                          storage: str = "mcap", force: bool = False,
                          progress: Callable[[str, float], None] | None = None) -> dict:
    """Write `out_dir/map_session/` and `out_dir/query_session/` (docs/contracts.md §3).

    Both drives go through the same static world on different days (other parked cars and
    traffic, lane offsets, speeds, stops, sensor noise); the query follows most of the map
    drive's streets and takes detours the map never saw. Everything is written under a
    temporary sibling of `out_dir` and renamed into place at the end.
    """
    if not (isinstance(length_m, (int, float)) and math.isfinite(length_m) and length_m > 0):
        raise BadInputError(f"--length-m must be a positive number of metres, got {length_m!r}")
    if storage not in ("mcap", "sqlite3"):
        raise BadInputError(f"storage '{storage}' is unknown: use mcap or sqlite3")
    out = Path(out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not force:
        raise BadInputError(f"output {out} exists and is not empty: choose another directory or pass --force")
    w = world if isinstance(world, World) else World.generate(world, seed)
    name = w.preset.name
    parent = out.resolve().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=parent))
    except OSError as exc:
        raise BadInputError(f"cannot write under {parent}: {exc.strerror or exc}") from exc
    try:
        gen = SampleGenerator(name, seed, world=w)
        rng = drive_rngs(w, seed, 100)
        route = map_route(w, float(length_m), rng)
        q_route = query_route(w, route, rng)
        summary = {}
        # The query drives up to 25% further: its detours replace some map streets and add new ones.
        for role, nodes, day, epoch, max_len in (("map", route, 0, EPOCH_NS, length_m),
                                                 ("query", q_route, 1, QUERY_EPOCH_NS, 1.25 * length_m)):
            info = session_info(gen, name, seed, day, role, length_m)
            cb = (lambda f, r=role: progress(r, f)) if progress else None
            summary[role] = write_drive(gen, tmp / f"{role}_session", nodes, day, seed, epoch, storage, info,
                                        float(max_len), cb)
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return summary
