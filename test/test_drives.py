"""Simulated drives a car can drive: over every preset and many drives, the yaw rate and lateral
acceleration stay within a car's limits, the heading is the car's, turnarounds are three-point
turns (or U-turns where the street is wide enough), and the odometry agrees with the ground truth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from radar_lidar_loc.evaluation.metrics import relative_motion, rmse
from radar_lidar_loc.geometry import wrap_angle
from radar_lidar_loc.sim.drives import (
    GEAR_CHANGE_S,
    MANOEUVRE_SPEED_M_S,
    MIN_TURN_RADIUS_M,
    OdometryModel,
    drive_path,
    drive_rngs,
    map_route,
    query_route,
    trajectory,
)
from radar_lidar_loc.sim.sessions import DrivePlan, plan_drive
from radar_lidar_loc.sim.world import World

PRESETS = ("urban", "riverside", "campus")
WORLD_SEEDS = (1000, 1001, 1002)  # held-out worlds: urban 1001 is the demo's, urban 1002 conftest's sim_drive
ROUTES_PER_WORLD = 4  # route 0 is `rll simulate`'s; with the map and the query drive: 24 drives per preset
# A car's limits. Yaw rate: |v| / R_min at full lock (the bicycle model's bound), and at most
# 1 rad/s (a car reaches that only in a tight turn at speed, far beyond the 2 m/s^2 the speed
# profile allows). Lateral acceleration: 4 m/s^2, the upper end of everyday driving (tyres hold ~8).
MAX_YAW_RATE_RAD_S = 1.0
MAX_LATERAL_ACCEL_M_S2 = 4.0
# The symptom of the on-the-spot turns: the heading changing by more than 8 deg in one radar scan
# (0.25 s) while the car moves less than 0.5 m (a turn of radius < 3.6 m).
SPIN_DEG, SPIN_M, SCAN_S = 8.0, 0.5, 0.25


@pytest.fixture(scope="module")
def worlds() -> dict[tuple[str, int], World]:
    return {(p, s): World.generate(p, s) for p in PRESETS for s in WORLD_SEEDS}


def _dead_end_route(world: World) -> tuple[list[int], int] | None:
    """Into the world's first dead end and out again (a -> b -> dead end -> b -> a) and the street
    of the dead end, or None where the town has no dead end."""
    roads = world.roads
    ends = np.flatnonzero(np.bincount(roads.edges.ravel(), minlength=len(roads.nodes)) == 1)
    if not len(ends):
        return None
    (edge, mid), = roads.neighbours(int(ends[0]))
    before = next(o for _, o in roads.neighbours(mid) if o != ends[0])
    return [before, mid, int(ends[0]), mid, before], edge


@pytest.fixture(scope="module")
def drives(worlds) -> list[tuple[str, DrivePlan]]:
    """(name, plan) of short map and query drives (300 m / 375 m) on several routes per world, and
    a drive into and out of a dead end where the town has one."""
    out = []
    for (preset, seed), world in worlds.items():
        for k in range(ROUTES_PER_WORLD):
            rng = drive_rngs(world, seed, 100 + k)
            route = map_route(world, 300.0, rng)
            for day, nodes, length in ((2 * k, route, 300.0), (2 * k + 1, query_route(world, route, rng), 375.0)):
                out.append((f"{preset} seed {seed} route {k} day {day}", plan_drive(world, nodes, day, seed, length)))
        dead_end = _dead_end_route(world)
        if dead_end is not None:
            out.append((f"{preset} seed {seed} dead end", plan_drive(world, dead_end[0], 0, seed, np.inf)))
    return out


def _heading_error_deg(traj) -> np.ndarray:
    """Angle (deg) between the heading and the direction of travel (reversed while reversing) at
    each 50 Hz step that moves more than 1 cm."""
    step = np.diff(traj.poses[:, :2], axis=0)
    moving = np.hypot(*step.T) > 0.01
    travel = np.arctan2(step[:, 1], step[:, 0]) + np.where(traj.twist[1:, 0] < 0, np.pi, 0.0)
    heading = traj.poses[:-1, 2] + wrap_angle(np.diff(traj.poses[:, 2])) / 2  # mid-step, across +-pi too
    err = wrap_angle(travel - heading)
    return np.degrees(np.abs(err[moving]))


@pytest.mark.heavy
def test_drives_stay_within_a_cars_limits(drives):
    assert len(drives) >= len(PRESETS) * len(WORLD_SEEDS) * ROUTES_PER_WORLD * 2
    reversing = 0
    for name, plan in drives:
        traj = plan.trajectory
        v, w = traj.twist[:, 0], traj.twist[:, 2]
        assert np.all(np.abs(w) <= np.abs(v) / MIN_TURN_RADIUS_M * 1.02 + 1e-3), name
        assert np.abs(w).max() <= MAX_YAW_RATE_RAD_S, name
        assert np.abs(v * w).max() <= MAX_LATERAL_ACCEL_M_S2, name
        t = np.arange(0.0, traj.duration_s, SCAN_S)
        poses, _ = traj.at(t)
        dyaw = np.degrees(np.abs(np.angle(np.exp(1j * np.diff(poses[:, 2])))))
        moved = np.hypot(*np.diff(poses[:, :2], axis=0).T)
        spins = t[1:][(dyaw > SPIN_DEG) & (moved < SPIN_M)]
        assert len(spins) == 0, f"{name}: turns on the spot at {spins} s"
        # The ground-truth heading is the car's: along the direction of travel, reversed when reversing.
        assert _heading_error_deg(traj).max() < 3.0, name
        reversing += bool((v < -0.1).any())
    assert reversing > 0  # the dead ends' three-point turns were checked too


@pytest.mark.heavy
def test_odometry_agrees_with_ground_truth(drives):
    """Relative motion over 1 s: wheel odometry against the truth, within the odometry's noise model
    (the old drives' on-the-spot turns, at up to 77 rad/s, put it 1-8 deg off)."""
    model = OdometryModel()
    for name, plan in drives:
        t, odo = plan.odometry[0], plan.odometry[1]
        truth, _ = plan.trajectory.at(t)
        k = int(round(1.0 / (t[1] - t[0])))
        starts = range(0, len(t) - k, k // 2)  # 1 s windows, every 0.5 s
        err = np.array([relative_motion(odo[i], odo[i + k]) - relative_motion(truth[i], truth[i + k]) for i in starts])
        dist = [math.hypot(*(truth[i + k, :2] - truth[i, :2])) for i in starts]
        rmse_t = rmse(np.hypot(err[:, 0], err[:, 1]))
        rmse_r = math.degrees(rmse(wrap_angle(err[:, 2])))
        # Scale error (4 sigma of its spread) of the distance driven, speed noise; yaw: white and bias.
        assert rmse_t <= 4 * model.scale_sigma * rmse(dist) + 0.05, name
        assert rmse_r <= 0.3, name


@pytest.mark.parametrize("lateral_m", [4.5, 6.0, 8.0, 2 * MIN_TURN_RADIUS_M + 1.0])
def test_turnaround_between_two_legs(lateral_m):
    """A leg east, then the way back west `lateral_m` to the left: a three-point turn at full lock
    (a half circle where the lanes are 2 R_min apart or more) that ends in the other lane heading
    back, goes no further than the first leg's end, and reverses with the body heading kept."""
    x = np.arange(0.0, 60.0, 0.5)
    legs = [np.stack([x, np.zeros_like(x)], 1), np.stack([x[::-1], np.full_like(x, lateral_m)], 1)]
    poses, kappa, direction, manoeuvre = drive_path(legs)
    assert np.abs(kappa).max() <= 1 / MIN_TURN_RADIUS_M + 1e-9
    assert poses[:, 0].max() <= x[-1] + 0.5
    turn = np.flatnonzero(manoeuvre)
    end = poses[turn[-1]]
    assert abs(math.remainder(end[2] - math.pi, 2 * math.pi)) < 1e-6 and abs(end[1] - lateral_m) < 1e-6
    assert (direction == -1).any() == (lateral_m < 2 * MIN_TURN_RADIUS_M)
    # Reversing, the car moves against its heading.
    back = np.flatnonzero(direction == -1)
    if len(back):
        step = poses[back] - poses[back - 1]
        assert np.all(step[:, 0] * np.cos(poses[back, 2]) + step[:, 1] * np.sin(poses[back, 2]) < 0)
    # The way back: in the other lane, heading west.
    assert abs(poses[-1, 1] - lateral_m) < 0.05 and abs(math.remainder(poses[-1, 2] - math.pi, 2 * math.pi)) < 0.01

    traj = trajectory(legs, np.random.default_rng(0))
    v = traj.twist[:, 0]
    assert abs(np.unwrap(traj.poses[:, 2])[-1] - np.unwrap(traj.poses[:, 2])[0] - math.pi) < 0.05
    assert v.max() > MANOEUVRE_SPEED_M_S and v.min() >= -MANOEUVRE_SPEED_M_S - 1e-6
    # Between driving forward and reversing the car stands still for the change of gear.
    moving = np.flatnonzero(np.abs(v) > 0.01)
    flips = np.flatnonzero(np.sign(v[moving[1:]]) != np.sign(v[moving[:-1]]))
    assert len(flips) == (2 if lateral_m < 2 * MIN_TURN_RADIUS_M else 0)
    assert np.all(traj.t[moving[flips + 1]] - traj.t[moving[flips]] >= GEAR_CHANGE_S - 0.05)  # 50 Hz samples
    assert ((v < -0.1).any()) == (lateral_m < 2 * MIN_TURN_RADIUS_M)


@pytest.mark.heavy
def test_dead_end_turnaround_stays_in_the_street(worlds, drives):
    """The three-point turns at the end of the dead ends keep base_link on the street: within half
    its width, less 0.5 m, of its centre line or of the end of the street."""
    plans = dict(drives)
    checked = 0
    for (preset, seed), world in worlds.items():
        dead_end = _dead_end_route(world)
        if dead_end is None:
            continue
        traj, street = plans[f"{preset} seed {seed} dead end"].trajectory, world.roads.polylines[dead_end[1]]
        fine = np.concatenate([np.linspace(a, b, 20) for a, b in zip(street[:-1], street[1:], strict=True)])
        near_end = np.hypot(*(traj.poses[:, :2] - world.roads.nodes[dead_end[0][2]]).T) < 30.0
        off_centre = cKDTree(fine).query(traj.poses[near_end, :2])[0]
        assert (traj.twist[near_end, 0] < -0.1).any(), (preset, seed)
        assert off_centre.max() < world.roads.widths_m[dead_end[1]] / 2 - 0.5, (preset, seed)
        checked += 1
    assert checked > 0
