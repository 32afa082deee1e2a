"""`build_map`: a map store (docs/contracts.md §2) from a session's lidar scans and ground truth.

Per lidar sweep (streamed, never all in memory): the sweep's points (lidar frame) are lifted to
heights above the ground (`lidar.mount_z_m` of session.yaml, along `lidar.ground_normal` when the
converter measured the ground's tilt), cut to the height band around the
radar's mounting height, moved into the map frame through ground truth @ base_link->lidar, and
(1) counted into the 0.25 m occupancy tiles (`raster.TileAccumulator`), (2) merged into the
place-recognition submaps (`submaps.keyframe_submaps`, a keyframe every 2 m). Everything is
written into a temporary sibling directory that is renamed to the output at the very end.

Session points carry no per-point time (contract 1), so sweeps are not motion-compensated: at
10 m/s one 100 ms sweep spans 1 m of travel; the sweep is placed at its stamp's pose.
"""

from __future__ import annotations

import heapq
import math
import os
import shutil
import time
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import yaml

from radar_lidar_loc.atomic_files import json_safe, replace_directory
from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.lidar import HeightBand
from radar_lidar_loc.mapping.keyframes import KeyframeWriter, RadarBuffer, RadarImage
from radar_lidar_loc.mapping.metadata import map_metadata, session_entry, trajectory_fingerprint, write_map_yaml
from radar_lidar_loc.mapping.raster import TileAccumulator
from radar_lidar_loc.mapping.submaps import SubmapConfig, keyframe_submaps
from radar_lidar_loc.mapping.tiles import TileGrid


@dataclass
class MapBuildConfig:
    """Map building parameters (metres unless stated).

    `lidar_height_m` / `radar_height_m`: heights of the lidar origin and of the radar above the
    ground under base_link; None = from session.yaml (`lidar.mount_z_m`; `lidar.radar_mount_z_m`
    or `provenance.radar_mount_z_m`); the radar defaults to the lidar's height when the session
    does not say (both usually sit on the roof).
    """

    resolution_m: float = 0.25
    tile_size_m: float = 100.0
    saturation_hits: int = 4
    band: HeightBand = field(default_factory=HeightBand)
    lidar_height_m: float | None = None
    radar_height_m: float | None = None
    min_range_m: float = 2.5  # drop returns from the ego vehicle
    max_range_m: float = 100.0
    keyframe_spacing_m: float = 2.0
    submap: SubmapConfig = field(default_factory=SubmapConfig)
    flush_after_scans: int = 200

    def __post_init__(self) -> None:
        if self.saturation_hits < 1 or self.saturation_hits > 255:
            raise BadInputError(f"saturation_hits must be in 1..255, got {self.saturation_hits}")
        if not 0 <= self.min_range_m < self.max_range_m:
            raise BadInputError(f"need 0 <= min_range_m < max_range_m, got {self.min_range_m}, {self.max_range_m}")
        if not self.keyframe_spacing_m > 0:
            raise BadInputError(f"keyframe_spacing_m must be positive, got {self.keyframe_spacing_m}")
        TileGrid(self.resolution_m, self.tile_size_m)


@dataclass
class BuildReport:
    """What a build did, with its speed (written to the map as `build_report.yaml`)."""

    frames: int = 0
    frames_without_pose: int = 0
    keyframes: int = 0
    tiles: int = 0
    distance_m: float = 0.0
    seconds: float = 0.0
    bytes_on_disk: int = 0
    peak_resident_tiles: int = 0
    tile_reloads: int = 0
    radar_keyframes: bool = False
    peak_rss_mb: float = 0.0  # the building process's peak resident memory (all it did so far)

    @property
    def scans_per_s(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0

    def summary(self) -> str:
        km = self.distance_m / 1000.0
        per_km = f", {self.seconds / km:.1f} s/km, {self.bytes_on_disk / 1e6 / km:.2f} MB/km" if km > 0 else ""
        return (f"{self.frames} scans, {self.distance_m:.0f} m, {self.tiles} tiles, {self.keyframes} keyframes "
                f"in {self.seconds:.1f} s ({self.scans_per_s:.1f} scans/s{per_km}); "
                f"{self.bytes_on_disk / 1e6:.2f} MB on disk")


@dataclass
class LidarSweep:
    """A lidar sweep for `build_map_from_frames`: stamp, points (N, >=3) lidar frame, base_link gt pose."""

    stamp_ns: int
    points: np.ndarray
    gt: Pose2 | None


def build_map(session_path: str | Path, out_dir: str | Path, config: MapBuildConfig | None = None,
              force: bool = False, progress: bool = True) -> BuildReport:
    """Build the map store `out_dir` from the session bag `session_path` (lidar + ground truth;
    radar, when present, fills the keyframes' R2R images). Raises `BadInputError` for a bad
    session or an existing output without `force`."""
    from radar_lidar_loc.datasets.session import TOPIC_GT, TOPIC_LIDAR, Session

    config = config or MapBuildConfig()
    out_dir = Path(out_dir)
    _check_output(out_dir, force)
    with Session(session_path, require=[TOPIC_LIDAR, TOPIC_GT]) as session:
        info = session.info
        lidar_h = config.lidar_height_m if config.lidar_height_m is not None else _num(info.lidar, "mount_z_m", None)
        if lidar_h is None:
            raise BadInputError(f"session {session_path}: session.yaml lidar.mount_z_m (lidar height above ground) "
                                "is missing; set it there or pass the lidar height in the build config")
        radar_h = config.radar_height_m
        if radar_h is None:  # session.yaml: lidar.radar_mount_z_m, or provenance.radar_mount_z_m
            radar_h = _num(info.lidar, "radar_mount_z_m", None)
            if radar_h is None:
                radar_h = _num(info.provenance, "radar_mount_z_m", None)
            if radar_h is None:  # neither gives it (an explicit null included): at the lidar's height
                radar_h = lidar_h
        normal = info.lidar.get("ground_normal") if isinstance(info.lidar, dict) else None
        trajectory = session.ground_truth()
        source = {"path": str(Path(session_path).resolve()), "provenance": info.provenance}
        return build_map_from_frames(_session_stream(session, trajectory, config), out_dir, info.base_to_lidar,
                                     lidar_h, radar_h, config, source=source, force=force, progress=progress,
                                     total=session.topics.get(TOPIC_LIDAR), trajectory=trajectory,
                                     ground_normal=normal)


def _ground_normal(value) -> np.ndarray | None:
    """The ground's up normal in the lidar frame (session.yaml `lidar.ground_normal`), checked, or None."""
    if value is None:
        return None
    try:
        n = np.array([float(v) for v in value], dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise BadInputError(f"session.yaml lidar.ground_normal must be 3 numbers, got {value!r}") from exc
    if n.shape != (3,) or not np.isfinite(n).all() or abs(np.linalg.norm(n) - 1.0) > 1e-3 \
            or n[2] < math.cos(math.radians(30.0)):
        raise BadInputError(f"session.yaml lidar.ground_normal must be a unit vector within 30 deg of the lidar "
                            f"frame's +z, got {value!r}: remove it to take the ground as level")
    return n / np.linalg.norm(n)


def _session_stream(session, trajectory: tuple[np.ndarray, np.ndarray],
                    config: MapBuildConfig) -> Iterator[LidarSweep | RadarImage]:
    """One pass over the bag's lidar and radar (MCAP chunks hold both: one reader decompresses
    each chunk once). Radar scans are decoded only near a keyframe's stamp (within 0.6 of a
    sweep period), and only their ring x sector image is kept."""
    from radar_lidar_loc.datasets.session import TOPIC_LIDAR, TOPIC_RADAR, pointcloud2_to_array
    from radar_lidar_loc.geometry import interpolate_poses
    from radar_lidar_loc.mapping.submaps import keyframe_schedule
    from radar_lidar_loc.radar import decode_image

    gt_stamps, gt_poses = trajectory
    rel = (gt_stamps - gt_stamps[0]).astype(np.float64)  # float64 cannot hold UNIX ns exactly
    kf_stamps = np.array([s for s, _, _ in keyframe_schedule(gt_stamps, gt_poses, config.keyframe_spacing_m)],
                         dtype=np.int64)
    params = session.info.radar
    near_ns = 0.6e9 / params.rotation_hz
    sub = config.submap
    topics = [TOPIC_LIDAR] + ([TOPIC_RADAR] if session.has(TOPIC_RADAR) else [])
    for topic, _, msg in session.messages(topics):
        stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        if topic == TOPIC_LIDAR:
            try:
                points = pointcloud2_to_array(msg)
            except BadInputError as exc:
                raise BadInputError(f"session {session.path}: lidar message at {stamp} ns: {exc}") from exc
            gt = None
            if gt_stamps[0] <= stamp <= gt_stamps[-1]:  # no extrapolation
                gt = Pose2.from_array(interpolate_poses(rel, gt_poses, np.array([float(stamp - gt_stamps[0])]))[0])
            yield LidarSweep(stamp, points, gt)
        elif len(kf_stamps):
            k = int(np.searchsorted(kf_stamps, stamp))
            d = min(abs(int(kf_stamps[j]) - stamp) for j in (k - 1, k) if 0 <= j < len(kf_stamps))
            if d > near_ns:
                continue
            try:
                scan = decode_image(msg.encoding, int(msg.height), int(msg.width), int(msg.step), msg.data,
                                    "oxford", params, stamp // 1000)
            except BadInputError as exc:
                raise BadInputError(f"session {session.path}: radar message at {stamp} ns: {exc}") from exc
            yield RadarImage(stamp, scan.to_ring_sector(sub.rings, sub.sectors, sub.max_range_m))


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far (MB; Linux reports ru_maxrss in KiB)."""
    import resource

    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)


def _num(d: dict, key: str, default: float | None) -> float | None:
    v = d.get(key, default) if isinstance(d, dict) else default
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise BadInputError(f"session.yaml lidar.{key} must be a number (metres), got {v!r}")
    return float(v)


def _check_output(out_dir: Path, force: bool) -> None:
    if out_dir.exists() and not force:
        raise BadInputError(f"output {out_dir} already exists: pass --force to replace it")
    if out_dir.exists() and not (out_dir / "map.yaml").is_file() and any(out_dir.iterdir()):
        raise BadInputError(f"output {out_dir} exists and is not a map store: refusing to replace it")


def build_map_from_frames(frames: Iterable[LidarSweep | RadarImage], out_dir: str | Path, base_to_lidar: Pose2,
                          lidar_height_m: float, radar_height_m: float, config: MapBuildConfig | None = None, *,
                          radar_frames: Iterable | None = None, source: dict | None = None, force: bool = False,
                          progress: bool = True, total: int | None = None,
                          trajectory: tuple[np.ndarray, np.ndarray] | None = None,
                          ground_normal: np.ndarray | None = None) -> BuildReport:
    """The map builder on any stream of sweeps (the session reader, a converter, a test).

    Args:
        frames: sweeps in time order; points in the `lidar` frame (m), gt = base_link in map.
            `RadarImage`s (radar ring x sector images) may be interleaved, in time order; the
            keyframes take the one nearest in time (zeros without any).
        radar_frames: alternatively, time-ordered objects with `stamp_ns` and `scan` (a PolarScan),
            merged into `frames` by time and turned into ring x sector images as they come.
        base_to_lidar: pose of the lidar in base_link; lidar_height_m / radar_height_m: heights
            above the ground (m) of the lidar origin and the radar.
        trajectory: optional (stamps_ns, poses (N, 3)) ground truth of the drive; keyframes are
            spaced along it (a sparse lidar, e.g. 2 Hz, would otherwise space them by its sweeps).
        ground_normal: the ground's unit up normal (3,) in the lidar frame (session.yaml
            `lidar.ground_normal`, from the converter's plane fit); a point's height above the
            ground is then `normal . p + lidar_height_m` instead of `z + lidar_height_m`, so a
            lidar frame tilted against the road does not lift the ground into the band at range.
    """
    from tqdm import tqdm

    config = config or MapBuildConfig()
    out_dir = Path(out_dir)
    _check_output(out_dir, force)
    ground_normal = _ground_normal(ground_normal)
    t0 = time.perf_counter()
    if radar_frames is not None:
        sub = config.submap
        images = (RadarImage(int(f.stamp_ns), f.scan.to_ring_sector(sub.rings, sub.sectors, sub.max_range_m))
                  for f in radar_frames)
        frames = heapq.merge(frames, images, key=lambda f: int(f.stamp_ns))
    # As `rll convert` and every file writer do: `--out maps/x` in a fresh folder just works.
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_dir.parent / f".{out_dir.name}.building-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    report = BuildReport()
    try:
        grid = TileGrid(config.resolution_m, config.tile_size_m)
        tiles = TileAccumulator(grid, config.saturation_hits, tmp / "tiles", config.flush_after_scans)
        sub = config.submap
        kf_writer = KeyframeWriter(tmp / "keyframes", sub.rings, sub.sectors)
        radar = RadarBuffer()
        band_lo = radar_height_m + config.band.z_min_m
        band_hi = radar_height_m + config.band.z_max_m
        bar = tqdm(total=total, unit="scan", desc="build-map", disable=not progress, mininterval=0.5)
        last = None

        def scans() -> Iterator[tuple[int, Pose2, np.ndarray, np.ndarray]]:
            nonlocal last
            for f in frames:
                if isinstance(f, RadarImage):
                    radar.add(f)
                    continue
                bar.update(1)
                if f.gt is None:
                    report.frames_without_pose += 1
                    continue
                report.frames += 1
                if last is not None:
                    report.distance_m += f.gt.distance(last)
                last = f.gt
                pts = np.asarray(f.points, dtype=np.float32)
                if pts.ndim != 2 or pts.shape[1] < 3:
                    raise BadInputError(f"lidar sweep at {f.stamp_ns} ns has shape {pts.shape}, expected (N, >=3)")
                x, y = pts[:, 0], pts[:, 1]
                r2 = x * x + y * y  # NaN compares False: non-finite points drop out here too
                keep = (r2 >= config.min_range_m ** 2) & (r2 < config.max_range_m ** 2) & np.isfinite(pts[:, 2])
                pts = pts[keep]
                world = np.empty((len(pts), 3), dtype=np.float32)
                world[:, :2] = (f.gt @ base_to_lidar).transform_points(pts[:, :2])
                world[:, 2] = (pts[:, 2] if ground_normal is None else pts[:, :3] @ ground_normal) + lidar_height_m
                inband = world[(world[:, 2] >= band_lo) & (world[:, 2] < band_hi)]
                tiles.add_scan(inband)
                bar.set_postfix(tiles=tiles.resident, km=f"{report.distance_m / 1000:.2f}", refresh=False)
                yield f.stamp_ns, f.gt, inband, world

        for kf in keyframe_submaps(scans(), config.keyframe_spacing_m, sub, trajectory):
            r = radar.at(kf.stamp_ns)
            kf_writer.add(kf.index, kf.pose, kf.occupancy, kf.max_height,
                          r if r is not None else np.zeros((sub.rings, sub.sectors), np.float32))
        bar.close()
        if report.frames == 0:
            raise BadInputError("the session has no lidar sweep with a ground-truth pose: nothing to map")
        written = tiles.finish()
        report.keyframes = kf_writer.close()
        report.tiles = len(written)
        report.peak_resident_tiles = tiles.peak_resident
        report.tile_reloads = tiles.reloads
        report.radar_keyframes = radar.used > 0
        fingerprint = trajectory_fingerprint(*trajectory) if trajectory is not None else None
        meta = map_metadata(
            TileGrid(config.resolution_m, config.tile_size_m), written, config.saturation_hits,
            height_band={
                "reference": "radar mounting height above the ground", "z_min_m": float(config.band.z_min_m),
                "z_max_m": float(config.band.z_max_m), "radar_height_m": float(radar_height_m),
                "lidar_height_m": float(lidar_height_m), "ground_z_min_m": float(band_lo),
                "ground_z_max_m": float(band_hi),
                "ground_normal": [float(v) for v in (ground_normal if ground_normal is not None else (0.0, 0.0, 1.0))],
            },
            source=source or {},
            keyframes={"dir": "keyframes", "spacing_m": float(config.keyframe_spacing_m), "count": report.keyframes,
                       **asdict(sub), "radar": report.radar_keyframes,
                       "frame": "base_link of the keyframe pose (ring x sector convention of docs/internal-api.md)"},
            sessions=[session_entry(source or {}, fingerprint, 0, report.keyframes, report.frames, report.distance_m,
                                    report.radar_keyframes, lidar_height_m, radar_height_m)],
        )
        report.seconds = time.perf_counter() - t0
        report.peak_rss_mb = peak_rss_mb()
        write_map_yaml(tmp, meta)
        report.bytes_on_disk = sum(p.stat().st_size for p in tmp.rglob("*") if p.is_file())
        rep = {k: v for k, v in asdict(report).items()}
        rep["scans_per_s"] = report.scans_per_s
        rep["config"] = json_safe(asdict(config))
        (tmp / "build_report.yaml").write_text(yaml.safe_dump(rep, sort_keys=False))
        replace_directory(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return report


