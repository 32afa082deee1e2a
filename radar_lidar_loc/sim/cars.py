"""Cars as oriented boxes: parked ones per drive day, moving traffic along the road graph.

Cars are not in the world rasters: each drive day has its own set, and sensors intersect the
boxes analytically (`sim.raycast.overlay_boxes`). Frames: map frame, metres, radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from radar_lidar_loc.sim.world import World, world_rng

CAR_LENGTH_M = (3.8, 5.0)
CAR_WIDTH_M = (1.7, 2.0)
CAR_HEIGHT_M = (1.4, 1.9)
CAR_CLEARANCE_M = 0.25


@dataclass
class Boxes:
    """(K,) arrays: centre x, y (m), yaw (rad), half length/width (m), height (m) above ground."""

    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    half_length: np.ndarray
    half_width: np.ndarray
    height: np.ndarray

    def __len__(self) -> int:
        return len(self.x)

    def select(self, mask: np.ndarray) -> Boxes:
        return Boxes(self.x[mask], self.y[mask], self.yaw[mask], self.half_length[mask], self.half_width[mask],
                     self.height[mask])

    def near(self, x: float, y: float, radius_m: float) -> Boxes:
        return self.select((self.x - x) ** 2 + (self.y - y) ** 2 < (radius_m + 3.0) ** 2)

    @staticmethod
    def concat(parts: list[Boxes]) -> Boxes:
        return Boxes(*[np.concatenate([getattr(p, f) for p in parts]) for f in
                       ("x", "y", "yaw", "half_length", "half_width", "height")])

    @staticmethod
    def empty() -> Boxes:
        z = np.zeros(0)
        return Boxes(z, z, z, z, z, z)


def _random_sizes(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return (rng.uniform(*CAR_LENGTH_M, n) / 2, rng.uniform(*CAR_WIDTH_M, n) / 2, rng.uniform(*CAR_HEIGHT_M, n))


def parked_cars(world: World, day: int) -> Boxes:
    """The parked cars of drive day `day`: a random subset of the world's kerb-side slots."""
    rng = world_rng(world.seed, world.preset.name, f"parked-day-{day}")
    slots = world.parking_slots
    occ = rng.uniform(size=len(slots)) < world.preset.parking.occupied_prob
    n = int(occ.sum())
    hl, hw, h = _random_sizes(rng, n)
    s = slots[occ]
    # Parked a little off the slot centre, a little skewed.
    along = rng.uniform(-0.6, 0.6, n)
    return Boxes(s[:, 0] + along * np.cos(s[:, 2]), s[:, 1] + along * np.sin(s[:, 2]),
                 s[:, 2] + rng.normal(0, 0.03, n) + np.pi * (rng.uniform(size=n) < 0.5), hl, hw, h)


class Traffic:
    """Moving cars of one day, each driving one street back and forth in its lane at constant speed."""

    def __init__(self, world: World, day: int) -> None:
        rng = world_rng(world.seed, world.preset.name, f"traffic-day-{day}")
        roads = world.roads
        lengths = roads.lengths_m
        n = int(world.preset.traffic.cars_per_km * lengths.sum() / 1000.0)
        self.edge = rng.choice(len(lengths), size=n, p=lengths / lengths.sum())
        self.s0 = rng.uniform(0, 1, n) * lengths[self.edge]
        self.speed = rng.uniform(5.0, 12.0, n)
        self.side = rng.choice([-1.0, 1.0], n)
        self.hl, self.hw, self.h = _random_sizes(rng, n)
        self.lane = roads.widths_m[self.edge] / 4
        self.roads = roads
        self.lengths = lengths
        self._cum = [np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
                     for p in roads.polylines]

    def at(self, t_s: float) -> Boxes:
        """Boxes of all moving cars at time `t_s` (seconds since the start of the drive)."""
        n = len(self.edge)
        if n == 0:
            return Boxes.empty()
        x, y, yaw = np.zeros(n), np.zeros(n), np.zeros(n)
        for k in range(n):
            e = self.edge[k]
            length = self.lengths[e]
            # Ping-pong along the street: the lane side flips with the direction of travel.
            u = (self.s0[k] + self.speed[k] * t_s) % (2 * length)
            forward = u < length
            s = u if forward else 2 * length - u
            cum, poly = self._cum[e], self.roads.polylines[e]
            i = min(np.searchsorted(cum, s, side="right") - 1, len(poly) - 2)
            d = poly[i + 1] - poly[i]
            d = d / max(np.linalg.norm(d), 1e-9)
            p = poly[i] + d * (s - cum[i])
            sign = -1.0 if forward else 1.0  # drive on the right of the direction of travel
            nrm = np.array([-d[1], d[0]])
            x[k], y[k] = p + sign * nrm * self.lane[k]
            yaw[k] = np.arctan2(d[1], d[0]) + (0.0 if forward else np.pi)
        return Boxes(x, y, yaw, self.hl, self.hw, self.h)
