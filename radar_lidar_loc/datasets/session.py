"""Session bags (docs/contracts.md §1): writer and streaming reader.

A session is one rosbag2 directory (storage `mcap` by default, `sqlite3` accepted) holding

| topic                | type                          | frame                          |
| -------------------- | ----------------------------- | ------------------------------ |
| `/radar/polar`       | `sensor_msgs/msg/Image`       | `radar` (mono8, Oxford layout) |
| `/lidar/points`      | `sensor_msgs/msg/PointCloud2` | `lidar` (float32 x y z i)      |
| `/odom`              | `nav_msgs/msg/Odometry`       | `odom` -> `base_link`          |
| `/ground_truth/pose` | `geometry_msgs/msg/PoseStamped` | `map` (pose of `base_link`)  |

and, beside the bag's `metadata.yaml`, a `session.yaml` with what a bag cannot hold (radar
parameters, extrinsics, lidar description, provenance). Times are integer nanoseconds; the bag's
receive timestamp of every message equals its `header.stamp`.

Compression (see docs/sessions.md): mcap bags use MCAP's own zstd chunk compression (the file
stays indexed and readable by `ros2 bag`, Foxglove and `rosbags`); sqlite3 bags use rosbag2 zstd
message compression (which `ros2 bag` supports for sqlite3 only).

The reader streams: it never holds more than one message per yielded frame, plus the small
pose/odometry arrays and, once `session[i]` is used, the list of radar message timestamps.

One module, over 400 lines: the writer and the reader of one format share its topic table, typestore
and (de)serialisation of session.yaml; split, a change to the format would have to be made in two
places.
"""

from __future__ import annotations

import math
import shutil
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from radar_lidar_loc.atomic_files import replace_directory
from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import (
    Pose2,
    cov3_to_ros6x6,
    interpolate_poses,
    quaternion_to_yaw,
    ros6x6_to_cov3,
    yaw_to_quaternion,
)
from radar_lidar_loc.radar import PolarScan, RadarParams, decode_image

if TYPE_CHECKING:
    from rosbags.rosbag2 import Writer
    from rosbags.typesys.store import Typestore

TOPIC_RADAR = "/radar/polar"
TOPIC_LIDAR = "/lidar/points"
TOPIC_ODOM = "/odom"
TOPIC_GT = "/ground_truth/pose"

TOPIC_TYPES: dict[str, str] = {
    TOPIC_RADAR: "sensor_msgs/msg/Image",
    TOPIC_LIDAR: "sensor_msgs/msg/PointCloud2",
    TOPIC_ODOM: "nav_msgs/msg/Odometry",
    TOPIC_GT: "geometry_msgs/msg/PoseStamped",
}

FRAME_MAP = "map"
FRAME_ODOM = "odom"
FRAME_BASE = "base_link"
FRAME_RADAR = "radar"
FRAME_LIDAR = "lidar"

SESSION_YAML = "session.yaml"
SESSION_FORMAT_VERSION = 1
STORAGES = ("mcap", "sqlite3")

_POINTFIELD_FLOAT32 = 7
_POINTFIELD_FLOAT64 = 8


def _typestore() -> Typestore:
    """The ROS 2 Jazzy message definitions of rosbags (imported lazily: rosbags is not tiny)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


# ---------------------------------------------------------------------------------------- info
@dataclass
class SessionInfo:
    """What a session bag cannot hold itself; stored as `session.yaml` beside `metadata.yaml`.

    Attributes:
        radar: radar sensor parameters (azimuths, bins, metres per bin, encoder size, rotation Hz).
        base_to_radar: pose of the `radar` frame in `base_link` (x, y metres, yaw radians, REP-103).
        base_to_lidar: pose of the `lidar` frame in `base_link` (same units).
        lidar: free-form description of the lidar, e.g. `{"model": "HDL-32E", "rate_hz": 10,
            "mount_z_m": 1.8}`. Read by `rll build-map`: `mount_z_m`, the height of the `lidar`
            frame's origin above the ground under base_link (m); `radar_mount_z_m`, the radar's;
            `ground_normal`, optional, the ground's unit up normal in the `lidar` frame (heights
            are then measured along it). Converters add `mount_heights`: how they were found.
        provenance: where the data came from, e.g. `{"source": "simulator", "world": "urban",
            "seed": 1}` or `{"source": "oxford", "sequence": "2019-01-10-14-36-48"}`.
    """

    radar: RadarParams = field(default_factory=RadarParams)
    base_to_radar: Pose2 = field(default_factory=Pose2)
    base_to_lidar: Pose2 = field(default_factory=Pose2)
    lidar: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """Plain YAML-safe dict (the content of `session.yaml`)."""
        r = self.radar
        return {
            "format_version": SESSION_FORMAT_VERSION,
            "radar": {
                "azimuths": int(r.azimuths),
                "range_bins": int(r.range_bins),
                "range_resolution_m": float(r.range_resolution_m),
                "encoder_size": int(r.encoder_size),
                "rotation_hz": float(r.rotation_hz),
            },
            "extrinsics": {
                "base_link_to_radar": _pose_to_dict(self.base_to_radar),
                "base_link_to_lidar": _pose_to_dict(self.base_to_lidar),
            },
            "lidar": _yaml_safe(self.lidar),
            "provenance": _yaml_safe(self.provenance),
        }

    @staticmethod
    def from_dict(data: Any, source: str = SESSION_YAML) -> SessionInfo:
        """Parse a `session.yaml` mapping; raises `BadInputError` naming the bad field."""
        if not isinstance(data, dict):
            raise BadInputError(f"{source} must hold a mapping (radar, extrinsics, lidar, provenance)")
        version = data.get("format_version")
        if version != SESSION_FORMAT_VERSION:
            raise BadInputError(
                f"{source}: format_version {version!r} is not supported (expected {SESSION_FORMAT_VERSION}); "
                "re-create the session with this version of radar_lidar_loc"
            )
        radar = data.get("radar")
        if not isinstance(radar, dict):
            raise BadInputError(f"{source}: 'radar' must be a mapping of radar parameters")
        try:
            params = RadarParams(
                azimuths=int(radar["azimuths"]),
                range_bins=int(radar["range_bins"]),
                range_resolution_m=float(radar["range_resolution_m"]),
                encoder_size=int(radar["encoder_size"]),
                rotation_hz=float(radar["rotation_hz"]),
            )
        except KeyError as exc:
            raise BadInputError(f"{source}: radar.{exc.args[0]} is missing") from exc
        except (TypeError, ValueError) as exc:
            if isinstance(exc, BadInputError):
                raise BadInputError(f"{source}: {exc}") from exc
            raise BadInputError(f"{source}: radar parameters must be numbers ({exc})") from exc
        ext = data.get("extrinsics")
        if not isinstance(ext, dict):
            raise BadInputError(f"{source}: 'extrinsics' must be a mapping with base_link_to_radar "
                                "and base_link_to_lidar")
        lidar = data.get("lidar") or {}
        provenance = data.get("provenance") or {}
        if not isinstance(lidar, dict) or not isinstance(provenance, dict):
            raise BadInputError(f"{source}: 'lidar' and 'provenance' must be mappings")
        return SessionInfo(
            radar=params,
            base_to_radar=_pose_from_dict(ext.get("base_link_to_radar"), f"{source}: extrinsics.base_link_to_radar"),
            base_to_lidar=_pose_from_dict(ext.get("base_link_to_lidar"), f"{source}: extrinsics.base_link_to_lidar"),
            lidar=lidar,
            provenance=provenance,
        )


def _pose_to_dict(p: Pose2) -> dict:
    return {"x": float(p.x), "y": float(p.y), "yaw": float(p.yaw)}


def _pose_from_dict(d: Any, where: str) -> Pose2:
    if not isinstance(d, dict):
        raise BadInputError(f"{where} must be a mapping {{x, y, yaw}} (metres, radians)")
    try:
        values = [float(d[k]) for k in ("x", "y", "yaw")]
    except KeyError as exc:
        raise BadInputError(f"{where}.{exc.args[0]} is missing") from exc
    except (TypeError, ValueError) as exc:
        raise BadInputError(f"{where} values must be numbers ({exc})") from exc
    if not all(math.isfinite(v) for v in values):
        raise BadInputError(f"{where} values must be finite, got {values}")
    return Pose2(*values)


def _yaml_safe(value: Any) -> Any:
    """Numpy scalars/arrays and tuples -> plain Python, so `yaml.safe_dump` accepts them."""
    if isinstance(value, dict):
        return {str(k): _yaml_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_yaml_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return _yaml_safe(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return value


# ---------------------------------------------------------------------------------------- frames
@dataclass
class RadarFrame:
    """One radar scan with the poses interpolated at its stamp (middle azimuth time).

    `gt`: pose of `base_link` in `map`; `odom`: pose of `base_link` in `odom`; either is None
    when the session lacks that topic or the stamp lies outside the recorded poses' time range.
    """

    stamp_ns: int
    scan: PolarScan
    gt: Pose2 | None
    odom: Pose2 | None


@dataclass
class LidarFrame:
    """One lidar sweep: `points` (N, 4) float32 x, y, z (m), intensity in the `lidar` frame."""

    stamp_ns: int
    points: np.ndarray
    gt: Pose2 | None


def _stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _header(ts: Any, stamp_ns: int, frame_id: str) -> Any:
    types = ts.types
    stamp_ns = int(stamp_ns)
    if stamp_ns < 0:
        raise BadInputError(f"message stamps must be non-negative nanoseconds, got {stamp_ns}")
    return types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000),
        frame_id=frame_id,
    )


def _pose_msg(ts: Any, pose: Pose2) -> Any:
    types = ts.types
    qx, qy, qz, qw = yaw_to_quaternion(pose.yaw)
    return types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=float(pose.x), y=float(pose.y), z=0.0),
        orientation=types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
    )


def _pose_from_msg(pose: Any) -> np.ndarray:
    o = pose.orientation
    return np.array([pose.position.x, pose.position.y, quaternion_to_yaw(o.x, o.y, o.z, o.w)])


# ---------------------------------------------------------------------------------------- writer
class SessionWriter:
    """Writes a session bag; use as a context manager.

    Everything goes into a hidden temporary sibling directory (`.NAME.XXXX.partial`) that is
    renamed to `path` only when the `with` block ends without an exception, so a crashed or
    interrupted run never leaves a directory that looks like a complete session.

    Args:
        path: the session directory to create; must not exist unless `overwrite` is set (then the
            old one is replaced only after the new one is complete).
        info: radar parameters, extrinsics, lidar and provenance for `session.yaml`.
        storage: "mcap" (default) or "sqlite3".
        compress: zstd compression (MCAP chunk compression for mcap, rosbag2 message compression
            for sqlite3); on by default.
    """

    def __init__(self, path: str | Path, info: SessionInfo, storage: str = "mcap", *,
                 compress: bool = True, overwrite: bool = False) -> None:
        if storage not in STORAGES:
            raise BadInputError(f"session storage '{storage}' is unknown: use one of {', '.join(STORAGES)}")
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise BadInputError(f"output {self.path} already exists: choose another path or pass --force")
        if self.path.exists() and not self.path.is_dir():
            raise BadInputError(f"output {self.path} exists and is not a directory: remove it first")
        self.info = info
        self.storage = storage
        self.compress = compress
        self.overwrite = overwrite
        self._ts: Typestore | None = None
        self._writer: Writer | None = None
        self._tmp: Path | None = None
        self._conns: dict[str, Any] = {}
        self.counts: dict[str, int] = dict.fromkeys(TOPIC_TYPES, 0)

    # -------------------------------------------------------------- lifecycle
    def open(self) -> SessionWriter:
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

        parent = self.path.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            self._tmp = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", suffix=".partial", dir=parent))
        except OSError as exc:
            raise BadInputError(f"cannot create the session under {parent}: {exc.strerror or exc}") from exc
        self._ts = _typestore()
        plugin = StoragePlugin.MCAP if self.storage == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(self._tmp / self.path.name, version=9, storage_plugin=plugin)
        if self.compress:
            # MCAP: its own zstd chunk compression keeps the file indexed and readable by ros2 bag;
            # rosbag2 refuses message compression with mcap. sqlite3: rosbag2 message compression.
            mode = CompressionMode.STORAGE if self.storage == "mcap" else CompressionMode.MESSAGE
            writer.set_compression(mode, CompressionFormat.ZSTD)
        writer.open()
        self._writer = writer
        return self

    def __enter__(self) -> SessionWriter:
        return self.open()

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def close(self) -> None:
        """Finish the bag, write `session.yaml`, and move the session into place."""
        if self._writer is None or self._tmp is None:
            return
        try:
            self._writer.close()
            self._writer = None
            bag_dir = self._tmp / self.path.name
            text = yaml.safe_dump(self.info.to_dict(), sort_keys=False)
            (bag_dir / SESSION_YAML).write_text(text)
            replace_directory(bag_dir, self.path)
        except BaseException:
            self.abort()
            raise
        shutil.rmtree(self._tmp, ignore_errors=True)
        self._tmp = None

    def abort(self) -> None:
        """Drop everything written so far (the target path is left as it was)."""
        if self._writer is not None:
            try:
                self._writer.close()
            except Exception:  # noqa: BLE001 - the half-written bag is deleted anyway
                pass
            self._writer = None
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    # -------------------------------------------------------------- messages
    def _store(self) -> Typestore:
        """The message definitions, set by `open`."""
        if self._ts is None:
            raise BadInputError("SessionWriter is not open: use it as a context manager")
        return self._ts

    def _write(self, topic: str, stamp_ns: int, msg: Any) -> None:
        if self._writer is None:
            raise BadInputError("SessionWriter is not open: use it as a context manager")
        ts = self._store()
        data = ts.serialize_cdr(msg, TOPIC_TYPES[topic])
        if topic not in self._conns:  # topics without messages stay out of the bag
            self._conns[topic] = self._writer.add_connection(topic, TOPIC_TYPES[topic], typestore=ts)
        self._writer.write(self._conns[topic], int(stamp_ns), data)
        self.counts[topic] += 1

    def write_radar(self, scan: PolarScan) -> int:
        """Write one scan as an Oxford-layout mono8 Image in frame `radar`.

        The stamp is the middle azimuth's time (`scan.stamp_us`, µs) -> ns. Returns it (ns).
        """
        raw = scan.to_oxford_array()
        stamp_ns = int(scan.stamp_us) * 1000
        ts = self._store()
        t = ts.types
        msg = t["sensor_msgs/msg/Image"](
            header=_header(ts, stamp_ns, FRAME_RADAR),
            height=raw.shape[0], width=raw.shape[1], encoding="mono8", is_bigendian=0,
            step=raw.shape[1], data=raw.reshape(-1),
        )
        self._write(TOPIC_RADAR, stamp_ns, msg)
        return stamp_ns

    def write_lidar(self, stamp_ns: int, points: np.ndarray) -> None:
        """Write a sweep: `points` (N, >=3) x, y, z [, intensity] in the `lidar` frame (m)."""
        pts = np.asarray(points)
        if pts.ndim != 2 or pts.shape[1] < 3:
            raise BadInputError(f"lidar points must be an (N, 3) or (N, 4) array, got shape {pts.shape}")
        cloud = np.zeros((len(pts), 4), dtype="<f4")
        cloud[:, : min(4, pts.shape[1])] = pts[:, :4]
        ts = self._store()
        t = ts.types
        pf = t["sensor_msgs/msg/PointField"]
        fields = [pf(name=n, offset=4 * i, datatype=_POINTFIELD_FLOAT32, count=1)
                  for i, n in enumerate(("x", "y", "z", "intensity"))]
        msg = t["sensor_msgs/msg/PointCloud2"](
            header=_header(ts, stamp_ns, FRAME_LIDAR), height=1, width=len(cloud), fields=fields,
            is_bigendian=False, point_step=16, row_step=16 * len(cloud),
            data=cloud.reshape(-1).view(np.uint8), is_dense=bool(np.isfinite(cloud).all()),
        )
        self._write(TOPIC_LIDAR, stamp_ns, msg)

    def write_odom(self, stamp_ns: int, pose: Pose2, twist: Sequence[float] = (0.0, 0.0, 0.0),
                   pose_cov3: np.ndarray | None = None, twist_cov3: np.ndarray | None = None) -> None:
        """Write wheel odometry: `pose` of `base_link` in `odom`; `twist` (vx, vy m/s, wz rad/s)
        in `base_link`; 3x3 covariances over (x, y, yaw) -> ROS 6x6 row-major (small positive
        variances on the unused axes; a missing covariance gets a small diagonal)."""
        ts = self._store()
        t = ts.types
        pose_cov3 = np.diag([1e-4, 1e-4, 1e-5]) if pose_cov3 is None else np.asarray(pose_cov3, float)
        twist_cov3 = np.diag([1e-3, 1e-3, 1e-4]) if twist_cov3 is None else np.asarray(twist_cov3, float)
        vx, vy, wz = (float(v) for v in twist)
        v3 = t["geometry_msgs/msg/Vector3"]
        msg = t["nav_msgs/msg/Odometry"](
            header=_header(ts, stamp_ns, FRAME_ODOM), child_frame_id=FRAME_BASE,
            pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=_pose_msg(ts, pose),
                                                           covariance=cov3_to_ros6x6(pose_cov3)),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=t["geometry_msgs/msg/Twist"](linear=v3(x=vx, y=vy, z=0.0), angular=v3(x=0.0, y=0.0, z=wz)),
                covariance=cov3_to_ros6x6(twist_cov3)),
        )
        self._write(TOPIC_ODOM, stamp_ns, msg)

    def write_ground_truth(self, stamp_ns: int, pose: Pose2) -> None:
        """Write the true pose of `base_link` in `map` (PoseStamped, frame `map`)."""
        ts = self._store()
        t = ts.types
        msg = t["geometry_msgs/msg/PoseStamped"](header=_header(ts, stamp_ns, FRAME_MAP),
                                                 pose=_pose_msg(ts, pose))
        self._write(TOPIC_GT, stamp_ns, msg)


# ---------------------------------------------------------------------------------------- reader
def pointcloud2_to_array(msg: Any) -> np.ndarray:
    """A PointCloud2 (rosbags or rclpy object) -> (N, 4) float32 x, y, z, intensity.

    Works for any field layout with float32/float64 `x y z` (and optional `intensity`, else 0);
    raises `BadInputError` naming what is missing.
    """
    fields = {f.name: f for f in msg.fields}
    for name in ("x", "y", "z"):
        if name not in fields:
            raise BadInputError(f"PointCloud2 has no '{name}' field (fields: {', '.join(fields) or 'none'})")
    n = int(msg.height) * int(msg.width)
    step = int(msg.point_step)
    data = np.frombuffer(bytes(msg.data) if not isinstance(msg.data, np.ndarray) else msg.data, dtype=np.uint8)
    if n and (step <= 0 or len(data) < n * step):
        raise BadInputError(f"PointCloud2 data has {len(data)} bytes, expected {n} points x {step} bytes")
    rows = data[: n * step].reshape(n, step) if n else np.zeros((0, max(step, 1)), np.uint8)
    endian = ">" if msg.is_bigendian else "<"
    out = np.zeros((n, 4), dtype=np.float32)
    for col, name in enumerate(("x", "y", "z", "intensity")):
        f = fields.get(name)
        if f is None:
            continue
        if f.datatype == _POINTFIELD_FLOAT32:
            dt, size = np.dtype(endian + "f4"), 4
        elif f.datatype == _POINTFIELD_FLOAT64:
            dt, size = np.dtype(endian + "f8"), 8
        else:
            raise BadInputError(f"PointCloud2 field '{name}' has datatype {f.datatype}; "
                                "expected float32 (7) or float64 (8)")
        if f.offset + size > step:
            raise BadInputError(f"PointCloud2 field '{name}' at offset {f.offset} does not fit point_step {step}")
        out[:, col] = np.ascontiguousarray(rows[:, f.offset:f.offset + size]).view(dt).reshape(-1)
    return out


class Session:
    """Streaming reader of a session bag (ours or converted), following contract 1.

    Validates the directory, `metadata.yaml`, `session.yaml` and the types of the contract topics
    it finds; `require` names topics that must be present (e.g. build-map needs lidar and ground
    truth). Use as a context manager or call `close()`; iteration opens its own bag reader, so
    several generators may run at once.

    `len(session)` and `session[i]` index the radar frames in time order (KISS-ICP-style dataset
    protocol); the first `session[i]` scans the radar timestamps once. `for frame in session`
    streams them (`radar_frames`), each a `RadarFrame` that `tracking.Localizer.process` takes.
    """

    def __init__(self, path: str | Path, require: Iterable[str] = ()) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise BadInputError(f"session {self.path} does not exist: pass a session bag directory "
                                "(rll simulate or rll convert writes one)")
        if not self.path.is_dir():
            raise BadInputError(f"session {self.path} is not a directory: a session is a rosbag2 directory "
                                "with metadata.yaml and session.yaml")
        if not (self.path / "metadata.yaml").is_file():
            raise BadInputError(f"session {self.path} is not a rosbag2 bag (no metadata.yaml): "
                                "pass the bag directory itself, not its parent or a file inside it")
        info_path = self.path / SESSION_YAML
        if not info_path.is_file():
            raise BadInputError(f"session {self.path} has no {SESSION_YAML} (radar parameters and extrinsics): "
                                "write sessions with rll simulate / rll convert, or add one as docs/sessions.md shows")
        try:
            data = yaml.safe_load(info_path.read_text())
        except (yaml.YAMLError, UnicodeDecodeError) as exc:
            raise BadInputError(f"{info_path} is not valid YAML: {exc}") from exc
        self.info = SessionInfo.from_dict(data, str(info_path))
        self._reader = self._open_reader()
        self._conns: dict[str, list[Any]] = {}
        for conn in self._reader.connections:
            if conn.topic in TOPIC_TYPES:
                if conn.msgtype != TOPIC_TYPES[conn.topic]:
                    self.close()
                    raise BadInputError(f"session {self.path}: topic {conn.topic} has type {conn.msgtype}, "
                                        f"expected {TOPIC_TYPES[conn.topic]} (docs/contracts.md §1)")
                self._conns.setdefault(conn.topic, []).append(conn)
        if not self._conns:
            self.close()
            raise BadInputError(f"session {self.path} has none of the session topics "
                                f"({', '.join(TOPIC_TYPES)}): not a session bag")
        missing = [t for t in require if sum(c.msgcount for c in self._conns.get(t, [])) == 0]
        if missing:
            self.close()
            raise BadInputError(f"session {self.path} lacks topic(s) {', '.join(missing)} needed here "
                                f"(it has messages on: {', '.join(t for t, n in self.topics.items() if n)})")
        self._radar_index: list[int] | None = None
        self._gt: tuple[np.ndarray, np.ndarray] | None = None
        self._odom: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    # -------------------------------------------------------------- bag access
    def _open_reader(self):
        from rosbags.highlevel import AnyReader

        reader = AnyReader([self.path], default_typestore=_typestore())
        try:
            reader.open()
        except Exception as exc:  # rosbags raises several types for unreadable bags
            raise BadInputError(f"session {self.path}: the bag cannot be read ({type(exc).__name__}: {exc})") from exc
        return reader

    def close(self) -> None:
        if getattr(self, "_reader", None) is not None:
            self._reader.close()
            self._reader = None

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass

    @property
    def topics(self) -> dict[str, int]:
        """Contract topics present in the bag -> message count."""
        return {t: sum(c.msgcount for c in conns) for t, conns in self._conns.items()}

    def has(self, topic: str) -> bool:
        return topic in self._conns

    def _need(self, topic: str) -> list[Any]:
        if topic not in self._conns:
            raise BadInputError(f"session {self.path} has no {topic} topic "
                                f"(it has {', '.join(sorted(self._conns))})")
        return self._conns[topic]

    def raw_messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                     stop_ns: int | None = None) -> Iterator[tuple[str, str, int, bytes]]:
        """(topic, msgtype, bag timestamp ns, CDR bytes) in time order; any topics of the bag
        (None = all). The bytes are the recorded serialized message (decompressed)."""
        from rosbags.highlevel import AnyReader

        with AnyReader([self.path], default_typestore=_typestore()) as reader:
            wanted = None if topics is None else set(topics)
            conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
            if not conns:
                return
            for conn, ts, raw in reader.messages(connections=conns, start=start_ns, stop=stop_ns):
                yield conn.topic, conn.msgtype, int(ts), bytes(raw)

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[tuple[str, int, Any]]:
        """(topic, bag timestamp ns, deserialized rosbags message) in time order."""
        from rosbags.highlevel import AnyReader

        with AnyReader([self.path], default_typestore=_typestore()) as reader:
            wanted = None if topics is None else set(topics)
            conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
            if not conns:
                return
            for conn, ts, raw in reader.messages(connections=conns):
                yield conn.topic, int(ts), reader.deserialize(raw, conn.msgtype)

    # -------------------------------------------------------------- poses
    def ground_truth(self) -> tuple[np.ndarray, np.ndarray]:
        """(stamps_ns (N,) int64, poses (N, 3) x, y, yaw of `base_link` in `map`), time order."""
        if self._gt is None:
            self._need(TOPIC_GT)
            stamps, poses = [], []
            for _, _, msg in self.messages([TOPIC_GT]):
                stamps.append(_stamp_ns(msg.header))
                poses.append(_pose_from_msg(msg.pose))
            self._gt = _sorted(np.array(stamps, dtype=np.int64), np.array(poses).reshape(-1, 3))
        return self._gt

    def odometry(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(stamps_ns (N,), poses (N, 3) of `base_link` in `odom`, twists (N, 3) vx, vy m/s and
        wz rad/s in `base_link`), time order."""
        if self._odom is None:
            self._need(TOPIC_ODOM)
            stamps, poses, twists = [], [], []
            for _, _, msg in self.messages([TOPIC_ODOM]):
                stamps.append(_stamp_ns(msg.header))
                poses.append(_pose_from_msg(msg.pose.pose))
                tw = msg.twist.twist
                twists.append((tw.linear.x, tw.linear.y, tw.angular.z))
            s = np.array(stamps, dtype=np.int64)
            order = np.argsort(s, kind="stable")
            self._odom = (s[order], np.array(poses).reshape(-1, 3)[order], np.array(twists).reshape(-1, 3)[order])
        return self._odom

    def odometry_covariances(self) -> tuple[np.ndarray, np.ndarray]:
        """(pose_cov (N, 3, 3), twist_cov (N, 3, 3)) over (x, y, yaw), in `odometry()` order."""
        self._need(TOPIC_ODOM)
        rows = []
        for _, _, msg in self.messages([TOPIC_ODOM]):
            rows.append((_stamp_ns(msg.header), ros6x6_to_cov3(msg.pose.covariance),
                         ros6x6_to_cov3(msg.twist.covariance)))
        rows.sort(key=lambda r: r[0])
        return (np.array([r[1] for r in rows]).reshape(-1, 3, 3), np.array([r[2] for r in rows]).reshape(-1, 3, 3))

    def _pose_at(self, which: str, stamp_ns: int) -> Pose2 | None:
        if which == "gt":
            if not self.has(TOPIC_GT):
                return None
            stamps, poses = self.ground_truth()
        else:
            if not self.has(TOPIC_ODOM):
                return None
            stamps, poses, _ = self.odometry()
        if len(stamps) == 0 or stamp_ns < stamps[0] or stamp_ns > stamps[-1]:
            return None  # no extrapolation: a clamped pose would be silently wrong
        # Relative times: float64 cannot hold UNIX nanoseconds exactly (~256 ns steps).
        rel = (stamps - stamps[0]).astype(np.float64)
        return Pose2.from_array(interpolate_poses(rel, poses, np.array([float(stamp_ns - stamps[0])]))[0])

    # -------------------------------------------------------------- radar
    def _decode_radar(self, msg: Any) -> PolarScan:
        stamp_ns = _stamp_ns(msg.header)
        try:
            return decode_image(msg.encoding, int(msg.height), int(msg.width), int(msg.step), msg.data,
                                "oxford", self.info.radar, stamp_ns // 1000)
        except BadInputError as exc:
            raise BadInputError(f"session {self.path}: radar message at {stamp_ns} ns: {exc}") from exc

    def _radar_frame(self, msg: Any) -> RadarFrame:
        stamp_ns = _stamp_ns(msg.header)
        return RadarFrame(stamp_ns, self._decode_radar(msg), self._pose_at("gt", stamp_ns),
                          self._pose_at("odom", stamp_ns))

    def radar_frames(self) -> Iterator[RadarFrame]:
        """Radar scans in time order with gt/odom interpolated at each scan's stamp."""
        self._need(TOPIC_RADAR)
        for _, _, msg in self.messages([TOPIC_RADAR]):
            yield self._radar_frame(msg)

    def radar_stamps(self) -> np.ndarray:
        """(N,) int64 bag timestamps (ns) of the radar messages, time order (scans the bag once)."""
        if self._radar_index is None:
            self._need(TOPIC_RADAR)
            conns = self._conns[TOPIC_RADAR]
            self._radar_index = [int(ts) for _, ts, _ in self._reader.messages(connections=conns)]
        return np.array(self._radar_index, dtype=np.int64)

    def __iter__(self) -> Iterator[RadarFrame]:
        # One streaming pass; without this, iteration would fall back to `__getitem__`, a seek per scan.
        return self.radar_frames()

    def __len__(self) -> int:
        return self.topics.get(TOPIC_RADAR, 0)

    def __getitem__(self, index: int) -> RadarFrame:
        if not isinstance(index, (int, np.integer)):
            raise TypeError(f"session indices must be integers, got {type(index).__name__}")
        n = len(self)
        i = int(index) + n if index < 0 else int(index)
        if not 0 <= i < n:
            raise IndexError(f"radar frame {index} out of range (session has {n})")
        stamps = self.radar_stamps()
        ts = int(stamps[i])
        k = i - int(np.searchsorted(stamps, ts, side="left"))  # several scans may share a stamp
        conns = self._conns[TOPIC_RADAR]
        for j, (conn, _, raw) in enumerate(self._reader.messages(connections=conns, start=ts, stop=ts + 1)):
            if j == k:
                return self._radar_frame(self._reader.deserialize(raw, conn.msgtype))
        raise BadInputError(f"session {self.path}: radar message {i} at {ts} ns could not be read back")

    # -------------------------------------------------------------- lidar
    def lidar_frames(self) -> Iterator[LidarFrame]:
        """Lidar sweeps in time order: points (N, 4) float32 in `lidar`, gt at the sweep stamp."""
        self._need(TOPIC_LIDAR)
        for _, _, msg in self.messages([TOPIC_LIDAR]):
            stamp_ns = _stamp_ns(msg.header)
            try:
                points = pointcloud2_to_array(msg)
            except BadInputError as exc:
                raise BadInputError(f"session {self.path}: lidar message at {stamp_ns} ns: {exc}") from exc
            yield LidarFrame(stamp_ns, points, self._pose_at("gt", stamp_ns))


def _sorted(stamps: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    order = np.argsort(stamps, kind="stable")
    return stamps[order], values[order]
