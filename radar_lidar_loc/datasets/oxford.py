"""Oxford Radar RobotCar sequence folder -> session bag.

Folder layout read (the dataset's own; everything but the radar is optional):

    SRC/radar/<unix_us>.png              polar scans, Oxford layout (400 x 3779)
    SRC/radar.timestamps                 `<unix_us> <valid>` per scan (scans with valid 0 skipped)
    SRC/gt/radar_odometry.csv            ground-truth radar odometry (relative motions) -> /ground_truth/pose
    SRC/gps/ins.csv                      INS (used for ground truth only when there is no radar odometry)
    SRC/vo/vo.csv                        visual odometry (relative motions, drifts) -> /odom
    SRC/velodyne_left/<unix_us>.bin      HDL-32E sweeps, float32 (4, N) planar x.., y.., z.., intensity..
    SRC/velodyne_right/<unix_us>.bin     (with velodyne_left.timestamps / velodyne_right.timestamps)
    SRC/extrinsics/{radar,velodyne_left,velodyne_right}.txt   `x y z roll pitch yaw` in the SDK's
                                         reference frame (needed when there is lidar; or --extrinsics)

Conventions, established from the data (docs/sessions.md shows the check): Oxford's vehicle and
sensor frames have x forward, y RIGHT, z down, and yaw grows clockwise seen from above. A row of
`radar_odometry.csv` (and `vo.csv`) is the pose of the later scan (`source_radar_timestamp`) in
the frame of the earlier one (`destination_radar_timestamp`): x is +1.6..2.5 m per scan while the
car drives forward. In REP-103 that motion is (x, -y, -yaw); warping the later real scan into
the earlier one's frame with (x, -y, -yaw) correlates 0.52 against 0.30 with the signs as stored
(sample scans 0 and 3). The chain starts at the file's first row: `map` is the sequence's first
radar pose, so conversions of any part of a sequence share one map frame.

`base_link` is the radar frame (base_to_radar = identity); lidar points are transformed into it
with the extrinsics (full 3D: the Velodynes are tilted) and published in frame `lidar` with
base_to_lidar = identity. Pose stamps: the CSV's own `source_timestamp` (near the scan's middle).
Poses are written over the whole span any sensor covers (radar scans and lidar sweeps, 1 s
margin, one more pose either side), so every sweep of a drive gets a pose.

Mounting heights (session.yaml `lidar.mount_z_m`, `lidar.radar_mount_z_m`, `lidar.ground_normal`):
a robust plane fit of the Velodyne's ground returns in the radar frame (`datasets.ground`); the
radar is the points frame's origin, so `mount_z_m` is the radar's height, and the Velodyne's
follows from the same plane at its extrinsic position. `lidar_height_m` / `radar_height_m`
override (the other follows from the extrinsics' vertical offset). `odometry_noise` writes a
simulated wheel-like `/odom` from the ground truth's relative motions (`datasets.odometry_noise`).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
from tqdm import tqdm

from radar_lidar_loc.datasets.ground import GroundEstimator, GroundFitConfig, check_height_arg, mount_heights, needs_ground_fit
from radar_lidar_loc.datasets.odometry_noise import OdometryNoise, simulate_odometry_from_poses
from radar_lidar_loc.datasets.session import SessionInfo, SessionWriter
from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2, body_velocity
from radar_lidar_loc.radar import PolarScan, RadarParams

OXFORD_RADAR = RadarParams()  # the Navtech CTS350-X defaults
_REL_COLUMNS = ("source_timestamp", "destination_timestamp", "x", "y", "yaw")
# Oxford frame (x fwd, y right, z down) <-> REP-103 (x fwd, y left, z up): conjugation by this.
_FLIP = np.diag([1.0, -1.0, -1.0])


def oxford_rel_to_rep103(x: float, y: float, yaw: float) -> Pose2:
    """An Oxford relative motion (y right, yaw clockwise) as a REP-103 Pose2 (y left, yaw ccw)."""
    return Pose2(x, -y, -yaw)


def read_relative_poses(path: Path, require_radar_columns: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Chain an Oxford relative-motion CSV (radar_odometry.csv or vo.csv) into poses.

    Returns (stamps_us (N+1,), poses (N+1, 3)) in REP-103: the first row's destination is the
    origin; pose k+1 = pose k @ motion of row k. Rows must follow each other (row k's destination
    = row k-1's source), as the dataset writes them.
    """
    try:
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise BadInputError(f"cannot read {path}: {exc.strerror or exc}") from exc
    if not rows:
        raise BadInputError(f"{path} has no rows")
    cols = _REL_COLUMNS + (("source_radar_timestamp", "destination_radar_timestamp") if require_radar_columns else ())
    missing = [c for c in cols if c not in rows[0]]
    if missing:
        raise BadInputError(f"{path} lacks column(s) {', '.join(missing)}: not an Oxford relative-pose CSV")
    stamps = [int(rows[0]["destination_timestamp"])]
    poses = [Pose2()]
    for i, row in enumerate(rows):
        try:
            src, dst = int(row["source_timestamp"]), int(row["destination_timestamp"])
            motion = oxford_rel_to_rep103(float(row["x"]), float(row["y"]), float(row["yaw"]))
        except (TypeError, ValueError) as exc:
            raise BadInputError(f"{path} row {i + 2}: bad number ({exc})") from exc
        if dst != stamps[-1]:
            raise BadInputError(f"{path} row {i + 2}: destination {dst} does not follow the previous row's "
                                f"source {stamps[-1]}: rows must be consecutive relative motions")
        stamps.append(src)
        poses.append(poses[-1] @ motion)
    return np.array(stamps, dtype=np.int64), np.array([p.as_array() for p in poses])


def read_ins(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Oxford `gps/ins.csv` -> (stamps_us, poses (N, 3)) in a local ENU map frame.

    x = easting - first easting, y = northing - first northing, yaw = pi/2 - INS yaw (the INS
    yaw is a heading, clockwise from north). The INS antenna offset is not corrected.
    """
    try:
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise BadInputError(f"cannot read {path}: {exc.strerror or exc}") from exc
    need = ("timestamp", "northing", "easting", "yaw")
    if not rows or any(c not in rows[0] for c in need):
        raise BadInputError(f"{path} must have columns {', '.join(need)} (Oxford INS format)")
    try:
        t = np.array([int(r["timestamp"]) for r in rows], dtype=np.int64)
        n = np.array([float(r["northing"]) for r in rows])
        e = np.array([float(r["easting"]) for r in rows])
        yaw = np.array([float(r["yaw"]) for r in rows])
    except (TypeError, ValueError) as exc:
        raise BadInputError(f"{path}: bad number ({exc})") from exc
    heading = np.arctan2(np.sin(np.pi / 2 - yaw), np.cos(np.pi / 2 - yaw))
    return t, np.stack([e - e[0], n - n[0], heading], axis=1)


def _se3(x: float, y: float, z: float, roll: float, pitch: float, yaw: float) -> np.ndarray:
    """4x4 transform from x y z roll pitch yaw (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    out = np.eye(4)
    out[:3, :3] = rz @ ry @ rx
    out[:3, 3] = (x, y, z)
    return out


def read_extrinsic(path: Path) -> np.ndarray:
    """An Oxford SDK extrinsics file (`x y z roll pitch yaw`, metres/radians) -> 4x4."""
    try:
        values = [float(v) for v in path.read_text().split()]
    except OSError as exc:
        raise BadInputError(f"cannot read extrinsics {path}: {exc.strerror or exc}") from exc
    except ValueError as exc:
        raise BadInputError(f"extrinsics {path} must hold 6 numbers (x y z roll pitch yaw): {exc}") from exc
    if len(values) != 6:
        raise BadInputError(f"extrinsics {path} must hold 6 numbers (x y z roll pitch yaw), got {len(values)}")
    return _se3(*values)


def read_velodyne_bin(path: Path) -> np.ndarray:
    """Oxford Velodyne `.bin`: float32 (4, N) planar -> (N, 4) x, y, z, intensity (sensor frame)."""
    data = np.fromfile(path, dtype="<f4")
    if data.size == 0 or data.size % 4:
        raise BadInputError(f"Velodyne file {path} has {data.size} floats, not a multiple of 4: "
                            "expected float32 (4, N) planar")
    return np.ascontiguousarray(data.reshape(4, -1).T)


def _read_timestamps(path: Path, folder: Path, ext: str) -> list[int]:
    """Stamps (µs) from a `.timestamps` file (skipping invalid entries), else from the file names."""
    if path.is_file():
        out = []
        for i, line in enumerate(path.read_text().splitlines()):
            parts = line.split()
            if not parts:
                continue
            try:
                stamp = int(parts[0])
                valid = int(parts[1]) if len(parts) > 1 else 1
            except ValueError as exc:
                raise BadInputError(f"{path} line {i + 1}: expected '<timestamp_us> <valid>'") from exc
            if valid:
                out.append(stamp)
        return out
    stamps = []
    for p in folder.glob(f"*{ext}"):
        if p.stem.isdigit():
            stamps.append(int(p.stem))
    return sorted(stamps)


def _lidar_to_radar(extrinsics: Path, name: str) -> np.ndarray:
    """4x4 transform taking points as stored in Velodyne `name`'s .bin (Oxford axes: x forward,
    y right, z down) to REP-103 points in the radar (base_link) frame."""
    t_radar = read_extrinsic(extrinsics / "radar.txt")
    t_velo = read_extrinsic(extrinsics / f"{name}.txt")
    t_oxford = np.linalg.inv(t_radar) @ t_velo  # Oxford axes (x fwd, y right, z down)
    flip = np.eye(4)
    flip[:3, :3] = _FLIP
    return flip @ t_oxford


def convert(src: str | Path, out: str | Path, storage: str = "mcap", overwrite: bool = False,
            extrinsics: str | Path | None = None, progress: bool = True, lidar_height_m: float | None = None,
            radar_height_m: float | None = None, odometry_noise: OdometryNoise | None = None,
            ground_fit: GroundFitConfig | None = None) -> dict:
    """Convert an Oxford Radar RobotCar sequence folder into a session bag at `out`.

    Args:
        extrinsics: the SDK's extrinsics folder (default SRC/extrinsics), needed with lidar.
        lidar_height_m / radar_height_m: heights above the ground (m) of the first Velodyne and of
            the radar; None = estimated from the Velodyne's ground returns (`datasets.ground`).
            The points are in the radar frame, so session.yaml `lidar.mount_z_m` is the radar's.
        odometry_noise: write `/odom` simulated from the ground truth with this error model
            (replaces vo/vo.csv); provenance says so.
        ground_fit: parameters of the ground-plane fit.

    Returns a summary dict: message counts per topic, ground-truth source, lidars, the mounting
    heights (`heights`, the session.yaml fields) and the odometry source.
    """
    src = Path(src)
    if not src.is_dir():
        raise BadInputError(f"Oxford folder {src} does not exist or is not a directory")
    lidar_height_m = check_height_arg("--lidar-height-m", lidar_height_m)
    radar_height_m = check_height_arg("--radar-height-m", radar_height_m)
    radar_dir = src / "radar"
    if not radar_dir.is_dir():
        raise BadInputError(f"{src} has no radar/ folder: pass an Oxford Radar RobotCar sequence folder "
                            "(radar/<timestamp>.png, radar.timestamps)")
    radar_stamps = [t for t in _read_timestamps(src / "radar.timestamps", radar_dir, ".png")
                    if (radar_dir / f"{t}.png").is_file()]
    if not radar_stamps:
        raise BadInputError(f"{radar_dir} holds no radar scans named <timestamp_us>.png")

    # Ground truth: radar odometry chain, else INS.
    gt_source = None
    gt_stamps = gt_poses = None
    if (src / "gt" / "radar_odometry.csv").is_file():
        gt_stamps, gt_poses = read_relative_poses(src / "gt" / "radar_odometry.csv", require_radar_columns=True)
        gt_source = "gt/radar_odometry.csv"
    elif (src / "gps" / "ins.csv").is_file():
        gt_stamps, gt_poses = read_ins(src / "gps" / "ins.csv")
        gt_source = "gps/ins.csv"
    if odometry_noise is not None and gt_stamps is None:
        raise BadInputError(f"--odometry-noise simulates odometry from the ground truth, but {src} has neither "
                            "gt/radar_odometry.csv nor gps/ins.csv")
    odom = None
    if odometry_noise is None and (src / "vo" / "vo.csv").is_file():
        odom = read_relative_poses(src / "vo" / "vo.csv")

    lidars = [n for n in ("velodyne_left", "velodyne_right") if (src / n).is_dir()]
    if not lidars and (lidar_height_m is not None or radar_height_m is not None):
        raise BadInputError(f"{src} has no Velodyne sweeps (velodyne_left/, velodyne_right/): --lidar-height-m and "
                            "--radar-height-m only apply to a session with lidar")
    ext_dir = Path(extrinsics) if extrinsics is not None else src / "extrinsics"
    lidar_tf = {}
    if lidars:
        if not (ext_dir / "radar.txt").is_file():
            raise BadInputError(f"{src} has Velodyne scans but no extrinsics ({ext_dir}/radar.txt): pass "
                                "--extrinsics with the Oxford SDK's extrinsics folder")
        lidar_tf = {n: _lidar_to_radar(ext_dir, n) for n in lidars}
    lidar_stamps = {n: [t for t in _read_timestamps(src / f"{n}.timestamps", src / n, ".bin")
                        if (src / n / f"{t}.bin").is_file()] for n in lidars}
    # Heights of the radar (points frame origin) and of the first Velodyne, in the radar frame.
    sensors = {"radar": np.zeros(3), **{n: lidar_tf[n][:3, 3] for n in lidars}}
    n_sweeps = sum(len(v) for v in lidar_stamps.values())
    estimator = None
    if lidars and n_sweeps and needs_ground_fit(sensors, lidars[0], lidar_height_m, radar_height_m):
        estimator = GroundEstimator(n_sweeps, ground_fit)

    # Poses over the whole span any sensor covers (1 s margin: a scan's azimuths run 250 ms past
    # its file stamp), plus one either side so interpolation reaches the ends.
    sensor_stamps = radar_stamps + [t for v in lidar_stamps.values() for t in v]
    t_lo, t_hi = min(sensor_stamps) - 1_000_000, max(sensor_stamps) + 1_000_000
    gt_span = _span(gt_stamps, t_lo, t_hi) if gt_stamps is not None else slice(0, 0)
    odom_info: dict | str | None = "vo/vo.csv" if odom else None
    sim_odom = None
    if odometry_noise is not None:
        if gt_span.stop - gt_span.start < 2:
            raise BadInputError(f"--odometry-noise: the ground truth ({gt_source}) has fewer than 2 poses over the "
                                "sensors' time span: nothing to simulate odometry from")
        assert gt_stamps is not None and gt_poses is not None  # gt_span is empty without them
        sim_odom = simulate_odometry_from_poses(gt_stamps[gt_span] * 1000, gt_poses[gt_span], odometry_noise,
                                                1.0 / OXFORD_RADAR.rotation_hz)
        odom_info = {"source": "simulated", "simulated": True, "from": f"relative motions of {gt_source}",
                     "model": "wheel-like: scale on translation, constant yaw bias and Gaussian noise per radar "
                              "scan period (radar_lidar_loc.datasets.odometry_noise)",
                     "parameters": odometry_noise.to_dict(),
                     "replaces": "vo/vo.csv" if (src / "vo" / "vo.csv").is_file() else None}

    info = SessionInfo(
        radar=OXFORD_RADAR, base_to_radar=Pose2(), base_to_lidar=Pose2(),
        lidar={"model": "Velodyne HDL-32E", "sensors": lidars,
               "points_frame_note": "points transformed into the radar frame (base_link)"} if lidars else {},
        provenance={"source": "oxford", "dataset": "Oxford Radar RobotCar", "sequence": src.resolve().name,
                    "ground_truth": gt_source, "odometry": odom_info,
                    "conventions": "Oxford y right / yaw clockwise converted to REP-103 (x, -y, -yaw)"},
    )
    heights = None
    # Messages are written per topic; each topic's messages are in time order.
    with SessionWriter(out, info, storage=storage, overwrite=overwrite) as writer:
        if gt_stamps is not None:
            assert gt_poses is not None  # read together with gt_stamps
            for k in range(gt_span.start, gt_span.stop):
                writer.write_ground_truth(int(gt_stamps[k]) * 1000, Pose2.from_array(gt_poses[k]))
        if odom is not None:
            _write_chained_odometry(writer, odom[0], odom[1], _span(odom[0], t_lo, t_hi))
        if sim_odom is not None:
            for k in range(len(sim_odom.stamps_ns)):
                writer.write_odom(int(sim_odom.stamps_ns[k]), Pose2.from_array(sim_odom.poses[k]), sim_odom.twists[k],
                                  sim_odom.pose_covs[k], sim_odom.twist_covs[k])
        bar = tqdm(total=n_sweeps, desc="oxford lidar", unit="sweep", disable=not progress or not n_sweeps)
        for name in lidars:
            tf = lidar_tf[name]
            for t in lidar_stamps[name]:
                pts = read_velodyne_bin(src / name / f"{t}.bin")
                xyz = pts[:, :3].astype(np.float64) @ tf[:3, :3].T + tf[:3, 3]
                if estimator is not None:
                    estimator.add(xyz)
                writer.write_lidar(t * 1000, np.column_stack([xyz, pts[:, 3]]).astype(np.float32))
                bar.update(1)
        bar.close()
        if lidars and n_sweeps:
            heights = mount_heights(sensors, "radar", lidars[0], estimator.finish() if estimator else None,
                                    lidar_height_m, radar_height_m)
            heights["mount_heights"]["note"] = ("points are in the radar frame, so mount_z_m (the height of the "
                                                "lidar frame's origin) is the radar's height")
            info.lidar.update(heights)  # session.yaml is written when the writer closes
        for t in tqdm(radar_stamps, desc="oxford radar", unit="scan", disable=not progress):
            scan = PolarScan.from_oxford_png(radar_dir / f"{t}.png", OXFORD_RADAR.range_resolution_m,
                                             OXFORD_RADAR.encoder_size)
            writer.write_radar(scan)
        counts = dict(writer.counts)
    covered = _covered(gt_stamps[gt_span] if gt_stamps is not None else None,
                       {"radar": radar_stamps, **lidar_stamps})
    return {"counts": counts, "ground_truth": gt_source, "lidars": lidars, "heights": heights,
            "odometry": odom_info, "covered_by_ground_truth": covered}


def _span(stamps_us: np.ndarray, t_lo: int, t_hi: int) -> slice:
    """Indices of the poses within [t_lo, t_hi] µs plus one either side (empty if none inside)."""
    inside = np.nonzero((stamps_us >= t_lo) & (stamps_us <= t_hi))[0]
    if len(inside) == 0:
        return slice(0, 0)
    return slice(max(int(inside[0]) - 1, 0), min(int(inside[-1]) + 2, len(stamps_us)))


def _covered(gt_stamps_us: np.ndarray | None, sensors: dict[str, list[int]]) -> dict[str, list[int]]:
    """sensor -> [stamps within the written ground truth's time span, all stamps] (µs)."""
    out = {}
    for name, stamps in sensors.items():
        s = np.asarray(stamps, dtype=np.int64)
        n = 0 if gt_stamps_us is None or len(gt_stamps_us) == 0 else \
            int(((s >= gt_stamps_us[0]) & (s <= gt_stamps_us[-1])).sum())
        out[name] = [n, len(s)]
    return out


def _write_chained_odometry(writer: SessionWriter, stamps_us: np.ndarray, poses: np.ndarray, span: slice) -> None:
    """A chained relative-motion odometry (vo.csv) as /odom, twist from consecutive poses."""
    prev = None
    for k in range(span.start, span.stop):
        pose = Pose2.from_array(poses[k])
        twist = (0.0, 0.0, 0.0)
        if prev is not None and stamps_us[k] > prev[0]:
            twist = body_velocity(Pose2.from_array(prev[1]), pose, (stamps_us[k] - prev[0]) * 1e-6)
        writer.write_odom(int(stamps_us[k]) * 1000, pose, twist)
        prev = (stamps_us[k], poses[k])


__all__ = ["OXFORD_RADAR", "convert", "oxford_rel_to_rep103", "read_extrinsic", "read_ins",
           "read_relative_poses", "read_velodyne_bin"]
