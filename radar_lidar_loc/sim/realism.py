"""The simulator's radar model on real geometry, compared with the real radar of the same place.

A session with real lidar, real radar and ground truth (e.g. `rll convert oxford` of the Oxford
sample) gives a co-registered pair. `LidarWorld.from_session` turns its lidar sweeps, placed at
the ground-truth poses, into a 2.5D `sim.world.World` (the simulator's own scene format);
`scan_scenes` runs the simulator's radar geometry (stages 1-3, `SampleGenerator.radar_scene`) on
it at the real radar poses and velocities; `render` runs the simulator's `RadarRenderer` (stage
4) on those scenes; `compare` measures what differs between the rendered and the real scans;
`measure` / `measure_models` do it all and return JSON-safe dicts (`scripts/sim_vs_real.py`).

Frames and units: the session's `map` frame (REP-103, metres, radians); the world raster is the
same frame shifted by `LidarWorld.origin` (the world spans [0, size_m]^2). Heights are metres
above the local ground. Radar intensities are the detector's 0..1 output (uint8 / 255).

Scene from lidar (what is assumed):
- Heights above the ground are measured along the session's fitted ground normal
  (`lidar.ground_normal`, as `rll build-map` does) from the lidar's mount height; the local ground
  (1 m cells) is the 10th percentile of the near-ground points, median-filtered and filled.
- An object cell (0.25 m) holds the interval [lowest, highest] of the points above
  `object_min_m`. Cells seen only above `canopy_min_m` are overhanging (canopies, awnings) when
  sweeps saw through below them, else they stand on the ground with their foot hidden from the
  lidar (a facade behind parked cars) and are extended down to it. The lidar has no material
  labels, so materials come from the interval alone: overhanging -> foliage; reaching above
  `building_min_m` -> building; below `low_max_m` -> kerb; in between (walls, parked cars,
  bikes, fences) -> wall. Ground: asphalt everywhere.
- Moving objects leave trails in accumulated lidar. A cell that sweeps saw through (their returns
  of that direction and height band lay further away) at least as often as they hit it is
  dynamic: it is left out of the static scene and painted in (as a car) only for the radar scans
  taken while a sweep hit it.
- The lidar sees up to `max_range_m` (and up to +10.7 deg of elevation): beyond that the rendered
  scan holds no scene; `compare` restricts most statistics to `stats_max_range_m`.

Statistics (each for the real and the rendered scans, same code):
- `intensity`: p50/p90/p99, zero fraction, azimuth texture, mean per range decile (`scan_stats`,
  the calibration's statistics), from the near ring to `stats_max_range_m`.
- `range_profile`: mean intensity per 2 m over the whole range; correlation real vs rendered.
- `object_returns`: per range band, the mean intensity where the lidar scene holds an object
  (how bright the same objects are at each range: range loss, near-range sensitivity, gain).
- `noise_floor`: per range band, the median over azimuths and bins (most azimuths of a range ring
  hold no target, so the median is the noise floor), the zero fraction, and the mean of the
  lowest 80 % of the values.
- `speckle`: in the far band, away from returns: the spread of non-zero values and the lag-1
  correlation along range and along azimuth (the grain of the speckle).
- `azimuth_blur`: isolated strong peaks; width across azimuth (degrees) where the return stays
  within 0.035 (about 3 dB at the calibrated span) and 0.11 (about 10 dB) of its peak.
- `radial_streaks`: the share of azimuth rows holding a saturating return, and how far such rows
  stand above the rest (the streaks along a strong target's azimuth).
- `behind_first_hit`: per azimuth the first strong return beyond the near ring; the mean excess
  over the noise floor 1-10 m behind it, and the share of azimuths with another strong return
  more than 2 m behind (multipath, partial occlusion, over/under the first object).
- `height_band`: BEV occupancy of the lidar in height bands (below, inside, above the map's band,
  and the dynamic cells) against the strongest BEV pixels of the scan: the share of radar returns
  on each band's cells, the share of each band's cells the radar shows, their correlation.
- `bev_correlation`: Pearson correlation of the rendered and the real tracking BEV
  (`tracking.bev.radar_bev`, the matcher's resolution and disc), per scan and mean: the headline.
- `gaps`: the headline distances of all that, as compared against the reference in the tests.

One module, over 400 lines: the scene from lidar, the rendering and the statistics of one
comparison, read together (the statistics are small functions over the same scan pairs).
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy import ndimage

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2, interpolate_poses
from radar_lidar_loc.radar import PolarScan, RadarParams
from radar_lidar_loc.sim import materials as M
from radar_lidar_loc.sim.cars import Boxes
from radar_lidar_loc.sim.presets import WorldPreset
from radar_lidar_loc.sim.radar_model import RadarGeometry, RadarModelParams, RadarRenderer, load_radar_model
from radar_lidar_loc.sim.samples import SampleGenerator, raster_window
from radar_lidar_loc.sim.world import GROUND_RES_M, HEIGHT_UNIT_M, RoadGraph, World
from radar_lidar_loc.tracking.bev import radar_bev
from radar_lidar_loc.tracking.map_agreement import map_agreement, strong_returns
from radar_lidar_loc.tracking.matcher import MatcherConfig

# Height bands (m above the ground) of the band analysis; "map" is `rll build-map`'s default
# (radar height -1.6 .. +1.1 m at a 1.9 m mount).
HEIGHT_BANDS = {"low": (0.2, 0.3), "map": (0.3, 3.0), "high": (3.0, 25.5)}
STRONG_QUANTILE = 0.9  # strongest 10% of a BEV's positive pixels: its returns, not its noise
BLUR_DROPS = {"3db": 0.035, "10db": 0.11}  # output units below the peak (~3 / ~10 dB at span 88 dB)


def scan_stats(intensities: np.ndarray) -> dict:
    """Intensity statistics of (N, A, B) or (A, B) polar scans (0..1): p50/p90/p99 of all bins,
    mean per range decile (`range_deciles`, near to far), the zero fraction, and `azimuth_cv`
    (how much the mean intensity varies between azimuths: structure against noise)."""
    x = np.asarray(intensities, dtype=np.float32)
    prof = x.reshape(-1, x.shape[-1]).mean(axis=0)
    return {"p50": float(np.percentile(x, 50)), "p90": float(np.percentile(x, 90)),
            "p99": float(np.percentile(x, 99)),
            "range_deciles": [float(c.mean()) for c in np.array_split(prof, 10)],
            "zero_fraction": float(np.mean(x == 0)),
            "azimuth_cv": float(np.std(x.reshape(-1, x.shape[-2], x.shape[-1]).mean(axis=2)) / max(float(x.mean()), 1e-6))}


def real_scan_stats(radar_dir: Path) -> dict:
    """`scan_stats` of every Oxford-layout radar PNG in `radar_dir`, whole range: the real side of
    the simulator's radar statistics (test_calibration, scripts/calibrate_radar.py)."""
    files = sorted(Path(radar_dir).glob("*.png"))
    if not files:
        raise BadInputError(f"no radar PNGs in {radar_dir}: give the radar/ folder of an Oxford-layout sequence")
    return scan_stats(np.stack([PolarScan.from_oxford_png(f).intensities for f in files]))


# ---------------------------------------------------------------------------------- lidar world
@dataclass
class LidarWorldConfig:
    """How lidar points become a 2.5D scene (metres; see the module docstring)."""

    resolution_m: float = 0.25  # object cells, as the simulated worlds
    min_range_m: float = 3.0  # drops the vehicle's own body
    max_range_m: float = 80.0  # HDL-32E returns beyond are sparse
    margin_m: float = 30.0  # world border around the points
    ground_candidate_m: float = 1.0  # points within this of the vehicle's ground plane may be ground
    object_min_m: float = 0.2  # above the local ground: an object (the ground's own spread is ~0.07 m)
    canopy_min_m: float = 2.0
    building_min_m: float = 3.0
    low_max_m: float = 0.5
    min_sweeps: int = 2  # a cell needs points from this many sweeps (single stray points dropped)
    dynamic_band_m: tuple[float, float] = (0.2, 3.0)  # where moving objects are looked for
    free_margin_m: float = 1.0  # a cell is seen through when the direction's return lies this much further
    azimuth_bins: int = 720  # sector width of the see-through test (0.5 deg)


@dataclass
class LidarWorld:
    """A `World` made from real lidar, with the dynamic cells kept apart.

    origin: map-frame (x, y) of the world's (0, 0). dyn_cell / dyn_stamp_ns / dyn_z_lo / dyn_z_hi:
    per (dynamic cell, sweep) that hit it: flat raster index, sweep stamp, height interval (dm).
    """

    world: World
    origin: np.ndarray
    dyn_cell: np.ndarray
    dyn_stamp_ns: np.ndarray
    dyn_z_lo: np.ndarray
    dyn_z_hi: np.ndarray
    report: dict = field(default_factory=dict)

    def to_world(self, pose: Pose2) -> Pose2:
        """A map-frame pose in the world raster's frame."""
        return Pose2(pose.x - float(self.origin[0]), pose.y - float(self.origin[1]), pose.yaw)

    def world_at(self, t0_ns: int, t1_ns: int) -> World:
        """The static world plus the dynamic cells hit by a sweep stamped in [t0_ns, t1_ns]."""
        sel = (self.dyn_stamp_ns >= t0_ns) & (self.dyn_stamp_ns <= t1_ns)
        if not sel.any():
            return self.world
        w = self.world
        z_lo, z_hi, mat = w.z_lo.copy(), w.z_hi.copy(), w.material.copy()
        cells = self.dyn_cell[sel]
        lo = np.full(z_lo.size, 255, np.int32)
        hi = np.zeros(z_hi.size, np.int32)
        np.minimum.at(lo, cells, self.dyn_z_lo[sel])
        np.maximum.at(hi, cells, self.dyn_z_hi[sel])
        u = np.unique(cells)
        z_lo.reshape(-1)[u] = lo[u]
        z_hi.reshape(-1)[u] = np.maximum(hi[u], lo[u] + 1)
        mat.reshape(-1)[u] = M.CAR
        return replace(w, z_lo=z_lo, z_hi=z_hi, material=mat)

    def band_raster(self, z_min_m: float, z_max_m: float, dynamic: bool = False) -> np.ndarray:
        """(H, W) uint8 in {0, 1}: static cells whose interval overlaps the band (m above ground),
        or, with `dynamic`, the cells where moving objects were seen (whatever their height)."""
        if dynamic:
            out = np.zeros(self.world.z_hi.size, np.uint8)
            out[self.dyn_cell] = 1
            return out.reshape(self.world.z_hi.shape)
        return self.world.occupied_mask(z_min_m, z_max_m).astype(np.uint8)

    @staticmethod
    def from_session(session, config: LidarWorldConfig | None = None, progress: bool = False) -> LidarWorld:
        """Build the scene from `session` (a `datasets.session.Session` with lidar and ground truth)."""
        from tqdm import tqdm

        from radar_lidar_loc.mapping.build import _ground_normal

        cfg = config or LidarWorldConfig()
        info = session.info
        lidar = info.lidar if isinstance(info.lidar, dict) else {}
        if lidar.get("mount_z_m") is None:
            raise BadInputError(f"session {session.path}: session.yaml lidar.mount_z_m (lidar height above ground) "
                                "is missing: convert the session with a current `rll convert`")
        mount = float(lidar["mount_z_m"])
        normal = _ground_normal(lidar.get("ground_normal"))
        xy_parts: list[np.ndarray] = []
        h_parts: list[np.ndarray] = []
        sweep_parts: list[np.ndarray] = []
        sensors: list[tuple[float, float]] = []
        stamps: list[int] = []
        frames = session.lidar_frames()
        for f in tqdm(frames, desc="lidar world", unit="sweep", disable=not progress):
            if f.gt is None:
                continue
            p = np.asarray(f.points[:, :3], dtype=np.float64)
            r2 = p[:, 0] ** 2 + p[:, 1] ** 2
            p = p[(r2 >= cfg.min_range_m ** 2) & (r2 < cfg.max_range_m ** 2) & np.isfinite(p).all(axis=1)]
            sensor = f.gt @ info.base_to_lidar
            xy_parts.append(sensor.transform_points(p[:, :2]))
            h_parts.append((p[:, 2] if normal is None else p @ normal) + mount)
            sweep_parts.append(np.full(len(p), len(stamps), np.int32))
            sensors.append((sensor.x, sensor.y))
            stamps.append(int(f.stamp_ns))
        if not stamps:
            raise BadInputError(f"session {session.path} has no lidar sweep with a ground-truth pose")
        xy, h, sweep = np.concatenate(xy_parts), np.concatenate(h_parts), np.concatenate(sweep_parts)
        sensors_xy = np.array(sensors)
        return _build(cfg, xy, h, sweep, sensors_xy, np.array(stamps, np.int64))


def _build(cfg: LidarWorldConfig, xy: np.ndarray, h: np.ndarray, sweep: np.ndarray, sensors_xy: np.ndarray,
           stamps: np.ndarray) -> LidarWorld:
    """The rasters from map-frame points `xy` (N, 2), heights `h` above the vehicle's ground
    plane (N,), their sweep index (N,), each sweep's sensor position (S, 2) and stamp (S,)."""
    res = cfg.resolution_m
    lo = np.floor((np.minimum(xy.min(axis=0), sensors_xy.min(axis=0)) - cfg.margin_m) / GROUND_RES_M) * GROUND_RES_M
    hi = np.maximum(xy.max(axis=0), sensors_xy.max(axis=0)) + cfg.margin_m
    size = float(np.ceil(max(float((hi - lo).max()), 100.0) / GROUND_RES_M) * GROUND_RES_M)
    n = int(round(size / res))
    ng = int(round(size / GROUND_RES_M))
    local = xy - lo

    # Ground: a low quantile of the near-ground points per 1 m cell, filled and smoothed.
    gi = np.clip((local / GROUND_RES_M).astype(np.int64), 0, ng - 1)
    gcell = gi[:, 1] * ng + gi[:, 0]
    cand = np.abs(h) < cfg.ground_candidate_m
    gc, gz = gcell[cand], h[cand]
    order = np.lexsort((gz, gc))
    gc, gz = gc[order], gz[order]
    cells, start, count = np.unique(gc, return_index=True, return_counts=True)
    ok = count >= 3
    ground: np.ndarray = np.full(ng * ng, np.nan)
    ground[cells[ok]] = gz[start[ok] + (count[ok] * 0.1).astype(np.int64)]
    ground = ground.reshape(ng, ng)
    known = ~np.isnan(ground)
    if not known.any():
        raise BadInputError("no ground returns in the lidar: cannot place the scene's heights")
    idx = ndimage.distance_transform_edt(~known, return_distances=False, return_indices=True)
    ground = ndimage.median_filter(ground[idx[0], idx[1]], size=5).astype(np.float32)
    height = h - ground.reshape(-1)[gcell]

    # Objects: per 0.25 m cell the height interval of the points above the ground.
    ci = np.clip((local / res).astype(np.int64), 0, n - 1)
    cell = ci[:, 1] * n + ci[:, 0]
    obj = height > cfg.object_min_m
    o_cell, o_h, o_sweep = cell[obj], height[obj], sweep[obj]
    # Sweeps per cell (distinct), and per (cell, sweep) the height interval.
    key = o_cell * len(stamps) + o_sweep
    ukey, inv = np.unique(key, return_inverse=True)
    k_lo = np.full(len(ukey), np.inf)
    k_hi = np.full(len(ukey), -np.inf)
    np.minimum.at(k_lo, inv, o_h)
    np.maximum.at(k_hi, inv, o_h)
    k_cell, k_sweep = ukey // len(stamps), (ukey % len(stamps)).astype(np.int64)
    hits = np.bincount(k_cell, minlength=n * n)
    seen_cells = np.flatnonzero(hits >= cfg.min_sweeps)

    c_lo = np.full(n * n, np.inf)
    c_hi = np.full(n * n, -np.inf)
    np.minimum.at(c_lo, k_cell, k_lo)
    np.maximum.at(c_hi, k_cell, k_hi)

    # Dynamic cells: with returns in the band where vehicles and people are, and seen through
    # (by sweeps whose returns of that direction and band lay further away) at least as often as hit.
    band_lo, band_hi = cfg.dynamic_band_m
    test = seen_cells[(c_hi[seen_cells] >= band_lo) & (c_lo[seen_cells] <= band_hi)]
    in_band = (o_h >= band_lo) & (o_h <= band_hi)
    free = _see_through_counts(cfg, test, lo, res, n, xy[obj][in_band], o_sweep[in_band], sensors_xy)
    dyn_cells = test[free >= np.maximum(hits[test], 2)]
    static_cells = np.setdiff1d(seen_cells, dyn_cells)
    # Objects seen only above canopy_min_m: overhanging (canopies, awnings) when sweeps saw through
    # below them, else standing on the ground with their lower part hidden from the lidar (a
    # facade behind parked cars): extended down to the ground.
    high = static_cells[c_lo[static_cells] >= cfg.canopy_min_m]
    below = (o_h > cfg.object_min_m) & (o_h < cfg.canopy_min_m)
    free_below = _see_through_counts(cfg, high, lo, res, n, xy[obj][below], o_sweep[below], sensors_xy)
    hidden = high[free_below < 2]
    c_lo[hidden] = 0.0

    z_lo = np.zeros(n * n, np.uint8)
    z_hi = np.zeros(n * n, np.uint8)
    lo_dm = np.clip(np.round(c_lo[static_cells] / HEIGHT_UNIT_M), 0, 254).astype(np.uint8)
    hi_dm = np.clip(np.round(c_hi[static_cells] / HEIGHT_UNIT_M), 1, 255).astype(np.uint8)
    z_lo[static_cells] = lo_dm
    z_hi[static_cells] = np.maximum(hi_dm, lo_dm + 1)
    mat = np.zeros(n * n, np.uint8)
    mat[static_cells] = _material(cfg, c_lo[static_cells], c_hi[static_cells])
    preset = WorldPreset(name="lidar", size_m=size, resolution_m=res)
    roads = RoadGraph(np.zeros((0, 2)), np.zeros((0, 2), np.int64), np.zeros(0), [])
    world = World(preset, 0, res, z_lo.reshape(n, n), z_hi.reshape(n, n), mat.reshape(n, n), ground,
                  np.full((ng, ng), M.ASPHALT, np.uint8), roads, np.zeros((0, 3)))
    sel = np.isin(k_cell, dyn_cells)
    counts = {name: int((mat[static_cells] == m).sum()) for name, m in
              (("building", M.BUILDING), ("wall", M.WALL), ("kerb", M.KERB), ("foliage", M.FOLIAGE))}
    report = {"sweeps": int(len(stamps)), "points": int(len(h)), "size_m": size,
              "static_cells": int(len(static_cells)), "dynamic_cells": int(len(dyn_cells)),
              "extended_to_ground_cells": int(len(hidden)),
              "cells_by_material": counts, "config": asdict(cfg)}
    return LidarWorld(world, lo.astype(np.float64), k_cell[sel], stamps[k_sweep[sel]],
                      np.clip(np.round(k_lo[sel] / HEIGHT_UNIT_M), 0, 254).astype(np.int32),
                      np.clip(np.round(k_hi[sel] / HEIGHT_UNIT_M), 1, 255).astype(np.int32), report)


def _material(cfg: LidarWorldConfig, lo_m: np.ndarray, hi_m: np.ndarray) -> np.ndarray:
    """Simulator material of cells with height interval [lo_m, hi_m] (geometry only: no labels)."""
    out = np.full(len(lo_m), M.WALL, np.uint8)
    out[hi_m >= cfg.building_min_m] = M.BUILDING
    out[hi_m < cfg.low_max_m] = M.KERB
    out[lo_m >= cfg.canopy_min_m] = M.FOLIAGE
    return out


def _see_through_counts(cfg: LidarWorldConfig, cells: np.ndarray, lo: np.ndarray, res: float, n: int,
                        band_xy: np.ndarray, band_sweep: np.ndarray, sensors_xy: np.ndarray) -> np.ndarray:
    """Per cell of `cells` (flat indices): how many sweeps looked through it, i.e. had their
    nearest return among `band_xy` (map-frame points of one height band, with their sweep
    index `band_sweep`) in the cell's direction more than `free_margin_m` beyond it."""
    a_n = cfg.azimuth_bins
    centres = np.column_stack([(cells % n + 0.5) * res, (cells // n + 0.5) * res]) + lo
    free = np.zeros(len(cells), np.int64)
    order = np.argsort(band_sweep, kind="stable")
    bounds = np.searchsorted(band_sweep[order], np.arange(len(sensors_xy) + 1))
    for s, (sx, sy) in enumerate(sensors_xy):
        pts = band_xy[order[bounds[s]:bounds[s + 1]]]
        nearest = np.full(a_n, np.inf)
        if len(pts):
            d = pts - (sx, sy)
            a = ((np.arctan2(d[:, 1], d[:, 0]) + math.pi) / (2 * math.pi) * a_n).astype(np.int64) % a_n
            np.minimum.at(nearest, a, np.hypot(d[:, 0], d[:, 1]))
        d = centres - (sx, sy)
        r = np.hypot(d[:, 0], d[:, 1])
        a = ((np.arctan2(d[:, 1], d[:, 0]) + math.pi) / (2 * math.pi) * a_n).astype(np.int64) % a_n
        # Only directions the sweep returned from count (no return: maybe too far, not free).
        free += (r < cfg.max_range_m) & np.isfinite(nearest[a]) & (nearest[a] > r + cfg.free_margin_m)
    return free


# ---------------------------------------------------------------------------------- rendering
@dataclass
class RealScene:
    """A real radar scan with the simulator's stages 1-3 (`RadarGeometry`, radial speed per
    azimuth, m/s) on the lidar world at its pose, ready to be rendered by any `RadarRenderer`.

    pose: base_link in `map`; velocity: (vx, vy, wz) of base_link in its own frame (m/s, rad/s)."""

    stamp_ns: int
    pose: Pose2
    velocity: tuple[float, float, float]
    real: PolarScan
    geometry: RadarGeometry
    radial_speed: np.ndarray


@dataclass
class ScanPair:
    """A real radar scan (`scene.real`) and the simulator's rendering of its scene."""

    scene: RealScene
    rendered: PolarScan

    @property
    def real(self) -> PolarScan:
        return self.scene.real

    @property
    def pose(self) -> Pose2:
        return self.scene.pose


def scan_scenes(session, lworld: LidarWorld, model: RadarModelParams | None = None,
                max_scans: int | None = None) -> list[RealScene]:
    """Stages 1-3 of the simulator's radar on `lworld` at every radar scan of `session` that has
    ground truth (at most `max_scans`). Velocity from the ground truth over the sweep (0.25 s);
    the scan's dynamic cells are those a lidar sweep hit during the radar sweep."""
    info = session.info
    params: RadarParams = info.radar
    gen = SampleGenerator(lworld.world.preset, 0, radar_params=params, radar_model=model or load_radar_model(),
                          base_to_radar=info.base_to_radar, base_to_lidar=info.base_to_lidar, world=lworld.world)
    gt_t, gt_p = session.ground_truth()
    period_ns = int(1e9 / params.rotation_hz)
    dt = period_ns * 1e-9
    out: list[RealScene] = []
    for frame in session.radar_frames():
        if max_scans is not None and len(out) >= max_scans:
            break
        if frame.gt is None:
            continue
        t = frame.stamp_ns
        ends = interpolate_poses((gt_t - gt_t[0]).astype(np.float64), gt_p,
                                 np.array([t - period_ns / 2, t + period_ns / 2], np.float64) - gt_t[0])
        step = Pose2.from_array(ends[0]).inverse() @ Pose2.from_array(ends[1])
        vel = (step.x / dt, step.y / dt, step.yaw / dt)
        gen.world = lworld.world_at(t - period_ns // 2, t + period_ns // 2)
        geom, radial = gen.radar_scene(lworld.to_world(frame.gt), vel, cars=Boxes.empty())
        out.append(RealScene(t, frame.gt, vel, frame.scan, geom, radial))
    if not out:
        raise BadInputError(f"session {session.path} has no radar scan with a ground-truth pose")
    return out


def render(scenes: list[RealScene], params: RadarParams, model: RadarModelParams, seed: int = 0) -> list[ScanPair]:
    """Stage 4 (`RadarRenderer`, parameters of `model`) of every scene; speckle seeded per scan
    from `seed`. Stages 1-3 stay those the scenes were made with."""
    renderer = RadarRenderer(params, model, bank_seed=seed)
    return [ScanPair(sc, renderer.render(sc.geometry, np.random.default_rng([seed, i]), sc.real.stamp_us,
                                         sc.radial_speed))
            for i, sc in enumerate(scenes)]


# ---------------------------------------------------------------------------------- statistics
@dataclass
class CompareConfig:
    """Ranges and thresholds of the statistics (metres, detector output units 0..1)."""

    stats_max_range_m: float = 60.0  # intensity statistics where the lidar scene is complete
    near_ring_m: float = 3.0  # the antenna's near-range ring: not a scene return
    profile_step_m: float = 2.0
    noise_bands_m: tuple[tuple[float, float], ...] = ((5.0, 20.0), (20.0, 60.0), (60.0, 100.0), (100.0, 160.0))
    speckle_band_m: tuple[float, float] = (100.0, 160.0)
    speckle_structure: float = 0.15  # a return, not noise (the noise floor's p99 is ~0.12)
    speckle_guard: tuple[int, int] = (2, 25)  # azimuths, bins kept clear around returns
    peak_min: float = 0.3  # strong point returns (the real scans' p99 is 0.29)
    peak_window: tuple[int, int] = (5, 25)  # isolated: the maximum over +-azimuths, +-bins
    strong: float = 0.25  # a "strong return" of the behind-first-hit analysis
    behind_m: tuple[float, float] = (1.0, 10.0)
    second_gap_m: float = 2.0
    band_tolerance_px: int = 1
    saturated: float = 0.5  # the real detector tops out at 136/255 = 0.53
    object_power: float = 0.05  # scene return power (backscatter x visible pattern) of an object sample
    object_bands_m: tuple[tuple[float, float], ...] = ((5.0, 10.0), (10.0, 20.0), (20.0, 30.0), (30.0, 45.0),
                                                       (45.0, 60.0))


def _ranges(scan: PolarScan) -> np.ndarray:
    return (np.arange(scan.intensities.shape[1]) + 0.5) * scan.range_resolution_m


def intensity_stats(scans: list[PolarScan], cfg: CompareConfig) -> dict:
    """`scan_stats` of the scans' bins from the near ring to `stats_max_range_m`."""
    r = _ranges(scans[0])
    keep = (r >= cfg.near_ring_m) & (r < cfg.stats_max_range_m)
    return scan_stats(np.stack([s.intensities[:, keep] for s in scans]))


def range_profile(scans: list[PolarScan], cfg: CompareConfig) -> np.ndarray:
    """Mean intensity per `profile_step_m` of range (near to far)."""
    prof = np.stack([s.intensities for s in scans]).mean(axis=(0, 1))
    k = max(1, int(round(cfg.profile_step_m / scans[0].range_resolution_m)))
    n = len(prof) // k
    return prof[: n * k].reshape(n, k).mean(axis=1)


def noise_floor(scans: list[PolarScan], cfg: CompareConfig) -> dict:
    """Per range band, over all azimuths and bins: the median intensity, the zero fraction and
    `low80_mean`, the mean of the lowest 80 % of the values."""
    res = scans[0].range_resolution_m
    out = {}
    for a, b in cfg.noise_bands_m:
        i0, i1 = int(np.ceil(a / res - 0.5)), int(np.ceil(b / res - 0.5))  # bins with centres in [a, b)
        # Intensities are uint8 levels / 255: the median from their histogram (fast, exact).
        hist = np.zeros(256, np.int64)
        for s in scans:
            hist += np.bincount((s.intensities[:, i0:i1] * np.float32(255.0) + np.float32(0.5)).astype(np.uint8).ravel(),
                                minlength=256)
        cum = np.cumsum(hist)
        n = max(int(cum[-1]), 1)
        median = int(np.searchsorted(cum, (n + 1) / 2)) / 255.0
        # Mean of the lowest 80% of the bins: the floor's level without the returns, and smooth
        # in the model's parameters (the median jumps between the detector's sparse low levels).
        k = int(np.searchsorted(cum, 0.8 * n))
        low = hist[: k + 1].astype(np.float64)
        low[k] -= cum[k] - 0.8 * n
        out[f"{a:g}-{b:g}m"] = {"median": median, "zero_fraction": float(hist[0] / n),
                                "low80_mean": float((low * np.arange(k + 1)).sum() / (0.8 * n) / 255.0)}
    return out


def speckle(scans: list[PolarScan], cfg: CompareConfig) -> dict:
    """Noise-dominated far band, away from returns (bins within `speckle_guard` of a value of at
    least `speckle_structure` left out): mean and spread (std) of the non-zero values, and the
    lag-1 correlation of the intensities along range and along azimuth (the speckle's grain)."""
    r = _ranges(scans[0])
    band = (r >= cfg.speckle_band_m[0]) & (r < cfg.speckle_band_m[1])
    ga, gr = cfg.speckle_guard
    nz, c_r, c_a = [], [], []
    for s in scans:
        v = s.intensities[:, band].astype(np.float64)
        quiet = ndimage.maximum_filter((v >= cfg.speckle_structure).astype(np.uint8), size=(2 * ga + 1, 2 * gr + 1)) == 0
        nz.append(v[quiet & (v > 0)])
        d = v - np.median(v, axis=0, keepdims=True)  # the ring's level (range trend) is not speckle
        c_r.append(_corr(d[:, :-1][quiet[:, :-1] & quiet[:, 1:]], d[:, 1:][quiet[:, :-1] & quiet[:, 1:]]))
        nxt = np.roll(quiet, -1, axis=0)
        c_a.append(_corr(d[quiet & nxt], np.roll(d, -1, axis=0)[quiet & nxt]))
    v = np.concatenate(nz)
    return {"nonzero_mean": float(v.mean()) if len(v) else 0.0, "nonzero_std": float(v.std()) if len(v) else 0.0,
            "range_lag1_corr": float(np.mean(c_r)), "azimuth_lag1_corr": float(np.mean(c_a))}


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation of two equally shaped arrays (0 when either is constant)."""
    a, b = np.ravel(a) - np.mean(a), np.ravel(b) - np.mean(b)
    den = math.sqrt(float((a * a).sum()) * float((b * b).sum()))
    return float((a * b).sum() / den) if den > 0 else 0.0


def azimuth_blur(scans: list[PolarScan], cfg: CompareConfig) -> dict:
    """Isolated strong peaks (local maxima over `peak_window`, at least `peak_min`, beyond the
    near ring, within `stats_max_range_m`): median width across azimuth (degrees) at each of
    `BLUR_DROPS` below the peak (value at the peak's range, best of +-2 bins, per azimuth row)."""
    widths: dict[str, list[float]] = {k: [] for k in BLUR_DROPS}
    n_peaks = 0
    wa, wr = cfg.peak_window
    for s in scans:
        # Only the bins up to the statistics' range (and the window beyond) matter.
        x = s.intensities[:, : int(cfg.stats_max_range_m / s.range_resolution_m) + wr + 1]
        a_n = x.shape[0]
        step_deg = 360.0 / a_n
        r = _ranges(s)[: x.shape[1]]
        pad = np.concatenate([x[-wa:], x, x[:wa]])  # azimuth wraps around
        local = ndimage.maximum_filter(pad, size=(2 * wa + 1, 2 * wr + 1))[wa:-wa]
        valid = (r >= cfg.near_ring_m) & (r < cfg.stats_max_range_m)
        rows, cols = np.nonzero((x >= cfg.peak_min) & (x == local) & valid[None, :])
        n_peaks += len(rows)
        # Column-wise maximum over +-2 bins tolerates a slightly oblique target.
        colmax = ndimage.maximum_filter1d(x, size=5, axis=1)
        span = wa * 4
        for a, c in zip(rows, cols, strict=True):
            line = colmax[(a + np.arange(-span, span + 1)) % a_n, c]
            for k, drop in BLUR_DROPS.items():
                widths[k].append(_width(line, span, x[a, c] - drop) * step_deg)
    out: dict[str, float] = {"peaks": n_peaks}
    for k, w in widths.items():
        out[f"width_{k}_deg"] = float(np.median(w)) if w else float("nan")
    return out


def _width(line: np.ndarray, mid: int, level: float) -> float:
    """Width (samples, fractional) of the run of `line` around index `mid` that stays at or above
    `level`, its ends placed by linear interpolation to where the line crosses `level`."""
    lo = mid
    while lo > 0 and line[lo - 1] >= level:
        lo -= 1
    hi = mid
    while hi < len(line) - 1 and line[hi + 1] >= level:
        hi += 1
    width = float(hi - lo)
    for inside, outside in ((lo, lo - 1), (hi, hi + 1)):
        if 0 <= outside < len(line):
            a, b = line[inside], line[outside]
            width += (a - level) / (a - b) if a > b else 0.5
    return width


def behind_first_hit(scans: list[PolarScan], cfg: CompareConfig) -> dict:
    """Per azimuth: the first return of at least `strong` beyond the near ring; the mean excess
    over the ring median 1-10 m behind it, and the share with another strong return more than
    `second_gap_m` behind (multipath, returns through or over the first object)."""
    excess, second, hits, total = [], 0, 0, 0
    for s in scans:
        x = s.intensities
        r = _ranges(s)
        res = s.range_resolution_m
        floor = np.median(x, axis=0)
        strong = (x >= cfg.strong) & (r >= cfg.near_ring_m)[None, :] & (r < cfg.stats_max_range_m)[None, :]
        has = strong.any(axis=1)
        first = np.where(has, strong.argmax(axis=1), -1)
        total += x.shape[0]
        hits += int(has.sum())
        b0, b1 = int(cfg.behind_m[0] / res), int(cfg.behind_m[1] / res)
        gap = int(cfg.second_gap_m / res)
        for a in np.flatnonzero(has):
            k = first[a]
            seg = slice(k + b0, min(k + b1, x.shape[1]))
            if seg.start < seg.stop:
                excess.append(float((x[a, seg] - floor[seg]).mean()))
            second += bool(strong[a, k + gap:].any())
    return {"azimuths_with_hit": hits / max(total, 1),
            "excess_behind_mean": float(np.mean(excess)) if excess else 0.0,
            "second_hit_fraction": second / max(hits, 1)}


def radial_streaks(scans: list[PolarScan], cfg: CompareConfig) -> dict:
    """Strong returns and the streaks along their azimuth (phase noise, saturation): the share of
    azimuth rows whose maximum (near ring to `stats_max_range_m`) reaches `saturated`, and the
    streak contrast: the rows' lower quartile of intensity over 5 m to `stats_max_range_m` above
    the range ring's median, mean over those rows minus mean over the rows without a strong return."""
    res = scans[0].range_resolution_m
    i0, i1, i_ring = int(5.0 / res), int(cfg.stats_max_range_m / res), int(cfg.near_ring_m / res)
    sat, contrast = [], []
    for s in scans:
        x = s.intensities[:, i0:i1]
        excess = np.percentile(x - np.median(x, axis=0), 25, axis=1)
        top = s.intensities[:, i_ring:i1].max(axis=1)
        strong, quiet = top >= cfg.saturated, top < cfg.peak_min
        sat.append(float(strong.mean()))
        if strong.any() and quiet.any():
            contrast.append(float(excess[strong].mean() - excess[quiet].mean()))
    return {"saturated_rows": float(np.mean(sat)), "streak_contrast": float(np.mean(contrast)) if contrast else 0.0}


def object_returns(pairs: list[ScanPair], cfg: CompareConfig) -> dict:
    """Per range band: the mean intensity, real and rendered, over the range samples where the
    lidar scene holds an object (the scene's return power before rendering at least
    `object_power`; each sample is the mean of its fine bins, the best of +-1 sample). How bright
    the same objects are at each range: the range loss and the gain, without the noise floor and
    without the returns the lidar never saw."""
    acc: dict[str, dict[str, list[np.ndarray]]] = {f"{a:g}-{b:g}m": {"real": [], "rendered": []}
                                                   for a, b in cfg.object_bands_m}
    for p in pairs:
        g = p.scene.geometry
        a_n, s_n = g.power.shape
        k = max(1, int(round((g.ranges_m[1] - g.ranges_m[0]) / p.real.range_resolution_m))) if s_n > 1 else 1
        # Rendered rows are the simulator's encoder grid; the real rows nearest in azimuth.
        enc_sim = (np.arange(a_n) * p.real.encoder_size // a_n).astype(np.int64)
        d = (p.real.encoder_values.astype(np.int64)[None, :] - enc_sim[:, None]) % p.real.encoder_size
        d = np.minimum(d, p.real.encoder_size - d)
        real_rows = d.argmin(axis=1)
        mask = g.power >= cfg.object_power
        for which, x in (("real", p.real.intensities[real_rows]), ("rendered", p.rendered.intensities)):
            n = min(s_n, x.shape[1] // k)
            coarse = x[:, : n * k].reshape(a_n, n, k).mean(axis=2)
            best = ndimage.maximum_filter1d(coarse, size=3, axis=1)
            for (a, b), key in zip(cfg.object_bands_m, acc, strict=True):
                sel = mask[:, :n] & ((g.ranges_m[:n] >= a) & (g.ranges_m[:n] < b))[None, :]
                acc[key][which].append(best[sel])
    out = {}
    for key, d in acc.items():
        r, s = np.concatenate(d["real"]), np.concatenate(d["rendered"])
        out[key] = {"samples": int(len(r)), "real": float(r.mean()) if len(r) else float("nan"),
                    "rendered": float(s.mean()) if len(s) else float("nan")}
    return out


def bev_correlation(a: np.ndarray, b: np.ndarray, disc_px: int) -> float:
    """Pearson correlation of two (W, W) BEVs inside the centred disc of radius `disc_px`."""
    w = a.shape[0]
    c = (w - 1) / 2.0
    yy, xx = np.mgrid[0:w, 0:w]
    disc = (yy - c) ** 2 + (xx - c) ** 2 <= disc_px ** 2
    return _corr(a[disc], b[disc])


def height_band(pairs: list[ScanPair], lworld: LidarWorld, mcfg: MatcherConfig, cfg: CompareConfig) -> dict:
    """Lidar height bands against the radar's strongest BEV returns (real and rendered), inside
    the matcher's disc: `radar_on_band` = share of the strong radar pixels within
    `band_tolerance_px` of a band cell, `band_seen` = share of band pixels near a strong radar
    pixel, `bev_correlation` of the radar BEV with the band's occupancy."""
    w, res, disc = mcfg.radar_px, mcfg.resolution_m, mcfg.disc_radius_px
    c = (w - 1) / 2.0
    yy, xx = np.mgrid[0:w, 0:w]
    in_disc = (yy - c) ** 2 + (xx - c) ** 2 <= disc ** 2
    rasters = {name: lworld.band_raster(*b) for name, b in HEIGHT_BANDS.items()}
    rasters["dynamic"] = lworld.band_raster(0.0, 0.0, dynamic=True)
    out: dict = {}
    for name, raster in rasters.items():
        acc: dict[str, dict[str, list[float]]] = {
            "real": {"radar_on_band": [], "band_seen": [], "bev_correlation": []},
            "rendered": {"radar_on_band": [], "band_seen": [], "bev_correlation": []}}
        for p in pairs:
            radar_pose = lworld.to_world(p.pose)
            win = raster_window(raster, lworld.world.resolution_m, radar_pose, w, res) * in_disc
            for which, scan in (("real", p.real), ("rendered", p.rendered)):
                bev = radar_bev(scan, res, w)
                strong = strong_returns(bev, STRONG_QUANTILE) & in_disc
                tol = cfg.band_tolerance_px
                acc[which]["radar_on_band"].append(map_agreement(strong, win, tol))
                acc[which]["band_seen"].append(map_agreement(win > 0, strong.astype(np.float32), tol))
                acc[which]["bev_correlation"].append(bev_correlation(bev, win, disc))
        out[name] = {which: {k: float(np.mean(v)) for k, v in d.items()} for which, d in acc.items()}
        out[name]["band_m"] = list(HEIGHT_BANDS.get(name, (None, None)))
    return out


STATISTICS = ("intensity", "noise_floor", "speckle", "azimuth_blur", "behind_first_hit", "radial_streaks")


def compare(pairs: list[ScanPair], lworld: LidarWorld | None = None, cfg: CompareConfig | None = None,
            matcher: MatcherConfig | None = None, statistics: tuple[str, ...] = STATISTICS,
            real_cache: dict | None = None) -> dict:
    """The statistics of the real and the rendered scans of `pairs` (see the module docstring):
    `statistics` (of STATISTICS), the range profile and the BEV correlation, and with `lworld` the
    height bands. `real_cache`: a dict kept by the caller across calls on the same real scans
    (a fit), so their statistics are computed once."""
    cfg = cfg or CompareConfig()
    mcfg = matcher or MatcherConfig()
    real = [p.real for p in pairs]
    ren = [p.rendered for p in pairs]
    cache = real_cache if real_cache is not None else {}
    fns = {"intensity": intensity_stats, "noise_floor": noise_floor, "speckle": speckle, "azimuth_blur": azimuth_blur,
           "behind_first_hit": behind_first_hit, "radial_streaks": radial_streaks}
    out: dict = {}
    for name in statistics:
        if name not in cache:
            cache[name] = fns[name](real, cfg)
        out[name] = {"real": cache[name], "rendered": fns[name](ren, cfg)}
    out["object_returns"] = object_returns(pairs, cfg)
    if "profile" not in cache:
        cache["profile"] = range_profile(real, cfg)
        cache["bev"] = [radar_bev(p.real, mcfg.resolution_m, mcfg.radar_px) for p in pairs]
    pr, pn = cache["profile"], range_profile(ren, cfg)
    near = (np.arange(len(pr)) + 0.5) * cfg.profile_step_m < cfg.stats_max_range_m
    out["range_profile"] = {"step_m": cfg.profile_step_m, "real": [round(float(v), 5) for v in pr],
                            "rendered": [round(float(v), 5) for v in pn],
                            "correlation": _corr(pr, pn),
                            "correlation_within_stats_range": _corr(pr[near], pn[near]),
                            "log_ratio_rms_within_stats_range": float(np.sqrt(np.mean(
                                np.log(np.maximum(pn[near], 1e-4) / np.maximum(pr[near], 1e-4)) ** 2)))}
    per_scan = [bev_correlation(radar_bev(p.rendered, mcfg.resolution_m, mcfg.radar_px), real_bev, mcfg.disc_radius_px)
                for p, real_bev in zip(pairs, cache["bev"], strict=True)]
    out["bev_correlation"] = {"per_scan": [round(v, 4) for v in per_scan], "mean": float(np.mean(per_scan)),
                              "resolution_m": mcfg.resolution_m, "width_px": mcfg.radar_px,
                              "disc_radius_px": mcfg.disc_radius_px}
    if lworld is not None:
        out["height_band"] = height_band(pairs, lworld, mcfg, cfg)
    out["config"] = asdict(cfg)
    return out


@contextmanager
def real_session(path: str | Path) -> Iterator[Path]:
    """A session folder for `path`: `path` itself when it is a session (holds session.yaml), else
    `path` read as an Oxford Radar RobotCar sequence folder (radar/, velodyne_left/, gt/,
    extrinsics/) and converted by `datasets.oxford.convert` into a temporary folder that is
    removed on exit (so licensed data is never copied anywhere lasting)."""
    p = Path(path)
    if (p / "session.yaml").is_file():
        yield p
        return
    if not (p / "radar").is_dir():
        raise BadInputError(f"{p} is neither a session (session.yaml) nor an Oxford sequence folder (radar/)")
    from radar_lidar_loc.datasets.oxford import convert

    with tempfile.TemporaryDirectory(prefix="rll-realism-") as tmp:
        out = Path(tmp) / "session"
        convert(p, out, progress=False)
        yield out


def measure_models(data: str | Path, models: dict[str, RadarModelParams], seed: int = 0,
                   world_config: LidarWorldConfig | None = None, compare_config: CompareConfig | None = None,
                   progress: bool = False) -> tuple[dict[str, dict], dict[str, list[ScanPair]], LidarWorld]:
    """Scene from the lidar of `data` (a session, or an Oxford sequence folder: `real_session`),
    made once; per model name the simulator's radar rendered at the real radar poses, `compare`d
    with the real scans, with its `gaps` and the model's parameters: (results, pairs, world)."""
    from radar_lidar_loc.datasets.session import TOPIC_GT, TOPIC_LIDAR, TOPIC_RADAR, Session

    results: dict[str, dict] = {}
    pairs_of: dict[str, list[ScanPair]] = {}
    with real_session(data) as path, Session(path, require=[TOPIC_LIDAR, TOPIC_GT, TOPIC_RADAR]) as session:
        lworld = LidarWorld.from_session(session, world_config, progress=progress)
        for name, model in models.items():
            pairs = render(scan_scenes(session, lworld, model), session.info.radar, model, seed)
            result = compare(pairs, lworld, compare_config)
            result["gaps"] = gaps(result)
            result["scans"] = len(pairs)
            result["seed"] = seed
            result["radar_model"] = asdict(model)
            results[name], pairs_of[name] = result, pairs
    return results, pairs_of, lworld


def measure(data: str | Path, model: RadarModelParams | None = None, seed: int = 0,
            world_config: LidarWorldConfig | None = None, compare_config: CompareConfig | None = None,
            progress: bool = False) -> tuple[dict, list[ScanPair], LidarWorld]:
    """`measure_models` for one model (default: the calibrated one): (JSON-safe dict with the
    lidar world's report, pairs, world)."""
    results, pairs_of, lworld = measure_models(data, {"model": model or load_radar_model()}, seed, world_config,
                                               compare_config, progress)
    result = results["model"]
    result["data"] = str(Path(data).resolve())
    result["lidar_world"] = lworld.report
    return result, pairs_of["model"], lworld


def gaps(result: dict) -> dict:
    """The headline distances between rendered and real in a `compare` result (0 or 1 = equal,
    as named): BEV correlation (higher is closer), range-profile correlation within the lidar's
    reach, and absolute differences (detector units or degrees) of the noise floor (worst band),
    the azimuth blur widths, the speckle spread and p50/p90/p99 (log ratios)."""
    def diff(name, key):
        return abs(result[name]["rendered"][key] - result[name]["real"][key])

    nf_r, nf_s = result["noise_floor"]["real"], result["noise_floor"]["rendered"]
    it_r, it_s = result["intensity"]["real"], result["intensity"]["rendered"]
    return {"bev_correlation": result["bev_correlation"]["mean"],
            "range_profile_correlation": result["range_profile"]["correlation_within_stats_range"],
            "noise_floor_low80_diff": max(abs(nf_s[b]["low80_mean"] - nf_r[b]["low80_mean"]) for b in nf_r),
            "noise_floor_zero_fraction_diff": max(abs(nf_s[b]["zero_fraction"] - nf_r[b]["zero_fraction"]) for b in nf_r),
            "blur_3db_diff_deg": diff("azimuth_blur", "width_3db_deg"),
            "blur_10db_diff_deg": diff("azimuth_blur", "width_10db_deg"),
            "speckle_std_diff": diff("speckle", "nonzero_std"),
            "percentile_log_ratio_max": max(abs(math.log(max(it_s[k], 1e-4) / max(it_r[k], 1e-4)))
                                            for k in ("p50", "p90", "p99"))}
