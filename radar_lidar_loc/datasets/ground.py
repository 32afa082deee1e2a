"""Mounting heights from a lidar's own ground returns: a robust plane fit over many sweeps.

A converter streams sweeps (points in the session's `lidar` frame, REP-103: x forward, y left,
z up, metres) into `GroundEstimator.add`; `finish()` fits the ground and gives the height above
it of any point of that frame (the frame's origin, the lidar sensor, the radar).

Method, per sweep: keep the points whose horizontal distance from the frame's origin is
`min_range_m..max_range_m` (beyond the ego vehicle's roof and bonnet, within the range where
ground returns are dense and the road is nearly planar), subsample them, and run RANSAC over
planes whose normal is within `max_tilt_deg` of the frame's z and that pass below the origin (so
a wall, a bus roof or the ego vehicle's roof cannot win); a sweep whose best plane holds fewer
than `min_inlier_fraction` of its points is rejected (no ground in view). Sweeps whose RANSAC
height is far from the median of all sweeps (a kerb, a hill crest) are dropped, then one
least-squares (total least squares, SVD) refit over the inliers of all kept sweeps gives the
plane `n . p + d = 0` (unit `n` pointing up). Height of a point `p` above the ground: `n . p + d`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from radar_lidar_loc.errors import BadInputError


@dataclass
class GroundFitConfig:
    """Parameters of the ground-plane fit (metres, degrees).

    min_range_m / max_range_m: horizontal distance from the points frame's origin of the points
        used (the ego vehicle's roof and bonnet lie inside a few metres).
    max_tilt_deg: a candidate ground's normal must be within this of the frame's +z.
    inlier_m: RANSAC inlier distance from the plane (road roughness, lidar range noise).
    iterations: RANSAC hypotheses per sweep; points_per_sweep: points subsampled per sweep.
    min_inlier_fraction: a sweep whose best plane holds fewer of its points has no ground in view.
    max_height_deviation_m: sweeps whose height is further than this from the median are dropped.
    max_sweeps: sweeps used, spread evenly over the drive; seed: for the subsampling and RANSAC.
    """

    min_range_m: float = 4.0
    max_range_m: float = 30.0
    max_tilt_deg: float = 15.0
    inlier_m: float = 0.08
    iterations: int = 200
    points_per_sweep: int = 3000
    min_inlier_fraction: float = 0.15
    max_height_deviation_m: float = 0.15
    max_sweeps: int = 100
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0 <= self.min_range_m < self.max_range_m:
            raise BadInputError(f"ground fit needs 0 <= min_range_m < max_range_m, got {self.min_range_m}, "
                                f"{self.max_range_m}")
        if not 0 < self.max_tilt_deg < 90:
            raise BadInputError(f"ground fit max_tilt_deg must be in (0, 90), got {self.max_tilt_deg}")
        if not self.inlier_m > 0 or not self.max_height_deviation_m > 0:
            raise BadInputError("ground fit inlier_m and max_height_deviation_m must be positive")
        if self.iterations < 1 or self.points_per_sweep < 3 or self.max_sweeps < 1:
            raise BadInputError("ground fit needs iterations >= 1, points_per_sweep >= 3, max_sweeps >= 1")
        if not 0 < self.min_inlier_fraction < 1:
            raise BadInputError(f"ground fit min_inlier_fraction must be in (0, 1), got {self.min_inlier_fraction}")


@dataclass
class PlaneFit:
    """A plane `normal . p + offset = 0` (unit normal with normal_z > 0, metres) and its support."""

    normal: np.ndarray
    offset: float
    inliers: np.ndarray  # bool (N,) over the points it was fitted to
    rms_residual_m: float

    def height(self, point: np.ndarray) -> float:
        """Signed height (m) of `point` (3,) above the plane, along its normal."""
        return float(self.normal @ np.asarray(point, dtype=np.float64) + self.offset)


def _refit(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Total-least-squares plane through `points` (N, 3): (unit normal with n_z >= 0, offset)."""
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre, full_matrices=False)
    normal = vt[2] if vt[2, 2] >= 0 else -vt[2]
    return normal, float(-normal @ centre)


def fit_ground_plane(points: np.ndarray, config: GroundFitConfig | None = None,
                     rng: np.random.Generator | None = None) -> PlaneFit | None:
    """RANSAC + least-squares refit of the ground in `points` (N, >=3), REP-103 frame (z up, m).

    Only planes within `config.max_tilt_deg` of horizontal that pass below the frame's origin are
    candidates. Returns None when no candidate holds `config.min_inlier_fraction` of the points.
    """
    config = config or GroundFitConfig()
    rng = rng or np.random.default_rng(config.seed)
    pts = np.asarray(points, dtype=np.float64)[:, :3]
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) < 3:
        return None
    # All hypotheses at once: (H, 3) normals from random point triples.
    tri = pts[rng.integers(0, len(pts), size=(config.iterations, 3))]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normals, axis=1)
    ok = norm > 1e-9
    normals = normals[ok] / norm[ok, None]
    normals *= np.where(normals[:, 2] < 0, -1.0, 1.0)[:, None]
    offsets = -np.einsum("hk,hk->h", normals, tri[ok, 0])
    keep = (normals[:, 2] >= math.cos(math.radians(config.max_tilt_deg))) & (offsets > 0)  # ground below origin
    normals, offsets = normals[keep], offsets[keep]
    if len(normals) == 0:
        return None
    counts = (np.abs(pts @ normals.T + offsets) < config.inlier_m).sum(axis=0)
    best = int(np.argmax(counts))
    if counts[best] < config.min_inlier_fraction * len(pts):
        return None
    inliers = np.abs(pts @ normals[best] + offsets[best]) < config.inlier_m
    # Least-squares refit, then the inliers of the refit plane once more (the RANSAC plane is
    # through 3 noisy points; its inlier set is biased toward its own tilt).
    for _ in range(2):
        normal, offset = _refit(pts[inliers])
        inliers = np.abs(pts @ normal + offset) < config.inlier_m
    normal, offset = _refit(pts[inliers])
    res = pts[inliers] @ normal + offset
    return PlaneFit(normal, offset, inliers, float(np.sqrt(np.mean(res ** 2))))


@dataclass
class GroundEstimate:
    """The fitted ground of a drive, in the points' frame (REP-103, metres).

    `plane`: the refit over all kept sweeps' inliers; `sweep_heights_m`: the origin's height per
    kept sweep (its spread says how flat the drive was); counts and fractions for the record.
    """

    plane: PlaneFit
    sweeps_offered: int
    sweeps_used: int
    sweeps_no_ground: int
    sweeps_outlying: int
    points_fitted: int
    inlier_fraction: float
    sweep_heights_m: np.ndarray
    config: GroundFitConfig = field(default_factory=GroundFitConfig)

    def height(self, point: np.ndarray) -> float:
        """Height (m) above the ground of a point (3,) of the points' frame."""
        return self.plane.height(point)

    @property
    def tilt_deg(self) -> tuple[float, float]:
        """(roll, pitch) of the ground in the points' frame, degrees: the ground rises towards +y
        (left) for a positive roll and towards +x (forward) for a positive pitch."""
        n = self.plane.normal
        return (math.degrees(math.atan2(-n[1], n[2])), math.degrees(math.atan2(-n[0], n[2])))

    def record(self) -> dict:
        """How the ground was found, for session.yaml (plain YAML types)."""
        c = self.config
        roll, pitch = self.tilt_deg
        return {
            "method": (f"RANSAC ground plane per sweep ({c.iterations} hypotheses, inlier {c.inlier_m:g} m, normal "
                       f"within {c.max_tilt_deg:g} deg of z, below the origin; points {c.min_range_m:g}-"
                       f"{c.max_range_m:g} m away horizontally, {c.points_per_sweep} per sweep), sweeps further than "
                       f"{c.max_height_deviation_m:g} m from the median height dropped, least-squares refit over "
                       "the inliers of all kept sweeps"),
            "frame": "lidar",
            "sweeps_offered": int(self.sweeps_offered),
            "sweeps_used": int(self.sweeps_used),
            "sweeps_without_ground": int(self.sweeps_no_ground),
            "sweeps_outlying": int(self.sweeps_outlying),
            "points_fitted": int(self.points_fitted),
            "inlier_fraction": round(float(self.inlier_fraction), 4),
            "rms_residual_m": round(float(self.plane.rms_residual_m), 4),
            "height_spread_m": round(float(np.std(self.sweep_heights_m)), 4),
            "ground_normal": [round(float(v), 5) for v in self.plane.normal],
            "ground_roll_deg": round(roll, 3),
            "ground_pitch_deg": round(pitch, 3),
            "seed": int(c.seed),
        }


class GroundEstimator:
    """Collects sweeps one at a time (as a converter writes them) and fits the ground at the end.

    `total`: how many sweeps will be offered, so that `config.max_sweeps` of them, spread evenly,
    are fitted (each fit sees only its sweep's subsample; nothing else is kept).
    """

    def __init__(self, total: int, config: GroundFitConfig | None = None) -> None:
        self.config = config or GroundFitConfig()
        self._stride = max(1, math.ceil(total / self.config.max_sweeps))
        self._rng = np.random.default_rng(self.config.seed)
        self._offered = 0
        self._no_ground = 0
        self._fits: list[tuple[float, np.ndarray]] = []  # (RANSAC height of the origin, inlier points)
        self._candidates = 0

    def add(self, points: np.ndarray) -> None:
        """Offer one sweep: points (N, >=3) in the points' frame (REP-103, metres)."""
        k = self._offered
        self._offered += 1
        if k % self._stride:
            return
        pts = np.asarray(points)
        if pts.ndim != 2 or pts.shape[1] < 3:
            raise BadInputError(f"ground fit: a sweep must be an (N, >=3) array of points, got shape {pts.shape}")
        pts = pts[:, :3].astype(np.float64)
        r2 = pts[:, 0] ** 2 + pts[:, 1] ** 2  # NaN compares False: non-finite points drop out
        pts = pts[(r2 >= self.config.min_range_m ** 2) & (r2 <= self.config.max_range_m ** 2)
                  & np.isfinite(pts[:, 2])]
        if len(pts) > self.config.points_per_sweep:
            pts = pts[self._rng.choice(len(pts), self.config.points_per_sweep, replace=False)]
        self._candidates += len(pts)
        fit = fit_ground_plane(pts, self.config, self._rng)
        if fit is None:
            self._no_ground += 1
            return
        self._fits.append((fit.offset, pts[fit.inliers]))

    def finish(self) -> GroundEstimate:
        """The ground over all kept sweeps; `BadInputError` when no sweep showed ground."""
        c = self.config
        tried = len(self._fits) + self._no_ground
        if not self._fits:
            raise BadInputError(f"no ground found in the lidar ({tried} sweeps tried: no near-horizontal plane below "
                                f"the sensor holds {c.min_inlier_fraction:.0%} of the points {c.min_range_m:g}-"
                                f"{c.max_range_m:g} m away): pass the heights yourself (--lidar-height-m / "
                                "--radar-height-m)")
        heights = np.array([h for h, _ in self._fits])
        keep = np.abs(heights - np.median(heights)) <= c.max_height_deviation_m
        pooled = np.concatenate([p for (_, p), k in zip(self._fits, keep, strict=True) if k])
        normal, offset = _refit(pooled)
        res = pooled @ normal + offset
        plane = PlaneFit(normal, offset, np.ones(len(pooled), bool), float(np.sqrt(np.mean(res ** 2))))
        return GroundEstimate(plane=plane, sweeps_offered=self._offered, sweeps_used=int(keep.sum()),
                              sweeps_no_ground=self._no_ground, sweeps_outlying=int((~keep).sum()),
                              points_fitted=len(pooled), inlier_fraction=len(pooled) / max(self._candidates, 1),
                              sweep_heights_m=heights[keep], config=c)


def check_height_arg(name: str, value: float | None) -> float | None:
    """A user-given mounting height (m above the ground): None, or finite and in (0, 20)."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or not 0 < value < 20:
        raise BadInputError(f"{name} must be a height above the ground in metres, in (0, 20), got {value!r}")
    return float(value)


def needs_ground_fit(sensors: Mapping[str, np.ndarray | None], lidar: str, lidar_height_m: float | None,
                     radar_height_m: float | None) -> bool:
    """Whether the lidar's height must be estimated: it is neither given nor follows from a given
    radar height through a known vertical offset (see `mount_heights`)."""
    if lidar_height_m is not None:
        return False
    return radar_height_m is None or sensors.get("radar") is None or sensors.get(lidar) is None


def mount_heights(sensors: Mapping[str, np.ndarray | None], origin: str, lidar: str, estimate: GroundEstimate | None,
                  lidar_height_m: float | None = None, radar_height_m: float | None = None) -> dict:
    """The session.yaml `lidar` fields that give the mounting heights, and how each was found.

    Args:
        sensors: sensor name -> its origin (3,) in the points' frame (REP-103, m), or None when
            its vertical offset is unknown; must name `lidar` and "radar".
        origin: the sensor at the points' frame origin (its height is `mount_z_m`).
        lidar: the lidar sensor's name (whose height `lidar_height_m` gives).
        estimate: the fitted ground, or None when the heights are given.
        lidar_height_m / radar_height_m: user-given heights above the ground (m); they win over
            the estimate, and a sensor not given follows from a given one and the extrinsics
            (vertical offset in the points' frame, taken as level), else from the estimate; a
            radar with no known offset is taken at the lidar's height (stated as assumed).

    Returns `{"mount_z_m", "radar_mount_z_m", ["ground_normal",] "mount_heights": {...}}`: heights
    in metres above the ground; `ground_normal` (the fitted ground's unit up normal in the points'
    frame) only when the ground was fitted.
    """
    given = {k: v for k, v in ((lidar, lidar_height_m), ("radar", radar_height_m)) if v is not None}
    anchor = next((k for k in (lidar, "radar") if k in given and sensors.get(k) is not None), None)
    heights: dict[str, float] = {}
    how: dict[str, str] = {}
    for name in dict.fromkeys((lidar, "radar", origin)):
        pos = sensors.get(name)
        if name in given:
            heights[name], how[name] = given[name], "given"
        elif anchor is not None and pos is not None:
            anchor_pos = sensors[anchor]
            assert anchor_pos is not None  # the anchor is a sensor whose origin is known
            heights[name] = given[anchor] + float(pos[2] - anchor_pos[2])
            how[name] = f"given height of {anchor} + vertical offset from the extrinsics"
        elif estimate is not None and pos is not None:
            heights[name], how[name] = estimate.height(pos), "estimated from the lidar's ground returns"
        elif name == "radar" and lidar in heights:
            heights[name] = heights[lidar]
            how[name] = "assumed at the lidar's height (no vertical offset known; pass --radar-height-m)"
        else:
            raise BadInputError(f"the height of {name} above the ground is unknown: pass --lidar-height-m "
                                "(or let the converter estimate it from the lidar)")
    record: dict = {"sensors_m": {k: round(v, 4) for k, v in heights.items()}, "how": how,
                    "points_frame_origin": origin}
    out: dict = {"mount_z_m": round(heights[origin], 4), "radar_mount_z_m": round(heights["radar"], 4)}
    if estimate is not None:
        record["ground_fit"] = estimate.record()
        # The lidar frame's tilt against the ground: build-map measures heights along this normal.
        out["ground_normal"] = [round(float(v), 6) for v in estimate.plane.normal / np.linalg.norm(estimate.plane.normal)]
    out["mount_heights"] = record
    return out


__all__ = ["GroundEstimate", "GroundEstimator", "GroundFitConfig", "PlaneFit", "check_height_arg",
           "fit_ground_plane", "mount_heights", "needs_ground_fit"]
