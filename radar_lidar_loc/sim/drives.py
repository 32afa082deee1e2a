"""Drives through a world: routes on the road graph, time-parameterised trajectories, odometry.

Frames: trajectories are `base_link` in `map`; odometry is `base_link` in `odom` (which starts
at the first true pose). Times are seconds from the start of the drive.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from radar_lidar_loc.sim.world import World, world_rng

LANE_SIDE = -1.0  # drive on the right of the street's centre line


@dataclass
class Trajectory:
    """Densely sampled true motion: times (N,) s, poses (N, 3) map frame, body twist (N, 3)."""

    t: np.ndarray
    poses: np.ndarray
    twist: np.ndarray  # vx, vy (0), wz in base_link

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


def route_polyline(world: World, nodes: list[int]) -> np.ndarray:
    """(P, 2) driving line of a node sequence, in the right lane, corners rounded (~0.5 m spacing)."""
    roads = world.roads
    pts = []
    for a, b in zip(nodes[:-1], nodes[1:], strict=True):
        e = next(e for e, o in roads.neighbours(a) if o == b)
        poly = roads.polylines[e] if roads.edges[e, 0] == a else roads.polylines[e][::-1]
        d = np.gradient(poly, axis=0)
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        normal = np.stack([-d[:, 1], d[:, 0]], 1)
        pts.append(poly + normal * (LANE_SIDE * roads.widths_m[e] / 4))
    line = np.concatenate(pts)
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    s = np.concatenate([[0], np.cumsum(seg)])
    keep = np.concatenate([[True], seg > 1e-6])
    line, s = line[keep], s[keep]
    grid = np.arange(0, s[-1], 0.5)
    line = np.stack([np.interp(grid, s, line[:, 0]), np.interp(grid, s, line[:, 1])], 1)
    # Round the corners: a moving average over ~12 m turns intersections into arcs.
    k = 25
    pad = np.concatenate([np.repeat(line[:1], k, 0), line, np.repeat(line[-1:], k, 0)])
    ker = np.ones(k) / k
    line = np.stack([np.convolve(pad[:, 0], ker, "same"), np.convolve(pad[:, 1], ker, "same")], 1)[k:-k]
    return line


def offset_line(line: np.ndarray, offsets_m: np.ndarray, max_length_m: float = np.inf) -> np.ndarray:
    """Shift each point of a 0.5 m-spaced line left by `offsets_m` (P,) and cut it at `max_length_m`."""
    d = np.gradient(line, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    out = line + np.stack([-d[:, 1], d[:, 0]], 1) * offsets_m[:, None]
    n = int(min(len(out), max(4, max_length_m / 0.5)))
    return out[:n]


def trajectory(line: np.ndarray, rng: np.random.Generator, v_max: float = 10.0, a_lat: float = 2.0,
               accel: float = 1.2, decel: float = 2.0, stop_every_m: float = 250.0, rate_hz: float = 50.0) -> Trajectory:
    """Time-parameterise a driving line: speed limited by curvature, random stops and slow-downs."""
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    s = np.concatenate([[0], np.cumsum(seg)])
    yaw = np.unwrap(np.arctan2(*np.gradient(line, axis=0)[:, ::-1].T))
    kappa = np.abs(np.gradient(yaw) / np.maximum(np.gradient(s), 1e-6))
    kappa = np.convolve(kappa, np.ones(9) / 9, "same")
    # Target speed: per-stretch variation, curvature limit, stops.
    n = len(s)
    knots = np.arange(0, s[-1] + 100, 100.0)
    target = np.interp(s, knots, rng.uniform(0.6, 1.0, len(knots)) * v_max)
    v = np.minimum(target, np.sqrt(a_lat / np.maximum(kappa, 1e-6)))
    stops = []
    for st in np.arange(rng.uniform(50, stop_every_m), s[-1] - 30, stop_every_m * rng.uniform(0.6, 1.4)):
        i = int(np.searchsorted(s, st))
        v[i] = 0.0
        stops.append((i, rng.uniform(2.0, 8.0)))
    v[0] = v[-1] = 0.0
    for i in range(1, n):  # acceleration limit
        v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + 2 * accel * seg[i - 1]))
    for i in range(n - 2, -1, -1):  # braking limit
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2 * decel * seg[i]))
    vm = np.maximum((v[:-1] + v[1:]) / 2, 0.05)
    t_at = np.concatenate([[0], np.cumsum(seg / vm)])
    dwell = np.zeros(n)
    for i, w in stops:
        dwell[i:] += w
    t_at = t_at + dwell
    t = np.arange(0, t_at[-1], 1.0 / rate_hz)
    # Inverse: position along the line at each time (stops hold the position).
    s_t = np.interp(t, t_at, s)
    x, y = np.interp(s_t, s, line[:, 0]), np.interp(s_t, s, line[:, 1])
    th = np.interp(s_t, s, yaw)
    vx = np.gradient(s_t, t)
    wz = np.gradient(th, t)
    poses = np.stack([x, y, (th + np.pi) % (2 * np.pi) - np.pi], 1)
    return Trajectory(t, poses, np.stack([vx, np.zeros_like(vx), wz], 1))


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
