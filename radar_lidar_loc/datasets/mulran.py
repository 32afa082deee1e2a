"""MulRan sequence folder -> session bag.

Folder layout read (the dataset's own; the first match of each is used):

    SRC/sensor_data/radar/polar/<unix_ns>.png   polar scans: 3360 range rows x 400 azimuth columns
                                                (transposed, no metadata), or MulRan's Oxford-layout
                                                variant 400 x (11 + 3360)
    SRC/sensor_data/Ouster/<unix_ns>.bin        Ouster OS1-64 sweeps, float32 (N, 4) x, y, z, intensity
    SRC/global_pose.csv                         `stamp_ns, r11 r12 r13 tx r21 r22 r23 ty r31 r32 r33 tz`
                                                (3x4 row-major [R|t], pose of the vehicle) -> ground truth
    SRC/sensor_data/data_stamp.csv              `stamp_ns,sensor` lines; when present, it decides
                                                which radar/ouster files belong to the sequence
    (`radar/polar`, `Ouster`, `data_stamp.csv` are also accepted directly under SRC)

Conventions: MulRan's poses are already right-handed with z up (REP-103 in the plane): x, y
from t, yaw = atan2(R[1,0], R[0,0]). The `map` origin is the first pose's position (its
orientation is kept); the global offset is stored in session.yaml provenance (`map_origin`). The
file name of a radar scan is taken as the time of its middle azimuth (MulRan gives one stamp per
scan); azimuths are evenly spaced over one 4 Hz turn. Range bins: 0.0595238 m (200 m / 3360).
Extrinsics base_link -> radar / lidar are given by the user (`base_to_radar`, `base_to_lidar`,
default identity): MulRan publishes its calibration separately. The Ouster's height above the
ground is estimated from its own ground returns (`datasets.ground`; or `lidar_height_m`); the
radar's is `radar_height_m`, else taken at the Ouster's (no vertical offset is known here).
Ground truth: every pose of `global_pose.csv` (the sensors outside its span get no pose; the
summary counts them).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from radar_lidar_loc.datasets.ground import GroundEstimator, GroundFitConfig, check_height_arg, mount_heights, needs_ground_fit
from radar_lidar_loc.datasets.odometry_noise import OdometryNoise, simulate_odometry_from_poses
from radar_lidar_loc.datasets.session import SessionInfo, SessionWriter
from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.radar import OXFORD_META_COLUMNS, PolarScan, RadarParams

MULRAN_RADAR = RadarParams(azimuths=400, range_bins=3360, range_resolution_m=0.0595238, encoder_size=5600,
                           rotation_hz=4.0)


def _first_dir(src: Path, candidates: tuple[str, ...]) -> Path | None:
    for c in candidates:
        if (src / c).is_dir():
            return src / c
    return None


def _first_file(src: Path, candidates: tuple[str, ...]) -> Path | None:
    for c in candidates:
        if (src / c).is_file():
            return src / c
    return None


def read_global_pose(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """MulRan `global_pose.csv` -> (stamps_ns (N,), poses (N, 3) x, y, yaw in the global frame)."""
    stamps, poses = [], []
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise BadInputError(f"cannot read {path}: {exc.strerror or exc}") from exc
    for i, line in enumerate(lines):
        parts = [p for p in line.replace(",", " ").split() if p]
        if not parts:
            continue
        if len(parts) != 13:
            raise BadInputError(f"{path} line {i + 1}: expected 13 values (stamp_ns + 3x4 row-major pose), "
                                f"got {len(parts)}")
        try:
            stamp = int(parts[0])
            m = np.array([float(v) for v in parts[1:]]).reshape(3, 4)
        except ValueError as exc:
            raise BadInputError(f"{path} line {i + 1}: bad number ({exc})") from exc
        stamps.append(stamp)
        poses.append((m[0, 3], m[1, 3], math.atan2(m[1, 0], m[0, 0])))
    if not stamps:
        raise BadInputError(f"{path} has no poses")
    s = np.array(stamps, dtype=np.int64)
    p = np.array(poses)
    order = np.argsort(s, kind="stable")
    return s[order], p[order]


def read_data_stamp(path: Path) -> dict[str, set[int]]:
    """MulRan `data_stamp.csv` (`stamp_ns,sensor`) -> sensor name (lower case) -> stamps."""
    out: dict[str, set[int]] = {}
    with open(path, newline="") as fh:
        for i, row in enumerate(csv.reader(fh)):
            if not row or not row[0].strip():
                continue
            if len(row) < 2:
                raise BadInputError(f"{path} line {i + 1}: expected 'stamp_ns,sensor'")
            try:
                stamp = int(row[0])
            except ValueError as exc:
                raise BadInputError(f"{path} line {i + 1}: bad stamp {row[0]!r}") from exc
            out.setdefault(row[1].strip().lower(), set()).add(stamp)
    return out


def read_ouster_bin(path: Path) -> np.ndarray:
    """MulRan Ouster `.bin`: float32 interleaved x, y, z, intensity -> (N, 4)."""
    data = np.fromfile(path, dtype="<f4")
    if data.size == 0 or data.size % 4:
        raise BadInputError(f"Ouster file {path} has {data.size} floats, not a multiple of 4: "
                            "expected float32 (N, 4) x y z intensity")
    return data.reshape(-1, 4)


def read_mulran_polar(path: Path, stamp_ns: int) -> PolarScan:
    """A MulRan polar PNG (transposed 3360 x 400, or Oxford-layout 400 x 3371) -> PolarScan."""
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise BadInputError(f"radar PNG {path} could not be read (missing, truncated or not a PNG)")
    if raw.ndim != 2 or raw.dtype != np.uint8:
        raise BadInputError(f"radar PNG {path} must be 8-bit grey, got {raw.dtype} {raw.shape}")
    try:
        if raw.shape[1] == MULRAN_RADAR.azimuths and raw.shape[0] > raw.shape[1]:
            return PolarScan.from_mulran(raw, stamp_ns // 1000, MULRAN_RADAR)
        if raw.shape[0] == MULRAN_RADAR.azimuths and raw.shape[1] > OXFORD_META_COLUMNS:
            return PolarScan.from_oxford_array(raw, MULRAN_RADAR.range_resolution_m, MULRAN_RADAR.encoder_size)
    except BadInputError as exc:
        raise BadInputError(f"{path}: {exc}") from exc
    raise BadInputError(f"radar PNG {path} has shape {raw.shape}: expected MulRan's (range bins, 400) or the "
                        f"Oxford-layout variant (400, 11 + range bins)")


def _stamped_files(folder: Path, ext: str, allowed: set[int] | None) -> list[tuple[int, Path]]:
    files = []
    for p in folder.glob(f"*{ext}"):
        if p.stem.isdigit() and (allowed is None or int(p.stem) in allowed):
            files.append((int(p.stem), p))
    return sorted(files)


def convert(src: str | Path, out: str | Path, storage: str = "mcap", overwrite: bool = False,
            base_to_radar: Pose2 = Pose2(), base_to_lidar: Pose2 = Pose2(), progress: bool = True,
            lidar_height_m: float | None = None, radar_height_m: float | None = None,
            odometry_noise: OdometryNoise | None = None, ground_fit: GroundFitConfig | None = None) -> dict:
    """Convert a MulRan sequence folder into a session bag at `out`; returns a summary dict.

    Args:
        base_to_radar / base_to_lidar: SE(2) poses of the radar / Ouster in base_link (m, rad).
        lidar_height_m: height of the Ouster above the ground (m); None = estimated from its
            ground returns (`datasets.ground`). radar_height_m: the radar's; None = taken at the
            Ouster's height (MulRan's folder holds no vertical extrinsics), stated in session.yaml.
        odometry_noise: write `/odom` simulated from the ground truth with this error model.
        ground_fit: parameters of the ground-plane fit.

    The summary holds message counts, the ground-truth file, the heights (the session.yaml
    fields), the odometry source and how many stamps of each sensor the ground truth covers.
    """
    src = Path(src)
    if not src.is_dir():
        raise BadInputError(f"MulRan folder {src} does not exist or is not a directory")
    lidar_height_m = check_height_arg("--lidar-height-m", lidar_height_m)
    radar_height_m = check_height_arg("--radar-height-m", radar_height_m)
    polar = _first_dir(src, ("sensor_data/radar/polar", "radar/polar", "polar"))
    ouster = _first_dir(src, ("sensor_data/Ouster", "Ouster", "sensor_data/ouster", "ouster"))
    pose_csv = _first_file(src, ("global_pose.csv", "sensor_data/global_pose.csv"))
    stamp_csv = _first_file(src, ("sensor_data/data_stamp.csv", "data_stamp.csv"))
    if polar is None and ouster is None:
        raise BadInputError(f"{src} has neither sensor_data/radar/polar/ nor sensor_data/Ouster/: pass a MulRan "
                            "sequence folder")
    listed = read_data_stamp(stamp_csv) if stamp_csv else {}
    radar_files = _stamped_files(polar, ".png", listed.get("radar")) if polar else []
    lidar_files = _stamped_files(ouster, ".bin", listed.get("ouster")) if ouster else []
    if not radar_files and not lidar_files:
        raise BadInputError(f"{src}: no radar <stamp_ns>.png or Ouster <stamp_ns>.bin files found")
    if not lidar_files and (lidar_height_m is not None or radar_height_m is not None):
        raise BadInputError(f"{src} has no Ouster sweeps: --lidar-height-m and --radar-height-m only apply to a "
                            "session with lidar")

    gt = read_global_pose(pose_csv) if pose_csv else None
    if odometry_noise is not None and gt is None:
        raise BadInputError(f"--odometry-noise simulates odometry from the ground truth, but {src} has no "
                            "global_pose.csv")
    origin = gt[1][0, :2].copy() if gt is not None else np.zeros(2)
    gt_local = None if gt is None else (gt[0], np.column_stack([gt[1][:, :2] - origin, gt[1][:, 2]]))
    odom_info: dict | None = None
    sim_odom = None
    if odometry_noise is not None:
        assert gt_local is not None and pose_csv is not None  # the ground truth was read (checked above)
        stamps, first = np.unique(gt_local[0], return_index=True)  # one pose per stamp for the steps
        if len(stamps) < 2:
            raise BadInputError(f"--odometry-noise: {pose_csv} has fewer than 2 distinct stamps")
        sim_odom = simulate_odometry_from_poses(stamps, gt_local[1][first], odometry_noise,
                                                1.0 / MULRAN_RADAR.rotation_hz)
        odom_info = {"source": "simulated", "simulated": True, "from": f"relative motions of {pose_csv.name}",
                     "model": "wheel-like: scale on translation, constant yaw bias and Gaussian noise per radar "
                              "scan period (radar_lidar_loc.datasets.odometry_noise)",
                     "parameters": odometry_noise.to_dict()}
    # The points stay in the Ouster's frame: its height is mount_z_m; the radar's vertical offset is unknown.
    sensors: dict[str, np.ndarray | None] = {"ouster": np.zeros(3), "radar": None}
    estimator = None
    if lidar_files and needs_ground_fit(sensors, "ouster", lidar_height_m, radar_height_m):
        estimator = GroundEstimator(len(lidar_files), ground_fit)
    info = SessionInfo(
        radar=MULRAN_RADAR, base_to_radar=base_to_radar, base_to_lidar=base_to_lidar,
        lidar={"model": "Ouster OS1-64", "rate_hz": 10.0} if lidar_files else {},
        provenance={"source": "mulran", "dataset": "MulRan", "sequence": src.resolve().name,
                    "ground_truth": pose_csv.name if pose_csv else None, "odometry": odom_info,
                    "map_origin": [float(origin[0]), float(origin[1])]},
    )
    heights = None
    with SessionWriter(out, info, storage=storage, overwrite=overwrite) as writer:
        if gt_local is not None:
            for stamp, pose in zip(gt_local[0], gt_local[1], strict=True):
                writer.write_ground_truth(int(stamp), Pose2.from_array(pose))
        if sim_odom is not None:
            for k in range(len(sim_odom.stamps_ns)):
                writer.write_odom(int(sim_odom.stamps_ns[k]), Pose2.from_array(sim_odom.poses[k]), sim_odom.twists[k],
                                  sim_odom.pose_covs[k], sim_odom.twist_covs[k])
        for stamp, path in tqdm(lidar_files, desc="mulran ouster", unit="scan", disable=not progress):
            points = read_ouster_bin(path)
            if estimator is not None:
                estimator.add(points)
            writer.write_lidar(stamp, points)
        if lidar_files:
            heights = mount_heights(sensors, "ouster", "ouster", estimator.finish() if estimator else None,
                                    lidar_height_m, radar_height_m)
            info.lidar.update(heights)  # session.yaml is written when the writer closes
        for stamp, path in tqdm(radar_files, desc="mulran radar", unit="scan", disable=not progress):
            writer.write_radar(read_mulran_polar(path, stamp))
        counts = dict(writer.counts)
    covered = {}
    for name, files in (("radar", radar_files), ("ouster", lidar_files)):
        s = np.array([t for t, _ in files], dtype=np.int64)
        n = 0 if gt is None else int(((s >= gt[0][0]) & (s <= gt[0][-1])).sum())
        covered[name] = [n, len(s)]
    return {"counts": counts, "ground_truth": pose_csv.name if pose_csv else None, "heights": heights,
            "odometry": odom_info, "covered_by_ground_truth": covered}
