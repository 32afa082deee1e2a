"""Training samples on the fly, without bags: radar scans, lidar scans, lidar submaps, map windows.

Frames: poses are `base_link` in the `map` frame (REP-103, metres, radians). The radar and lidar
sit at the extrinsics `base_to_radar` / `base_to_lidar` (defaults as in the simulated sessions).

`map_window` is a faithful shortcut of what `rll build-map` makes from a mapping drive: cells are
occupied where a lidar driving every street would return points inside the height band. It is
the cells whose object interval overlaps the height band (the parked cars of the mapping day
included) that border free space connected to a street and lie within 60 m of one: what a lidar
on the street can see (`SampleGenerator.map_raster`). Facades facing streets and open yards are in
the map; building interiors and closed courtyards are not. Ray occlusion inside open space (a
facade hidden behind a parked car) is not modelled: the map is slightly fuller than a real drive's.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2, wrap_angle
from radar_lidar_loc.radar import PolarScan, RadarParams
from radar_lidar_loc.sim import materials as M
from radar_lidar_loc.sim.cars import Boxes, Traffic, parked_cars
from radar_lidar_loc.sim.lidar_model import LidarParams, simulate_lidar
from radar_lidar_loc.sim.presets import WorldPreset
from radar_lidar_loc.sim.radar_model import RadarGeometry, RadarModelParams, RadarRenderer, load_radar_model, radar_geometry
from radar_lidar_loc.sim.world import World

DEFAULT_BASE_TO_RADAR = Pose2(0.0, 0.0, 0.0)
DEFAULT_BASE_TO_LIDAR = Pose2(0.0, 0.0, 0.0)
MAP_VIEW_RANGE_M = 60.0
DEFAULT_HEIGHT_BAND_M = (0.3, 3.0)  # above the ground, as the map builder's default band


class SampleGenerator:
    """Sensor data of one world (preset, seed) at arbitrary poses.

    `day` picks the parked cars (0 = the mapping day, 1 = the query day, any int works); each
    radar/lidar call also places a few moving cars near the pose at random.
    """

    def __init__(self, preset: str | WorldPreset, seed: int, day: int = 0, radar_params: RadarParams = RadarParams(),
                 lidar_params: LidarParams | None = None, radar_model: RadarModelParams | None = None,
                 base_to_radar: Pose2 = DEFAULT_BASE_TO_RADAR, base_to_lidar: Pose2 = DEFAULT_BASE_TO_LIDAR,
                 world: World | None = None, height_band_m: tuple[float, float] = DEFAULT_HEIGHT_BAND_M) -> None:
        self.world = world if world is not None else World.generate(preset, seed)
        self.seed = int(seed)
        self.radar_params = radar_params
        self.lidar_params = lidar_params or LidarParams()
        self.radar_model = radar_model or load_radar_model()
        self.base_to_radar = base_to_radar
        self.base_to_lidar = base_to_lidar
        self.height_band_m = height_band_m
        self.rng = np.random.default_rng([self.seed, 7771])
        self.renderer = RadarRenderer(radar_params, self.radar_model, bank_seed=self.seed)
        self._days: dict[int, tuple[Boxes, Traffic]] = {}
        self.day = day
        self._map: np.ndarray | None = None

    # ------------------------------------------------------------------ cars
    def cars(self, day: int | None = None, t_s: float | None = None, near: Pose2 | None = None) -> Boxes:
        """Parked cars of `day` plus moving traffic at `t_s` (random time when None)."""
        d = self.day if day is None else int(day)
        if d not in self._days:
            self._days[d] = (parked_cars(self.world, d), Traffic(self.world, d))
        parked, traffic = self._days[d]
        t = float(self.rng.uniform(0, 3600)) if t_s is None else t_s
        boxes = Boxes.concat([parked, traffic.at(t)]) if len(traffic.edge) else parked
        if near is not None:
            boxes = boxes.near(near.x, near.y, 170.0)
        return boxes

    # ------------------------------------------------------------------ sensors
    def radar_scan(self, pose: Pose2, velocity: tuple[float, float, float] = (0.0, 0.0, 0.0),
                   stamp_us: int = 0, day: int | None = None, cars: Boxes | None = None,
                   rng: np.random.Generator | None = None) -> PolarScan:
        """Radar sweep whose middle azimuth is taken with base_link at map-frame `pose`.

        `velocity` (vx, vy, wz) of base_link in its own frame (m/s, m/s, rad/s) moves the sensor
        during the sweep. Returns a 400 x 3768 `PolarScan` (Oxford layout, stamps from `stamp_us`).
        """
        rng = rng or self.rng
        geom, radial = self.radar_scene(pose, velocity, day, cars)
        return self.renderer.render(geom, rng, stamp_us, radial)

    def radar_scene(self, pose: Pose2, velocity: tuple[float, float, float] = (0.0, 0.0, 0.0),
                    day: int | None = None, cars: Boxes | None = None) -> tuple[RadarGeometry, np.ndarray]:
        """Stages 1-3 of `radar_scan` (its arguments; before rendering): the sweep's
        `RadarGeometry` and the radial speed (m/s, per azimuth row) of static scene points seen
        from the moving radar, which the renderer turns into the Doppler range shift."""
        boxes = cars if cars is not None else self.cars(day, near=pose)
        radar_pose = pose @ self.base_to_radar
        vr = _velocity_in_child(velocity, self.base_to_radar)
        geom = radar_geometry(self.world, radar_pose, vr, boxes, self.radar_params, self.radar_model)
        enc = np.arange(self.radar_params.azimuths) * self.radar_params.encoder_size // self.radar_params.azimuths
        az = -enc * 2 * np.pi / self.radar_params.encoder_size
        return geom, -(vr[0] * np.cos(az) + vr[1] * np.sin(az))

    def lidar_scan(self, pose: Pose2, day: int | None = None, cars: Boxes | None = None,
                   rng: np.random.Generator | None = None) -> np.ndarray:
        """Lidar sweep with base_link at `pose` -> (N, 4) float32 x, y, z, intensity in the lidar frame."""
        rng = rng or self.rng
        boxes = cars if cars is not None else self.cars(day, near=pose)
        return simulate_lidar(self.world, pose @ self.base_to_lidar, boxes, self.lidar_params, rng)

    def lidar_submap(self, pose: Pose2, radius_m: float = 80.0, spacing_m: float = 5.0,
                     max_heading_change_rad: float = math.pi / 2, day: int | None = None,
                     voxel_m: float = 0.25) -> np.ndarray:
        """Lidar scans taken every `spacing_m` along the road through `pose` (both ways, up to
        `radius_m` away and `max_heading_change_rad` of heading change, like a mapping drive),
        accumulated -> (N, 3) float32 points in the base_link frame of `pose`, within `radius_m`,
        one point per `voxel_m` voxel.
        """
        poses = self.road_poses_near(pose, radius_m, spacing_m, max_heading_change_rad)
        boxes = self.cars(day, t_s=0.0, near=pose)
        inv = pose.inverse()
        chunks = []
        for p in poses:
            pts = self.lidar_scan(p, cars=boxes)
            to_base = inv @ p @ self.base_to_lidar
            xy = to_base.transform_points(pts[:, :2])
            chunks.append(np.column_stack([xy, pts[:, 2] + self.lidar_params.mount_height_m]))
        pts = np.concatenate(chunks).astype(np.float32)
        pts = pts[np.hypot(pts[:, 0], pts[:, 1]) <= radius_m]
        if voxel_m > 0 and len(pts):
            key = np.floor(pts / voxel_m).astype(np.int64)
            _, first = np.unique(key, axis=0, return_index=True)
            pts = pts[np.sort(first)]
        return pts

    def road_poses_near(self, pose: Pose2, radius_m: float, spacing_m: float,
                        max_heading_change_rad: float) -> list[Pose2]:
        """Poses along the road network through `pose`: follows the nearest street both ways,
        continuing straight-most through intersections, keeping the lateral offset of `pose`."""
        roads = self.world.roads
        e, s, lateral = self._locate(pose)
        seg_yaw = self._edge_yaw(e, s)
        forward = math.cos(wrap_angle(pose.yaw - seg_yaw)) >= 0
        lateral_vehicle = lateral if forward else -lateral  # left of the vehicle, metres
        out = [pose]
        for direction in (1, -1):
            travelled = 0.0
            cur_e, cur_s = e, s
            cur_fwd = forward if direction == 1 else not forward  # walking along the edge's direction
            while travelled < radius_m:
                length = roads.lengths_m[cur_e]
                nxt = cur_s + (spacing_m if cur_fwd else -spacing_m)
                if 0.0 <= nxt <= length:
                    cur_s = nxt
                else:
                    node = roads.edges[cur_e, 1] if cur_fwd else roads.edges[cur_e, 0]
                    here = self._edge_yaw(cur_e, cur_s) + (0.0 if cur_fwd else math.pi)
                    best, best_d = None, None
                    for e2, _ in roads.neighbours(int(node)):
                        if e2 == cur_e:
                            continue
                        fwd2 = bool(roads.edges[e2, 0] == node)
                        y2 = self._edge_yaw(e2, 0.0 if fwd2 else roads.lengths_m[e2]) + (0.0 if fwd2 else math.pi)
                        dd = abs(wrap_angle(y2 - here))
                        if best_d is None or dd < best_d:
                            best, best_d = (e2, fwd2), dd
                    if best is None:
                        break
                    cur_e, cur_fwd = best
                    cur_s = 0.0 if cur_fwd else roads.lengths_m[cur_e]
                travelled += spacing_m
                walk = self._edge_yaw(cur_e, cur_s) + (0.0 if cur_fwd else math.pi)
                heading = walk if direction == 1 else walk + math.pi
                p = self._point_on(cur_e, cur_s)
                q = Pose2(float(p[0] - math.sin(heading) * lateral_vehicle),
                          float(p[1] + math.cos(heading) * lateral_vehicle), float(wrap_angle(heading)))
                if abs(wrap_angle(q.yaw - pose.yaw)) > max_heading_change_rad or q.distance(pose) > radius_m:
                    break
                out.append(q)
        return out

    # ------------------------------------------------------------------ poses
    def random_road_pose(self, rng: np.random.Generator) -> Pose2:
        """A base_link pose in a driving lane (either direction), heading along the street +- 3 deg."""
        roads = self.world.roads
        lengths = roads.lengths_m
        e = int(rng.choice(len(lengths), p=lengths / lengths.sum()))
        s = float(rng.uniform(0.0, lengths[e]))
        p = self._point_on(e, s)
        yaw = self._edge_yaw(e, s)
        lane = roads.widths_m[e] / 4
        fwd = rng.uniform() < 0.5
        side = -1.0 if fwd else 1.0
        off = side * lane + rng.normal(0, 0.3)
        n = np.array([-math.sin(yaw), math.cos(yaw)])
        heading = yaw + (0.0 if fwd else math.pi) + rng.normal(0, math.radians(3.0))
        return Pose2(float(p[0] + n[0] * off), float(p[1] + n[1] * off), float(wrap_angle(heading)))

    # ------------------------------------------------------------------ map windows
    def map_window(self, pose: Pose2, size_px: int, resolution_m: float) -> np.ndarray:
        """(W, W) float32 occupancy in {0, 1} around base_link `pose` in the BEV convention
        (row 0 = forward, column 0 = left; pixel (r, c) is x = (c0 - r) * res, y = (c0 - c) * res
        with c0 = (W - 1) / 2). A pixel is 1 when any world cell under it is in the map.
        """
        return raster_window(self.map_raster(), self.world.resolution_m, pose, size_px, resolution_m)

    def map_raster(self) -> np.ndarray:
        """(H, W) uint8 in {0, 1} on the world grid: the cells a lidar mapping drive puts in the map.

        Cells whose object overlaps the height band (day-0 parked cars included) and that border
        free space connected to a street (so a lidar on the street can see them), within
        MAP_VIEW_RANGE_M of a street. Computed once per generator (about 2 s).
        """
        if self._map is None:
            w = self.world
            res = w.resolution_m
            band = w.occupied_mask(*self.height_band_m).astype(np.uint8)
            cars = self.cars(0, t_s=0.0)
            for k in range(len(cars)):
                rect = ((cars.x[k] / res - 0.5, cars.y[k] / res - 0.5),
                        (2 * cars.half_length[k] / res, 2 * cars.half_width[k] / res), math.degrees(cars.yaw[k]))
                cv2.fillConvexPoly(band, np.round(cv2.boxPoints(rect)).astype(np.int32), 1)
            n = band.shape[0]
            road = cv2.resize((w.ground_material == M.ASPHALT).astype(np.uint8), (n, n),
                              interpolation=cv2.INTER_NEAREST)
            free = (band == 0).astype(np.uint8)
            _, labels = cv2.connectedComponents(free, connectivity=4)
            good = np.zeros(labels.max() + 1, bool)
            good[np.unique(labels[(road > 0) & (free > 0)])] = True
            good[0] = False
            reach = good[labels].astype(np.uint8)
            del labels
            seen: np.ndarray = cv2.dilate(reach, np.ones((3, 3), np.uint8))
            near = cv2.distanceTransform((road == 0).astype(np.uint8), cv2.DIST_L2, 3) * res < MAP_VIEW_RANGE_M
            self._map = (band & seen & near.astype(np.uint8)).astype(np.uint8)
        return self._map

    # ------------------------------------------------------------------ road helpers
    def _locate(self, pose: Pose2) -> tuple[int, float, float]:
        """Nearest street to `pose`: (edge, arc length s along it, signed lateral offset, left +)."""
        best = (0, 0.0, 0.0, np.inf)
        q = np.array([pose.x, pose.y])
        for e, poly in enumerate(self.world.roads.polylines):
            a, b = poly[:-1], poly[1:]
            ab = b - a
            t = np.clip(((q - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0, 1)
            proj = a + t[:, None] * ab
            dist = np.hypot(*(q - proj).T)
            k = int(np.argmin(dist))
            if dist[k] < best[3]:
                seg_len = np.linalg.norm(ab, axis=1)
                s = float(seg_len[:k].sum() + t[k] * seg_len[k])
                cross = ab[k, 0] * (q - a[k])[1] - ab[k, 1] * (q - a[k])[0]
                best = (e, s, float(math.copysign(dist[k], cross)), float(dist[k]))
        return best[0], best[1], best[2]

    def _cum(self, e: int) -> np.ndarray:
        poly = self.world.roads.polylines[e]
        return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])

    def _point_on(self, e: int, s: float) -> np.ndarray:
        poly = self.world.roads.polylines[e]
        cum = self._cum(e)
        return np.array([np.interp(s, cum, poly[:, 0]), np.interp(s, cum, poly[:, 1])])

    def _edge_yaw(self, e: int, s: float) -> float:
        poly = self.world.roads.polylines[e]
        cum = self._cum(e)
        i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(poly) - 2))
        d = poly[i + 1] - poly[i]
        return math.atan2(d[1], d[0])


def raster_window(raster: np.ndarray, raster_res_m: float, pose: Pose2, size_px: int, resolution_m: float
                  ) -> np.ndarray:
    """(W, W) float32 in {0, 1}: a world-grid raster (cell (i, j) covers x in [j, j+1) * res,
    y in [i, i+1) * res of the world frame; non-zero = occupied) around the world-frame `pose`,
    in the BEV convention (row 0 = forward, column 0 = left; pixel (r, c) is x = (c0 - r) * res,
    y = (c0 - c) * res with c0 = (W - 1) / 2). A pixel is 1 when any raster cell under it is set.
    """
    if size_px <= 0 or resolution_m <= 0:
        raise BadInputError(f"map_window needs size_px > 0 and resolution_m > 0, got {size_px}, {resolution_m}")
    sub = max(1, int(math.ceil(resolution_m / raster_res_m - 1e-6)))
    n = size_px * sub
    fine_res = resolution_m / sub
    c0 = (n - 1) / 2.0
    rr, cc = np.meshgrid(np.arange(n, dtype=np.float64), np.arange(n, dtype=np.float64), indexing="ij")
    bx, by = (c0 - rr) * fine_res, (c0 - cc) * fine_res
    cy, sy = math.cos(pose.yaw), math.sin(pose.yaw)
    mx = pose.x + cy * bx - sy * by
    my = pose.y + sy * bx + cy * by
    occ = (cv2.remap(np.ascontiguousarray(raster, dtype=np.uint8), (mx / raster_res_m - 0.5).astype(np.float32),
                     (my / raster_res_m - 0.5).astype(np.float32), cv2.INTER_NEAREST,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0).astype(np.float32)
    if sub > 1:
        occ = occ.reshape(size_px, sub, size_px, sub).max(axis=(1, 3))
    return occ


def _velocity_in_child(velocity: tuple[float, float, float], extrinsic: Pose2) -> tuple[float, float, float]:
    """Twist of base_link (vx, vy, wz in base_link) expressed for a sensor mounted at `extrinsic`."""
    vx, vy, wz = velocity
    # Point velocity at the sensor's position, rotated into the sensor frame.
    px, py = vx - wz * extrinsic.y, vy + wz * extrinsic.x
    c, s = math.cos(extrinsic.yaw), math.sin(extrinsic.yaw)
    return (c * px + s * py, -s * px + c * py, wz)
