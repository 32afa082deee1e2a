"""Lidar submaps around poses of a drive, for the place-recognition database and L2L queries.

REFERENCE.md: a lidar submap is the scans within 80 m and < 90 deg heading change of the pose,
accumulated into the pose's frame, on a 0.5 m grid; its ring x sector image has a 1 where a cell
holds >= 3 (voxel) points, inner 4 m zeroed. Scan Context uses the max point height per cell.

To keep this cheap and bounded, consecutive scans are merged into short *chunks* (a few metres of
travel, little turning), each voxel-downsampled once in the map frame. The distance and heading
conditions are applied per chunk (its middle pose), and the union for a set of chunks is cached,
since keyframes 2 m apart mostly share their chunks. Only chunks within the travel window that a
caller still needs are kept (`prune`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2, wrap_angle
from radar_lidar_loc.lidar import (
    max_height_cells,
    ring_sector_occupancy,
    scan_context_max_height,
    voxel_downsample,
)


@dataclass(frozen=True)
class SubmapConfig:
    """Submap and ring x sector parameters (metres, degrees)."""

    radius_m: float = 80.0
    max_heading_change_deg: float = 90.0
    voxel_m: float = 0.5
    chunk_length_m: float = 4.0
    chunk_max_turn_deg: float = 10.0
    rings: int = 40
    sectors: int = 120
    max_range_m: float = 80.0
    min_points: int = 3
    inner_rings_zeroed: int = 2
    min_height_m: float = 0.25  # Scan Context heights below this (ground and its noise) count as empty

    def __post_init__(self) -> None:
        for name in ("radius_m", "voxel_m", "chunk_length_m", "max_range_m", "max_heading_change_deg"):
            if not getattr(self, name) > 0:
                raise BadInputError(f"submap parameter '{name}' must be positive, got {getattr(self, name)}")
        if self.rings <= 0 or self.sectors <= 0 or self.min_points < 1:
            raise BadInputError(f"submap rings, sectors, min_points must be >= 1, got {self.rings}, "
                                f"{self.sectors}, {self.min_points}")


@dataclass
class _Chunk:
    pose: Pose2  # middle scan's base_link pose, map frame
    travel_start: float
    travel_end: float
    banded: np.ndarray  # (N, 3) voxel centres, map frame, z above ground
    heights: np.ndarray  # (M, 3) 2D cells (x, y, max z above ground), map frame


class SubmapAccumulator:
    """Streams scans of one drive and gives the accumulated submap around any pose of it.

    Feed scans in drive order with `add(base_pose, travel_m, banded_xyz, all_xyz)` (points in the
    map frame, z = height above ground, metres); ask for `ring_sector(pose)` at poses whose
    surrounding `radius_m` of drive has been fed; call `prune(travel_m)` to forget what no later
    request needs, and `flush()` at the end of the drive.
    """

    def __init__(self, config: SubmapConfig = SubmapConfig()) -> None:
        self.config = config
        self._chunks: list[_Chunk] = []
        self._pending: list[tuple[Pose2, float, np.ndarray, np.ndarray]] = []
        self._union_key: tuple[int, ...] | None = None
        self._union: tuple[np.ndarray, np.ndarray] | None = None
        self._next_id = 0
        self._chunk_ids: list[int] = []

    @property
    def chunks(self) -> int:
        return len(self._chunks)

    @property
    def travel_fed(self) -> float:
        """Travel (m) of the last scan that is already part of a chunk."""
        return self._chunks[-1].travel_end if self._chunks else -math.inf

    def add(self, base_pose: Pose2, travel_m: float, banded_xyz: np.ndarray, all_xyz: np.ndarray) -> None:
        """Add one scan: its base_link pose (map frame), distance travelled so far (m), in-band points
        and all points (both (N, 3) map frame, z above ground)."""
        cfg = self.config
        if self._pending:
            first_pose, first_travel = self._pending[0][0], self._pending[0][1]
            turn = abs(float(wrap_angle(base_pose.yaw - first_pose.yaw)))
            if travel_m - first_travel >= cfg.chunk_length_m or turn > math.radians(cfg.chunk_max_turn_deg):
                self._close_chunk()
        # Ground returns (and their noise) would only write ~0 into Scan Context cells: skip them.
        high = all_xyz[all_xyz[:, 2] >= cfg.min_height_m]
        self._pending.append((base_pose, float(travel_m), voxel_downsample(banded_xyz, cfg.voxel_m),
                              max_height_cells(high, cfg.voxel_m)))

    def flush(self) -> None:
        """Close the scans not yet in a chunk (end of the drive)."""
        if self._pending:
            self._close_chunk()

    def _close_chunk(self) -> None:
        scans, self._pending = self._pending, []
        banded = voxel_downsample(np.concatenate([s[2] for s in scans]), self.config.voxel_m)
        heights = _merge_height_cells(np.concatenate([s[3] for s in scans]), self.config.voxel_m)
        mid = scans[len(scans) // 2]
        self._chunks.append(_Chunk(mid[0], scans[0][1], scans[-1][1], banded, heights))
        self._chunk_ids.append(self._next_id)
        self._next_id += 1

    def prune(self, min_travel_m: float) -> None:
        """Forget chunks that end before `min_travel_m` of travel."""
        keep = [k for k, c in enumerate(self._chunks) if c.travel_end >= min_travel_m]
        self._chunks = [self._chunks[k] for k in keep]
        self._chunk_ids = [self._chunk_ids[k] for k in keep]

    def submap(self, pose: Pose2) -> tuple[np.ndarray, np.ndarray]:
        """(in-band voxel points (N, 3), height cells (M, 3)) of the submap in `pose`'s frame.
        Only points within `max_range_m` (box) of the pose are returned.

        Chunks count if their middle pose is within `radius_m` and < `max_heading_change_deg`
        of `pose`. x, y in the pose's frame (m), z above ground (m).
        """
        cfg = self.config
        max_turn = math.radians(cfg.max_heading_change_deg)
        sel = tuple(cid for cid, c in zip(self._chunk_ids, self._chunks, strict=True)
                    if c.pose.distance(pose) <= cfg.radius_m
                    and abs(float(wrap_angle(c.pose.yaw - pose.yaw))) < max_turn)
        if sel != self._union_key:
            chosen = [c for cid, c in zip(self._chunk_ids, self._chunks, strict=True) if cid in set(sel)]
            if chosen:
                banded = voxel_downsample(np.concatenate([c.banded for c in chosen]), cfg.voxel_m)
                heights = _merge_height_cells(np.concatenate([c.heights for c in chosen]), cfg.voxel_m)
            else:
                banded = heights = np.zeros((0, 3), dtype=np.float32)
            self._union_key, self._union = sel, (banded, heights)
        inv = pose.inverse()
        out = []
        assert self._union is not None  # set above for this selection
        for pts in self._union:
            r = cfg.max_range_m
            near = pts[(np.abs(pts[:, 0] - pose.x) < r) & (np.abs(pts[:, 1] - pose.y) < r)]
            local = near.copy()
            local[:, :2] = inv.transform_points(near[:, :2])
            out.append(local)
        return out[0], out[1]

    def ring_sector(self, pose: Pose2) -> tuple[np.ndarray, np.ndarray]:
        """(occupancy, max_height), each (rings, sectors) float32, of the submap around `pose`."""
        cfg = self.config
        banded, heights = self.submap(pose)
        occ = ring_sector_occupancy(banded, cfg.rings, cfg.sectors, cfg.max_range_m, cfg.min_points,
                                    cfg.inner_rings_zeroed)
        maxh = scan_context_max_height(heights, cfg.rings, cfg.sectors, cfg.max_range_m)
        return occ, maxh


def _merge_height_cells(cells: np.ndarray, cell_m: float) -> np.ndarray:
    """Union of (x, y, max z) cells on one grid: max z per cell."""
    return max_height_cells(cells, cell_m) if len(cells) else np.zeros((0, 3), dtype=np.float32)


@dataclass
class SubmapKeyframe:
    index: int
    stamp_ns: int
    pose: Pose2  # base_link, map frame
    occupancy: np.ndarray  # (rings, sectors)
    max_height: np.ndarray  # (rings, sectors)


def keyframe_schedule(stamps_ns: np.ndarray, poses: np.ndarray, spacing_m: float) -> list[tuple[int, Pose2, float]]:
    """(stamp_ns, pose, travel_m) every `spacing_m` of travel along a trajectory (poses (N, 3) map
    frame, interpolated between samples), starting at its first pose."""
    if not spacing_m > 0:
        raise BadInputError(f"keyframe spacing must be positive, got {spacing_m}")
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    if len(stamps) == 0:
        return []
    cum = np.r_[0.0, np.cumsum(np.hypot(*np.diff(poses[:, :2], axis=0).T))]
    targets = np.arange(0.0, cum[-1] + 1e-9, spacing_m)
    rel = (stamps - stamps[0]).astype(np.float64)
    # Stamps (relative, ns) at which the travelled distance reaches each target.
    t = np.interp(targets, cum, rel) if cum[-1] > 0 else np.zeros(1)
    from radar_lidar_loc.geometry import interpolate_poses

    at = interpolate_poses(rel, poses, t)
    return [(int(stamps[0] + round(ti)), Pose2.from_array(p), float(d))
            for ti, p, d in zip(t, at, targets[: len(t)], strict=True)]


def trajectory_travel(stamps_ns: np.ndarray, poses: np.ndarray):
    """A function stamp_ns -> distance travelled (m) along the trajectory up to that time."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    cum = np.r_[0.0, np.cumsum(np.hypot(*np.diff(poses[:, :2], axis=0).T))]
    rel = (stamps - stamps[0]).astype(np.float64)
    return lambda stamp_ns: float(np.interp(float(stamp_ns - stamps[0]), rel, cum))


def keyframe_submaps(scans: Iterable[tuple[int, Pose2, np.ndarray, np.ndarray]], spacing_m: float = 2.0,
                     config: SubmapConfig = SubmapConfig(),
                     trajectory: tuple[np.ndarray, np.ndarray] | None = None) -> Iterator[SubmapKeyframe]:
    """Keyframes every `spacing_m` of travel along a drive, each with its submap's ring x sector images.

    `scans` yields (stamp_ns, base_pose, banded_xyz, all_xyz) in drive order (points map frame,
    z above ground). With `trajectory` = (stamps_ns, poses (N, 3)) (the drive's ground truth,
    usually denser than the lidar), keyframes are placed along it; otherwise at scan poses. A
    keyframe is yielded once the drive has gone `radius_m` past it (or at the end), so memory
    holds about 2 * radius_m of drive, however long the drive is.
    """
    if not spacing_m > 0:
        raise BadInputError(f"keyframe spacing must be positive, got {spacing_m}")
    acc = SubmapAccumulator(config)
    # (index, stamp, pose, travel) of keyframes not yet yielded; `future` = not yet reached by the scans.
    pending: list[tuple[int, int, Pose2, float]] = []
    future: list[tuple[int, Pose2, float]] = []
    travel_of = None
    if trajectory is not None:
        future = keyframe_schedule(trajectory[0], trajectory[1], spacing_m)
        travel_of = trajectory_travel(trajectory[0], trajectory[1])
    travel = 0.0
    last_pose: Pose2 | None = None
    last_kf_travel = -math.inf
    n = 0

    def ready(upto: float) -> Iterator[SubmapKeyframe]:
        while pending and pending[0][3] + config.radius_m <= upto:
            idx, stamp, pose, _ = pending.pop(0)
            occ, maxh = acc.ring_sector(pose)
            yield SubmapKeyframe(idx, stamp, pose, occ, maxh)
        acc.prune((pending[0][3] if pending else upto) - config.radius_m - config.chunk_length_m)

    for stamp_ns, pose, banded, all_pts in scans:
        if travel_of is not None:
            travel = travel_of(stamp_ns)
            while future and future[0][2] <= travel + config.radius_m:
                st, kp, kt = future.pop(0)
                pending.append((n, st, kp, kt))
                n += 1
        else:
            if last_pose is not None:
                travel += pose.distance(last_pose)
            if travel - last_kf_travel >= spacing_m - 1e-9:
                pending.append((n, int(stamp_ns), pose, travel))
                n += 1
                last_kf_travel = travel
        last_pose = pose
        acc.add(pose, travel, banded, all_pts)
        yield from ready(acc.travel_fed)
    for st, kp, kt in future:
        pending.append((n, st, kp, kt))
        n += 1
    acc.flush()
    yield from ready(math.inf)
