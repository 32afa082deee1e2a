"""Drives through a world: routes on the road graph, time-parameterised trajectories, odometry.

Frames: trajectories are `base_link` in `map`; odometry is `base_link` in `odom` (which starts
at the first true pose). Times are seconds from the start of the drive.

One module, over 400 lines: routes, the bicycle-model path and its timing build on each other in one
chain (route -> lane line -> feasible path -> trajectory -> odometry); each step is a small
function.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from radar_lidar_loc.sim.world import World, world_rng

LANE_SIDE = -1.0  # drive on the right of the street's centre line
LINE_SPACING_M = 0.5  # point spacing of driving lines
CORNER_WINDOW_PTS = 41  # moving average over ~20 m of the street centre line rounds intersections
# The car: a kinematic bicycle model about base_link (the rear axle).
MIN_TURN_RADIUS_M = 5.5  # full lock; a mid-size car turns on a ~5-6 m radius
# Names the drive model; caches of simulated drives key on it (bump when drives change).
DRIVE_MODEL = "bicycle-v1"
MAX_CURVATURE_RATE_PER_M = 0.05  # 1/m per m driven: straight to full lock in ~3.6 m (steering takes time)
LOOKAHEAD_M = 6.0  # pure pursuit: the point of the lane line the car steers for
PATH_STEP_M = 0.25  # integration step of the bicycle model along its path
MANOEUVRE_SPEED_M_S = 1.5  # top speed in a turnaround, forward and reversing
GEAR_CHANGE_S = 1.0  # standstill at each change of direction in a turnaround


@dataclass
class Trajectory:
    """Densely sampled true motion: times (N,) s, poses (N, 3) map frame (yaw: the car's heading,
    also while it reverses), body twist (N, 3)."""

    t: np.ndarray
    poses: np.ndarray
    twist: np.ndarray  # vx (m/s, < 0 reversing), vy (0), wz (rad/s) in base_link

    @property
    def duration_s(self) -> float:
        return float(self.t[-1])

    @property
    def length_m(self) -> float:
        return float(np.hypot(*np.diff(self.poses[:, :2], axis=0).T).sum())

    def at(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Poses (M, 3) and twists (M, 3) interpolated at times `t_s` (clamped)."""
        t_s = np.atleast_1d(np.asarray(t_s, float))
        yaw = np.unwrap(self.poses[:, 2])
        poses = np.stack([np.interp(t_s, self.t, self.poses[:, 0]), np.interp(t_s, self.t, self.poses[:, 1]),
                          (np.interp(t_s, self.t, yaw) + np.pi) % (2 * np.pi) - np.pi], 1)
        tw = np.stack([np.interp(t_s, self.t, self.twist[:, k]) for k in range(3)], 1)
        return poses, tw


def _graph_matrix(world: World):
    roads = world.roads
    n = len(roads.nodes)
    lengths = roads.lengths_m
    e = roads.edges
    return coo_matrix((np.r_[lengths, lengths], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                      shape=(n, n)).tocsr()


def map_route(world: World, length_m: float, rng: np.random.Generator) -> list[int]:
    """A node sequence of at least `length_m`: a random walk preferring streets not yet driven."""
    roads = world.roads
    node = int(rng.integers(len(roads.nodes)))
    route, used, total = [node], set(), 0.0
    lengths = roads.lengths_m
    prev = -1
    while total < length_m:
        nb = roads.neighbours(node)
        fresh = [(e, o) for e, o in nb if e not in used and o != prev]
        options = fresh or [(e, o) for e, o in nb if o != prev] or nb
        e, o = options[int(rng.integers(len(options)))]
        used.add(e)
        total += lengths[e]
        prev, node = node, o
        route.append(node)
    return route


def query_route(world: World, route: list[int], rng: np.random.Generator, detour_prob: float = 0.25,
                max_detour_m: float = 300.0) -> list[int]:
    """The map route with detours: at some intersections the query turns into a street the map
    drive did not take and finds its way back to the route further on (places the map never saw).

    A detour is at most `max_detour_m` long (from the turn back onto the route): the query should
    revisit most of the map drive, as a second drive through the same town does; without the bound
    a sparse street graph sent some queries away from the map for half the drive (campus seed 1001:
    a 500 m detour, 40 % of the drive unmapped)."""
    roads = world.roads
    graph = _graph_matrix(world)
    out = [route[0]]
    i = 0
    route_edges = {frozenset((a, b)) for a, b in zip(route[:-1], route[1:], strict=True)}
    while i < len(route) - 1:
        node = route[i]
        if i + 3 < len(route) and rng.uniform() < detour_prob:
            side = [(e, o) for e, o in roads.neighbours(node)
                    if frozenset((node, o)) not in route_edges and o != route[i + 1]]
            if side:
                _, o = side[int(rng.integers(len(side)))]
                target = route[i + 3]
                dist, pred = dijkstra(graph, indices=o, return_predecessors=True)
                path = [target]
                while path[-1] != o and pred[path[-1]] >= 0:
                    path.append(int(pred[path[-1]]))
                if path[-1] == o and node not in path and graph[node, o] + dist[target] <= max_detour_m:
                    out += path[::-1]
                    i += 3
                    continue
        out.append(route[i + 1])
        i += 1
    return out


def _street_graph(world: World):
    """Symmetric CSR of street lengths (m) between intersections; parallel streets: the shortest."""
    roads = world.roads
    n = len(roads.nodes)
    best: dict[tuple[int, int], float] = {}
    for (a, b), length in zip(roads.edges, roads.lengths_m, strict=True):
        for key in ((int(a), int(b)), (int(b), int(a))):
            best[key] = min(best.get(key, np.inf), float(length))
    rows, cols = zip(*best.keys()) if best else ((), ())
    return coo_matrix((list(best.values()), (rows, cols)), shape=(n, n)).tocsr()


def _shortest_path(graph, a: int, b: int) -> list[int]:
    """Intersections from `a` to `b` (both included) along the shortest streets; [a] if a == b."""
    _, pred = dijkstra(graph, indices=a, return_predecessors=True)
    path = [b]
    while path[-1] != a and pred[path[-1]] >= 0:
        path.append(int(pred[path[-1]]))
    if path[-1] != a:
        raise ValueError(f"intersections {a} and {b} are not connected")
    return path[::-1]


def covering_route(world: World, rng: np.random.Generator, coverage: float = 1.0,
                   max_length_m: float = np.inf) -> list[int]:
    """A closed node sequence (first == last) that drives at least `coverage` (0..1] of the town's
    street length, as a mapping drive that covers the town does.

    At each intersection it takes a random street not yet driven; where none is left it drives the
    shortest way to the nearest intersection that still has one. The walk stops when the coverage
    is reached or it is `max_length_m` long (a small map for tests); the shortest way back to the
    start comes on top, so the sequence is a loop that can be driven again and again.
    """
    roads = world.roads
    n = len(roads.nodes)
    lengths = roads.lengths_m
    graph = _street_graph(world)
    nbrs = [roads.neighbours(k) for k in range(n)]
    start = node = int(rng.integers(n))
    route, used = [start], set()
    covered = walked = 0.0
    target = float(coverage) * float(lengths.sum())
    while covered < target - 1e-6 and walked < max_length_m:
        fresh = [(e, o) for e, o in nbrs[node] if e not in used]
        if fresh:
            e, o = fresh[int(rng.integers(len(fresh)))]
            used.add(e)
            covered += lengths[e]
            walked += lengths[e]
            route.append(o)
            node = o
            continue
        dist = dijkstra(graph, indices=node)
        todo = [k for k in range(n) if np.isfinite(dist[k]) and any(e not in used for e, _ in nbrs[k])]
        if not todo:
            break  # every street reachable from here is driven
        goal = min(todo, key=lambda k: dist[k])
        # Nodes on the way are nearer than the goal, so they have no street left: nothing new is driven.
        route += _shortest_path(graph, node, goal)[1:]
        walked += float(dist[goal])
        node = goal
    if node != start:
        route += _shortest_path(graph, node, start)[1:]
    return route


def loop_route(tour: list[int], length_m: float, rng: np.random.Generator, world: World) -> list[int]:
    """Another day's drive round a closed `tour` (first == last): from a random intersection of it,
    either way round, looped as often as needed to be at least `length_m` long."""
    if len(tour) < 3 or tour[0] != tour[-1]:
        raise ValueError("loop_route needs a closed tour of at least two streets (first node == last node)")
    graph = _street_graph(world)
    cycle = tour[:-1]
    k = int(rng.integers(len(cycle)))
    cycle = cycle[k:] + cycle[:k]
    if rng.uniform() < 0.5:
        cycle = [cycle[0]] + cycle[1:][::-1]
    one = cycle + [cycle[0]]
    loop_m = float(sum(graph[a, b] for a, b in zip(one[:-1], one[1:], strict=True)))
    laps = max(1, int(math.ceil(length_m / max(loop_m, 1e-6))))
    return cycle * laps + [cycle[0]]


def route_legs(world: World, nodes: list[int]) -> list[np.ndarray]:
    """The driving line of a node sequence, as the legs the car drives forward: each (P, 2) map-frame
    points 0.5 m apart in the right lane, corners rounded.

    A new leg starts where the route turns back on itself (a -> b -> a: a dead end, or the way back
    a covering or detour route takes); `trajectory` drives a turnaround between two legs."""
    if len(nodes) < 2:
        raise ValueError("a route needs at least two intersections")
    back = [i for i in range(1, len(nodes) - 1) if nodes[i - 1] == nodes[i + 1]]
    bounds = [0, *back, len(nodes) - 1]
    return [_lane_line(world, nodes[a:b + 1]) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


def route_polyline(world: World, nodes: list[int]) -> np.ndarray:
    """(P, 2) map-frame driving line of a node sequence: `route_legs` one after the other (0.5 m
    spacing within a leg; the turnarounds between legs are not in it)."""
    return np.concatenate(route_legs(world, nodes))


def _resample(line: np.ndarray, values: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """`line` (P, 2) resampled every LINE_SPACING_M along its length, with per-point `values` (P,)."""
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-6])
    s = np.concatenate([[0], np.cumsum(seg[seg > 1e-6])])
    line = line[keep]
    grid = np.arange(0, s[-1], LINE_SPACING_M)
    out = np.stack([np.interp(grid, s, line[:, 0]), np.interp(grid, s, line[:, 1])], 1)
    return out, (None if values is None else np.interp(grid, s, values[keep]))


def _moving_average(a: np.ndarray, k: int) -> np.ndarray:
    """Centred moving average of `k` samples along axis 0, the ends padded with the end values."""
    pad = np.concatenate([np.repeat(a[:1], k, 0), a, np.repeat(a[-1:], k, 0)])
    ker = np.ones(k) / k
    if a.ndim == 1:
        return np.convolve(pad, ker, "same")[k:-k]
    return np.stack([np.convolve(pad[:, j], ker, "same") for j in range(a.shape[1])], 1)[k:-k]


def _left_normals(line: np.ndarray) -> np.ndarray:
    """(P, 2) unit normals to the left of the direction of travel along `line` (P, 2)."""
    d = np.gradient(line, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    return np.stack([-d[:, 1], d[:, 0]], 1)


def _lane_line(world: World, nodes: list[int]) -> np.ndarray:
    """(P, 2) right-lane line of a node sequence that never turns back: street centre lines joined,
    corners rounded, then shifted a quarter of each street's width to the right."""
    roads = world.roads
    pts: list[np.ndarray] = []
    lane: list[np.ndarray] = []
    for a, b in zip(nodes[:-1], nodes[1:], strict=True):
        e = next(e for e, o in roads.neighbours(a) if o == b)
        poly = roads.polylines[e] if roads.edges[e, 0] == a else roads.polylines[e][::-1]
        poly = poly[1:] if pts else poly  # the intersection ends the previous street already
        pts.append(poly)
        lane.append(np.full(len(poly), roads.widths_m[e] / 4))
    centre, lane_m = _resample(np.concatenate(pts), np.concatenate(lane))
    assert lane_m is not None  # values were given
    # Round the corners on the centre line, then shift into the lane: shifting each street first
    # made the two lane lines cross at a right turn, a kink the heading spun round in.
    centre = _moving_average(centre, CORNER_WINDOW_PTS)
    lane_m = _moving_average(lane_m, CORNER_WINDOW_PTS)
    return _resample(centre + _left_normals(centre) * (LANE_SIDE * lane_m)[:, None])[0]


def offset_legs(legs: list[np.ndarray], offsets_m: np.ndarray, max_length_m: float = np.inf) -> list[np.ndarray]:
    """Shift the points of `legs` (each (P, 2), 0.5 m spacing) left by `offsets_m` (one value per
    point of all legs in order, m) and keep the first `max_length_m` of them (at least 2 m)."""
    n_keep = int(min(sum(len(leg) for leg in legs), max(4, max_length_m / LINE_SPACING_M)))
    out: list[np.ndarray] = []
    k = 0
    for leg in legs:
        n = min(len(leg), n_keep - k)
        if n < 4 and out:
            break  # a stub after a turnaround: the drive ends before it
        out.append((leg + _left_normals(leg) * offsets_m[k:k + len(leg), None])[:n])
        k += len(leg)
    return out


def follow_line(line: np.ndarray, start: np.ndarray, curvature: float = 0.0,
                stop_before_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Drive a kinematic bicycle model forward along `line` ((P, 2) map frame, m) from `start`
    (x, y, yaw: m, rad), steered by pure pursuit (a point LOOKAHEAD_M ahead on the line), until it
    is level with `stop_before_m` before the line's end.

    The path's curvature stays within 1 / MIN_TURN_RADIUS_M and changes by at most
    MAX_CURVATURE_RATE_PER_M per metre (`curvature`, 1/m, is where it starts), so the car cuts or
    widens a corner that is sharper than it can turn. -> poses (N, 3) every PATH_STEP_M, the
    first `start`; curvature (N,) 1/m (d yaw / d distance, positive turning left) of the step that
    reaches each pose (the first: `curvature`)."""
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    s = np.concatenate([[0], np.cumsum(seg)])
    tang = np.diff(line, axis=0) / np.maximum(seg, 1e-9)[:, None]
    tang = np.concatenate([tang, tang[-1:]])
    end_s = s[-1] - stop_before_m
    k_max, dk = 1.0 / MIN_TURN_RADIUS_M, MAX_CURVATURE_RATE_PER_M * PATH_STEP_M
    x, y, th = (float(v) for v in start)
    k = float(curvature)
    poses, ks = [(x, y, th)], [k]
    progress = 0.0
    for _ in range(int(2 * (s[-1] + 50.0) / PATH_STEP_M)):  # bound only: the car moves on along the line
        i0 = max(int(np.searchsorted(s, progress)) - 2, 0)
        win = line[i0:i0 + 40]
        j = i0 + int(np.argmin((win[:, 0] - x) ** 2 + (win[:, 1] - y) ** 2))
        along = s[j] + float(np.clip((x - line[j, 0]) * tang[j, 0] + (y - line[j, 1]) * tang[j, 1], -1.0, 1.0))
        progress = max(progress, along)
        if progress >= end_s:
            break
        sl = progress + LOOKAHEAD_M
        if sl <= s[-1]:
            px, py = np.interp(sl, s, line[:, 0]), np.interp(sl, s, line[:, 1])
        else:  # beyond the end: straight on
            px, py = line[-1] + tang[-1] * (sl - s[-1])
        dist = max(math.hypot(px - x, py - y), 1e-3)
        alpha = math.atan2(py - y, px - x) - th
        k = float(np.clip(np.clip(2.0 * math.sin(alpha) / dist, k - dk, k + dk), -k_max, k_max))
        x, y, th = _arc_step(x, y, th, k, PATH_STEP_M)
        poses.append((x, y, th))
        ks.append(k)
    return np.array(poses), np.array(ks)


def _arc_step(x: float, y: float, th: float, k: float, ds: float) -> tuple[float, float, float]:
    """Pose (m, m, rad) after `ds` m (negative: reversing) on an arc of curvature `k` (1/m)."""
    th1 = th + k * ds
    if abs(k) < 1e-9:
        return x + ds * math.cos(th), y + ds * math.sin(th), th1
    return x + (math.sin(th1) - math.sin(th)) / k, y - (math.cos(th1) - math.cos(th)) / k, th1


def _turnaround_arcs(lateral_m: float) -> list[tuple[int, float, float]]:
    """Arcs (direction +1 forward / -1 reversing, curvature 1/m, length m) that turn the car round to
    head back `lateral_m` to its side (positive: left), ending level with where they start.

    A U-turn (one half circle) where the lanes are 2 MIN_TURN_RADIUS_M apart or more; otherwise a
    three-point turn at full lock: forward towards the other lane by theta1, reversing with the
    wheels the other way by pi - 2 theta1, forward by theta1. Its sideways travel is
    2 R (1 - 2 cos theta1), which fixes theta1."""
    side = 1.0 if lateral_m >= 0 else -1.0
    d = max(abs(lateral_m), 0.5)
    r = MIN_TURN_RADIUS_M
    if d >= 2 * r:
        return [(1, side * 2 / d, math.pi * d / 2)]
    th1 = math.acos((1 - d / (2 * r)) / 2)
    return [(1, side / r, r * th1), (-1, -side / r, r * (math.pi - 2 * th1)), (1, side / r, r * th1)]


def _turnaround_reach(arcs: list[tuple[int, float, float]]) -> float:
    """How far (m) ahead of its start a turnaround of `arcs` goes (the first arc's forward reach)."""
    _, k, length = arcs[0]
    turn = abs(k) * length  # rad
    return (math.sin(turn) if turn < math.pi / 2 else 1.0) / abs(k)


def drive_path(legs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The car's path along `legs`: each leg followed by the bicycle model (`follow_line`), a
    turnaround (`_turnaround_arcs`) from one leg into the next, placed to reach no further than
    the first leg's end.

    -> poses (N, 3) map frame (x, y m; yaw rad: the car's heading, also while reversing),
    curvature (N,) 1/m and direction (N,) +1 / -1 of the step that reaches each pose, and
    manoeuvre (N,) bool: the step that reaches the pose is part of a turnaround."""
    first = legs[0]
    ahead = first[min(4, len(first) - 1)] - first[0]
    pose = np.array([first[0, 0], first[0, 1], math.atan2(ahead[1], ahead[0])])
    parts_p, parts_k, parts_d, parts_m = [pose[None]], [np.zeros(1)], [np.ones(1, int)], [np.zeros(1, bool)]
    k = 0.0
    for i, leg in enumerate(legs):
        arcs, reach = None, 0.0
        if i + 1 < len(legs):
            u = (leg[-1] - leg[-2]) / max(float(np.linalg.norm(leg[-1] - leg[-2])), 1e-9)
            w = legs[i + 1][0] - leg[-1]
            arcs = _turnaround_arcs(float(u[0] * w[1] - u[1] * w[0]))
            reach = _turnaround_reach(arcs)
        p, kk = follow_line(leg, pose, k, reach)
        parts_p.append(p[1:])
        parts_k.append(kk[1:])
        parts_d.append(np.ones(len(p) - 1, int))
        parts_m.append(np.zeros(len(p) - 1, bool))
        pose, k = p[-1], float(kk[-1])
        if arcs is None:
            continue
        # The turnaround from where the car is: its side offset to the next leg's lane.
        c, sn = math.cos(pose[2]), math.sin(pose[2])
        w = legs[i + 1][0] - pose[:2]
        x, y, th = (float(v) for v in pose)
        for direction, kc, length in _turnaround_arcs(c * w[1] - sn * w[0]):
            n = max(1, int(math.ceil(length / PATH_STEP_M)))
            for _ in range(n):
                x, y, th = _arc_step(x, y, th, kc, direction * length / n)
                parts_p.append(np.array([[x, y, th]]))
                parts_k.append(np.array([kc]))
                parts_d.append(np.array([direction]))
                parts_m.append(np.ones(1, bool))
        pose, k = np.array([x, y, th]), 0.0  # the wheels straightened as the car comes round
    return np.concatenate(parts_p), np.concatenate(parts_k), np.concatenate(parts_d), np.concatenate(parts_m)


def trajectory(legs: list[np.ndarray], rng: np.random.Generator, v_max: float = 10.0, a_lat: float = 2.0,
               accel: float = 1.2, decel: float = 2.0, stop_every_m: float = 250.0, rate_hz: float = 50.0) -> Trajectory:
    """Drive `legs` (`route_legs`, `offset_legs`) and time-parameterise the path: speed (m/s) within
    `v_max` with per-stretch variation, lateral acceleration within `a_lat` (m/s^2), `accel` /
    `decel` (m/s^2), random stops, turnarounds at MANOEUVRE_SPEED_M_S with a standstill at each
    change of direction.

    The path is the bicycle model's (`drive_path`), so the heading is the car's: the direction of
    travel forward, the body heading while reversing (vx < 0 then); |yaw rate| <= |vx| /
    MIN_TURN_RADIUS_M."""
    poses, kappa, direction, manoeuvre = drive_path(legs)
    seg = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    s = np.concatenate([[0], np.cumsum(seg)])
    n = len(s)
    # Target speed: per-stretch variation, curvature limit, stops.
    knots = np.arange(0, s[-1] + 100, 100.0)
    target = np.interp(s, knots, rng.uniform(0.6, 1.0, len(knots)) * v_max)
    v = np.minimum(target, np.sqrt(a_lat / np.maximum(np.abs(kappa), 1e-6)))
    v[manoeuvre] = np.minimum(v[manoeuvre], MANOEUVRE_SPEED_M_S)
    holds = []
    for st in np.arange(rng.uniform(50, stop_every_m), s[-1] - 30, stop_every_m * rng.uniform(0.6, 1.4)):
        i = int(np.searchsorted(s, st))
        v[i] = 0.0
        holds.append((i, rng.uniform(2.0, 8.0)))
    # Standstills of a turnaround: before it (the wheels go to full lock) and at each change of gear.
    begins = np.flatnonzero(~manoeuvre[:-1] & manoeuvre[1:])
    cusps = np.flatnonzero(direction[1:] != direction[:-1])
    v[begins] = 0.0
    v[cusps] = 0.0
    holds += [(int(i), GEAR_CHANGE_S) for i in cusps]
    v[0] = v[-1] = 0.0
    for i in range(1, n):  # acceleration limit
        v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + 2 * accel * seg[i - 1]))
    for i in range(n - 2, -1, -1):  # braking limit
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2 * decel * seg[i]))
    vm = np.maximum((v[:-1] + v[1:]) / 2, 0.05)
    t_at = np.concatenate([[0], np.cumsum(seg / vm)])
    # A hold is a second time knot at the same place: the car stands still for its duration.
    hold_at = np.zeros(n)
    for i, w in holds:
        hold_at[i] += w
    held = np.flatnonzero(hold_at > 0)
    t_knots = np.insert(t_at + np.concatenate([[0], np.cumsum(hold_at)[:-1]]), held + 1,
                        t_at[held] + np.cumsum(hold_at)[held])
    s_knots = np.insert(s, held + 1, s[held])
    t = np.arange(0, t_knots[-1], 1.0 / rate_hz)
    s_t = np.interp(t, t_knots, s_knots)
    x, y = np.interp(s_t, s, poses[:, 0]), np.interp(s_t, s, poses[:, 1])
    th = np.interp(s_t, s, poses[:, 2])
    # Forward speed from the arc length signed by the direction of travel (it turns at a cusp).
    signed = np.concatenate([[0], np.cumsum(seg * direction[1:])])
    vx = np.gradient(np.interp(s_t, s, signed), t)
    wz = np.gradient(th, t)
    out = np.stack([x, y, (th + np.pi) % (2 * np.pi) - np.pi], 1)
    return Trajectory(t, out, np.stack([vx, np.zeros_like(vx), wz], 1))


@dataclass
class OdometryModel:
    scale_sigma: float = 0.01  # wheel radius / calibration error (fraction), fixed per drive
    yaw_bias_sigma_rad_s: float = math.radians(0.02)  # gyro bias, fixed per drive
    speed_noise_m_s: float = 0.05  # white noise per sample
    yaw_rate_noise_rad_s: float = math.radians(0.3)


def simulate_odometry(traj: Trajectory, rng: np.random.Generator, model: OdometryModel = OdometryModel(),
                      rate_hz: float = 20.0):
    """Wheel odometry at `rate_hz`: (t (M,), poses (M, 3) in odom, twists (M, 3), pose covs (M, 3, 3),
    twist covs (M, 3, 3)). The covariance propagates the stated noise and the unknown scale and
    bias (their variances enter as per-step noise), so it grows like the real drift does."""
    t = np.arange(0.0, traj.duration_s, 1.0 / rate_hz)
    _, tw = traj.at(t)
    scale = 1.0 + rng.normal(0, model.scale_sigma)
    bias = rng.normal(0, model.yaw_bias_sigma_rad_s)
    v_m = tw[:, 0] * scale + rng.normal(0, model.speed_noise_m_s, len(t)) * (np.abs(tw[:, 0]) > 0.01)
    w_m = tw[:, 2] + bias + rng.normal(0, model.yaw_rate_noise_rad_s, len(t))
    dt = 1.0 / rate_hz
    poses = np.zeros((len(t), 3))
    covs = np.zeros((len(t), 3, 3))
    tcov = np.zeros((len(t), 3, 3))
    p = np.zeros(3)
    # Error state (x, y, yaw, scale error, yaw-rate bias): the constant scale and bias make the
    # covariance grow as the real drift does (linearly in heading, not as a random walk).
    c = np.diag([1e-6, 1e-6, 1e-8, model.scale_sigma ** 2, model.yaw_bias_sigma_rad_s ** 2])
    for k in range(len(t)):
        var_v = model.speed_noise_m_s ** 2 + (model.scale_sigma * v_m[k]) ** 2
        var_w = model.yaw_rate_noise_rad_s ** 2 + model.yaw_bias_sigma_rad_s ** 2
        tcov[k] = np.diag([var_v, 1e-4, var_w])
        if k > 0:
            th = p[2]
            ds = v_m[k - 1] * dt
            cs, sn = math.cos(th), math.sin(th)
            f = np.eye(5)
            f[0, 2], f[1, 2] = -ds * sn, ds * cs
            f[0, 3], f[1, 3] = -ds * cs, -ds * sn
            f[2, 4] = -dt
            g = np.zeros((5, 2))
            g[0, 0], g[1, 0], g[2, 1] = dt * cs, dt * sn, dt
            q = np.diag([model.speed_noise_m_s ** 2, model.yaw_rate_noise_rad_s ** 2])
            c = f @ c @ f.T + g @ q @ g.T
            p = np.array([p[0] + ds * cs, p[1] + ds * sn, p[2] + w_m[k - 1] * dt])
            p[2] = (p[2] + math.pi) % (2 * math.pi) - math.pi
        poses[k] = p
        covs[k] = c[:3, :3]
    twists = np.stack([v_m, np.zeros_like(v_m), w_m], 1)
    return t, poses, twists, covs, tcov


def drive_rngs(world: World, seed: int, day: int) -> np.random.Generator:
    return world_rng(seed, world.preset.name, f"drive-day-{day}")
