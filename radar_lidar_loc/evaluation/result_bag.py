"""Result bags: what a localization run did, as one rosbag2 directory (storage mcap, zstd chunk
compression, every message definition inside) that Foxglove, RViz (`ros2 bag play`), `ros2 bag`
and any MCAP reader open. Written by `rll eval tracking --bag` and `rll demo`
(docs/contracts.md §3); `config/foxglove_results.json` is a Foxglove layout for it.

| topic | type | content |
| --- | --- | --- |
| `/radar/polar` | `sensor_msgs/msg/Image` | the session's radar scans, CDR bytes unchanged (§1) |
| `/radar/cartesian` | `sensor_msgs/msg/Image` | each scan for display (below) |
| `/ground_truth/pose` | `geometry_msgs/msg/PoseStamped` | the session's ground truth, unchanged |
| `/map` | `nav_msgs/msg/OccupancyGrid` | the whole map once, as `map_server` publishes it |
| `/map/local` | `nav_msgs/msg/OccupancyGrid` | `map_server`'s window around the estimate (below) |
| `/radar_pose` | `geometry_msgs/msg/PoseWithCovarianceStamped` | the estimate of `base_link` in `map` |
| `/radar_odom` | `nav_msgs/msg/Odometry` | `map` -> `base_link`: the estimate, its velocity in `base_link` |
| `/diagnostics` | `diagnostic_msgs/msg/DiagnosticArray` | per scan: the localizer's status |
| `/tf` | `tf2_msgs/msg/TFMessage` | `map` -> `base_link` at every estimate |

`/radar/cartesian`: mono8 in frame `radar`, `PolarScan.to_cartesian` (row 0 = forward, column 0 =
left, the sensor at the centre), pixel = round(255 · intensity). `/map` and `/map/local` are built
by `mapping.occupancy_grid` as in `map_server`; a new `/map/local` is written once the estimate
moved `update_distance_m` from the last window's centre.

Every message's bag timestamp is its header stamp (ns); `/map` is stamped with the bag's first
message. `/map` and `/map/local` are offered as latched (reliable, transient local), so
`ros2 bag play` serves them as `map_server` does. Covariances are 6x6 row-major as on the live
topics (docs/contracts.md §4). A run that recorded the live nodes (the demo) passes their messages
as `recorded`: those topics are copied as recorded instead of generated from the estimates.
"""

from __future__ import annotations

import heapq
import shutil
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from radar_lidar_loc.atomic_files import replace_directory
from radar_lidar_loc.datasets.session import (
    FRAME_BASE,
    FRAME_MAP,
    FRAME_RADAR,
    TOPIC_GT,
    TOPIC_RADAR,
    TOPIC_TYPES,
    _header,
    _pose_msg,
    _typestore,
)
from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2, cov3_to_ros6x6, quaternion_to_yaw, ros6x6_to_cov3, yaw_to_quaternion
from radar_lidar_loc.mapping.occupancy_grid import (
    FULL_MAP_RESOLUTION_M,
    LOCAL_UPDATE_DISTANCE_M,
    LOCAL_WINDOW_RESOLUTION_M,
    LOCAL_WINDOW_SIZE_M,
    local_window_due,
    occupancy_grid_msg,
)
from radar_lidar_loc.radar import decode_image
from radar_lidar_loc.tracking.localizer import STATUS_LOST, VELOCITY_VARIANCES

TOPIC_CARTESIAN = "/radar/cartesian"
TOPIC_MAP = "/map"
TOPIC_MAP_LOCAL = "/map/local"
TOPIC_POSE = "/radar_pose"
TOPIC_RADAR_ODOM = "/radar_odom"
TOPIC_DIAGNOSTICS = "/diagnostics"
TOPIC_TF = "/tf"

RESULT_TOPICS: dict[str, str] = {
    TOPIC_RADAR: TOPIC_TYPES[TOPIC_RADAR],
    TOPIC_CARTESIAN: "sensor_msgs/msg/Image",
    TOPIC_GT: TOPIC_TYPES[TOPIC_GT],
    TOPIC_MAP: "nav_msgs/msg/OccupancyGrid",
    TOPIC_MAP_LOCAL: "nav_msgs/msg/OccupancyGrid",
    TOPIC_POSE: "geometry_msgs/msg/PoseWithCovarianceStamped",
    TOPIC_RADAR_ODOM: "nav_msgs/msg/Odometry",
    TOPIC_DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
    TOPIC_TF: "tf2_msgs/msg/TFMessage",
}
# What the live tracker publishes and a recording of it may hold (`pose_recorder --bag`).
LIVE_TOPICS = (TOPIC_POSE, TOPIC_RADAR_ODOM, TOPIC_DIAGNOSTICS)
LATCHED_TOPICS = (TOPIC_MAP, TOPIC_MAP_LOCAL)

# diagnostic_msgs/DiagnosticStatus levels.
LEVEL_OK, LEVEL_WARN = 0, 1

RawMessage = tuple[str, str, int, bytes]  # (topic, message type, bag timestamp ns, CDR bytes)


@dataclass
class ResultBagConfig:
    """How a result bag shows the run.

    cartesian_resolution_m, cartesian_width_px: the display image `/radar/cartesian` (m per pixel,
      pixels per side; 0.25 m x 600 px shows 75 m around the radar).
    local_window_size_m, local_window_resolution_m, update_distance_m, full_map_resolution_m:
      `/map/local` and `/map` as `map_server` serves them (its defaults, `MapServerConfig`).
    compress: zstd chunk compression of the mcap file.
    """

    cartesian_resolution_m: float = 0.25
    cartesian_width_px: int = 600
    local_window_size_m: float = LOCAL_WINDOW_SIZE_M
    local_window_resolution_m: float = LOCAL_WINDOW_RESOLUTION_M
    update_distance_m: float = LOCAL_UPDATE_DISTANCE_M
    full_map_resolution_m: float = FULL_MAP_RESOLUTION_M
    compress: bool = True

    def __post_init__(self) -> None:
        for name in ("cartesian_resolution_m", "local_window_size_m", "local_window_resolution_m",
                     "full_map_resolution_m"):
            if not getattr(self, name) > 0:
                raise BadInputError(f"result bag {name} must be positive, got {getattr(self, name)}")
        if self.cartesian_width_px < 1 or self.update_distance_m < 0:
            raise BadInputError(f"result bag cartesian_width_px must be >= 1 and update_distance_m >= 0, got "
                                f"{self.cartesian_width_px}, {self.update_distance_m}")


@dataclass
class Estimate:
    """One pose the localizer gave, for the result bag.

    stamp_ns: the radar scan's stamp (ns); pose: base_link in map (m, rad); covariance (3, 3) over
    (x m, y m, yaw rad); velocity: (vx m/s, vy m/s, wz rad/s) of base_link in its own frame, None
    when unknown (no `/radar_odom` then); level, message, values: the scan's `/diagnostics` status
    (level None: no status).
    """

    stamp_ns: int
    pose: Pose2
    covariance: np.ndarray
    velocity: tuple[float, float, float] | None = None
    level: int | None = None
    message: str = ""
    values: dict[str, str] = field(default_factory=dict)

    @staticmethod
    def from_track_result(res: Any) -> Estimate:
        """A `tracking.localizer.TrackResult` -> its estimate with the scan's status."""
        if res.status == STATUS_LOST:
            level, message = LEVEL_WARN, f"lost: {res.loss_reason}" if res.loss_reason else "lost"
        elif res.map_missing:
            level, message = LEVEL_WARN, "dead reckoning: no map around the vehicle"
        else:
            level, message = LEVEL_OK, "tracking"
        cov = np.asarray(res.covariance, dtype=np.float64)
        values = {"status": res.status, "motion_prior": res.motion_prior or "none",
                  "runtime_ms": f"{res.runtime_ms:.2f}",
                  "position_std_m": f"{np.sqrt(max(cov[0, 0], cov[1, 1])):.4f}",
                  "yaw_std_deg": f"{np.degrees(np.sqrt(cov[2, 2])):.4f}",
                  "failed_matches_in_row": str(res.failures_in_row), "lost_scans": str(res.lost_scans),
                  "relocalizations": str(res.relocalizations), "relocalized": str(bool(res.relocalized)),
                  "map_missing": str(bool(res.map_missing)), "loss_reason": res.loss_reason}
        if res.match is not None:
            values["match_confidence"] = f"{res.match.confidence:.4f}"
        if res.update is not None:
            values["update_accepted"] = str(bool(res.update.accepted))
            values["innovation_mahalanobis_sq"] = f"{res.update.mahalanobis_sq:.3f}"
        vx, vy, wz = (float(v) for v in res.velocity)
        return Estimate(int(res.stamp_ns), res.pose, cov, (vx, vy, wz), level, message, values)


class BagWriter:
    """A rosbag2 directory (mcap, version 9) written topic by topic from CDR bytes: connections are
    added on a topic's first message with the typestore's definition (so other tools decode it).
    `path` must not exist. Use as a context manager; `counts` holds messages per topic."""

    def __init__(self, path: str | Path, compress: bool = True, latched: Iterable[str] = ()) -> None:
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

        self.path = Path(path)
        if self.path.exists():
            raise BadInputError(f"bag {self.path} already exists: choose another path or remove it")
        self.typestore = _typestore()
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        if compress:
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._latched = set(latched)
        self._conns: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self._writer.open()

    def write_raw(self, topic: str, msgtype: str, stamp_ns: int, data: bytes) -> None:
        """One serialized (CDR) message at bag time `stamp_ns` (ns)."""
        conn = self._conns.get(topic)
        if conn is None:
            if msgtype not in self.typestore.types:
                raise BadInputError(f"topic {topic}: message type {msgtype} is unknown to the ROS 2 Jazzy typestore")
            qos = [_latched_qos()] if topic in self._latched else []
            conn = self._conns[topic] = self._writer.add_connection(topic, msgtype, typestore=self.typestore,
                                                                    offered_qos_profiles=qos)
        elif conn.msgtype != msgtype:
            raise BadInputError(f"topic {topic} has type {conn.msgtype} in this bag, not {msgtype}")
        self._writer.write(conn, int(stamp_ns), data)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def write(self, topic: str, msgtype: str, stamp_ns: int, msg: Any) -> None:
        """One rosbags message object."""
        self.write_raw(topic, msgtype, stamp_ns, bytes(self.typestore.serialize_cdr(msg, msgtype)))

    def close(self) -> None:
        self._writer.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - after a failure the half-written bag is deleted anyway
            if exc_type is None:
                raise


def _latched_qos() -> Any:
    """Reliable + transient local, depth 1: `map_server`'s latched grids."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    zero = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, zero, zero,
               QosLiveliness.AUTOMATIC, zero, False)


# ---------------------------------------------------------------------------------------- messages
def _pose_with_covariance(ts: Any, e: Estimate) -> Any:
    return ts.types["geometry_msgs/msg/PoseWithCovariance"](pose=_pose_msg(ts, e.pose),
                                                            covariance=cov3_to_ros6x6(e.covariance))


def _radar_pose_msg(ts: Any, e: Estimate) -> Any:
    return ts.types[RESULT_TOPICS[TOPIC_POSE]](header=_header(ts, e.stamp_ns, FRAME_MAP),
                                              pose=_pose_with_covariance(ts, e))


def _radar_odom_msg(ts: Any, e: Estimate) -> Any:
    """As the tracker publishes /radar_odom: map -> base_link, twist in base_link."""
    t = ts.types
    vx, vy, wz = e.velocity or (0.0, 0.0, 0.0)
    v3 = t["geometry_msgs/msg/Vector3"]
    twist = t["geometry_msgs/msg/TwistWithCovariance"](
        twist=t["geometry_msgs/msg/Twist"](linear=v3(x=vx, y=vy, z=0.0), angular=v3(x=0.0, y=0.0, z=wz)),
        covariance=cov3_to_ros6x6(np.diag(VELOCITY_VARIANCES)))
    return t[RESULT_TOPICS[TOPIC_RADAR_ODOM]](header=_header(ts, e.stamp_ns, FRAME_MAP), child_frame_id=FRAME_BASE,
                                              pose=_pose_with_covariance(ts, e), twist=twist)


def _tf_msg(ts: Any, e: Estimate) -> Any:
    t = ts.types
    qx, qy, qz, qw = yaw_to_quaternion(e.pose.yaw)
    transform = t["geometry_msgs/msg/Transform"](
        translation=t["geometry_msgs/msg/Vector3"](x=float(e.pose.x), y=float(e.pose.y), z=0.0),
        rotation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))
    stamped = t["geometry_msgs/msg/TransformStamped"](header=_header(ts, e.stamp_ns, FRAME_MAP),
                                                      child_frame_id=FRAME_BASE, transform=transform)
    return t[RESULT_TOPICS[TOPIC_TF]](transforms=[stamped])


def _diagnostics_msg(ts: Any, e: Estimate, name: str) -> Any:
    t = ts.types
    status = t["diagnostic_msgs/msg/DiagnosticStatus"](
        level=int(e.level or 0), name=name, message=e.message, hardware_id="",
        values=[t["diagnostic_msgs/msg/KeyValue"](key=k, value=str(v)) for k, v in sorted(e.values.items())])
    return t[RESULT_TOPICS[TOPIC_DIAGNOSTICS]](header=_header(ts, e.stamp_ns, ""), status=[status])


def _cartesian_msg(ts: Any, image: np.ndarray, stamp_ns: int) -> Any:
    """A float image in [0, 1] -> mono8 sensor_msgs/Image in frame `radar`."""
    pixels = np.rint(np.clip(image, 0.0, 1.0) * 255.0).astype(np.uint8)
    h, w = pixels.shape
    return ts.types["sensor_msgs/msg/Image"](header=_header(ts, stamp_ns, FRAME_RADAR), height=h, width=w,
                                             encoding="mono8", is_bigendian=0, step=w, data=pixels.reshape(-1))


# ---------------------------------------------------------------------------------------- writing
def write_result_bag(path: str | Path, session: Any, store: Any, estimates: Sequence[Estimate], *,
                     recorded: Sequence[RawMessage] = (), config: ResultBagConfig | None = None,
                     overwrite: bool = False, diagnostics_name: str = "localizer",
                     until_ns: int | None = None) -> dict[str, int]:
    """Write the result bag (module docstring) of a run over `session` (`datasets.Session`) on the
    map `store` (`mapping.MapStore`) -> messages per topic.

    estimates: the run's poses (any order); `recorded`: messages of the live nodes (topics of
    `LIVE_TOPICS`), copied instead of the ones the estimates would give; `diagnostics_name`: the
    status name of the estimates' `/diagnostics`; `until_ns`: the session's messages after this
    time (ns) are left out (a run that stopped early, `--max-frames`). The bag is built beside
    `path` and moved into place when complete; an existing `path` is replaced only with `overwrite`.
    """
    cfg = config or ResultBagConfig()
    path = Path(path)
    if path.exists() and not overwrite:
        raise BadInputError(f"result bag {path} already exists: choose another path or pass --force")
    if path.exists() and not path.is_dir():
        raise BadInputError(f"result bag {path} exists and is not a directory: remove it first")
    if not estimates and not recorded:
        raise BadInputError(f"no estimates to write into the result bag {path}: the localizer gave no pose")
    for topic, msgtype, _, _ in recorded:
        if RESULT_TOPICS.get(topic) != msgtype:
            raise BadInputError(f"recorded topic {topic} ({msgtype}) is not one a result bag holds "
                                f"({', '.join(f'{t} {m}' for t, m in RESULT_TOPICS.items())})")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent))
    try:
        built = tmp / path.name
        with BagWriter(built, compress=cfg.compress, latched=LATCHED_TOPICS) as bag:
            _fill(bag, session, store, sorted(estimates, key=lambda e: e.stamp_ns), recorded, cfg, diagnostics_name,
                  until_ns)
        counts = dict(bag.counts)
        replace_directory(built, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return counts


def _fill(bag: BagWriter, session: Any, store: Any, estimates: list[Estimate], recorded: Sequence[RawMessage],
          cfg: ResultBagConfig, diagnostics_name: str, until_ns: int | None) -> None:
    """Every message in time order: the session's, the estimates', the recorded ones."""
    ts = bag.typestore
    live = {topic for topic, _, _, _ in recorded}
    stop = None if until_ns is None else int(until_ns) + 1  # rosbags' stop is exclusive
    # Ties: the session's scan first, then what was estimated from it.
    events: Iterator[tuple[int, int, Any]] = heapq.merge(
        ((stamp, 0, (topic, msgtype, raw))
         for topic, msgtype, stamp, raw in session.raw_messages([TOPIC_RADAR, TOPIC_GT], stop_ns=stop)),
        ((e.stamp_ns, 1, e) for e in estimates),
        ((stamp, 2, (topic, msgtype, raw)) for topic, msgtype, stamp, raw in sorted(recorded, key=lambda m: m[2])),
        key=lambda ev: (ev[0], ev[1]))
    first = True
    last_centre: tuple[float, float] | None = None
    for stamp, kind, item in events:
        if first:  # the whole map, as map_server sends it at start
            full = store.full_map(cfg.full_map_resolution_m)
            bag.write(TOPIC_MAP, RESULT_TOPICS[TOPIC_MAP], stamp,
                      occupancy_grid_msg(full, FRAME_MAP, stamp, ts.types.__getitem__))
            first = False
        if kind == 0:
            topic, msgtype, raw = item
            bag.write_raw(topic, msgtype, stamp, raw)
            if topic == TOPIC_RADAR:
                msg: Any = ts.deserialize_cdr(raw, msgtype)
                try:
                    scan = decode_image(msg.encoding, int(msg.height), int(msg.width), int(msg.step),
                                        msg.data, "oxford", session.info.radar, stamp // 1000)
                except BadInputError as exc:
                    raise BadInputError(f"session {session.path}: radar message at {stamp} ns: {exc}") from exc
                image = scan.to_cartesian(cfg.cartesian_resolution_m, cfg.cartesian_width_px)
                bag.write(TOPIC_CARTESIAN, RESULT_TOPICS[TOPIC_CARTESIAN], stamp, _cartesian_msg(ts, image, stamp))
        elif kind == 1:
            e: Estimate = item
            if local_window_due(last_centre, e.pose.x, e.pose.y, cfg.update_distance_m):
                grid = store.occupancy_grid_window(e.pose.x, e.pose.y, cfg.local_window_size_m,
                                                   cfg.local_window_resolution_m)
                bag.write(TOPIC_MAP_LOCAL, RESULT_TOPICS[TOPIC_MAP_LOCAL], stamp,
                          occupancy_grid_msg(grid, FRAME_MAP, stamp, ts.types.__getitem__))
                last_centre = (e.pose.x, e.pose.y)
            bag.write(TOPIC_TF, RESULT_TOPICS[TOPIC_TF], stamp, _tf_msg(ts, e))
            if TOPIC_POSE not in live:
                bag.write(TOPIC_POSE, RESULT_TOPICS[TOPIC_POSE], stamp, _radar_pose_msg(ts, e))
            if TOPIC_RADAR_ODOM not in live and e.velocity is not None:
                bag.write(TOPIC_RADAR_ODOM, RESULT_TOPICS[TOPIC_RADAR_ODOM], stamp, _radar_odom_msg(ts, e))
            if TOPIC_DIAGNOSTICS not in live and e.level is not None:
                bag.write(TOPIC_DIAGNOSTICS, RESULT_TOPICS[TOPIC_DIAGNOSTICS], stamp,
                          _diagnostics_msg(ts, e, diagnostics_name))
        else:
            topic, msgtype, raw = item
            bag.write_raw(topic, msgtype, stamp, raw)


# ---------------------------------------------------------------------------------------- recordings
def read_recording(path: str | Path) -> tuple[list[Estimate], list[RawMessage]]:
    """A recording of the live nodes (`ros.pose_recorder --bag`): the estimates of its
    `/radar_pose` (pose and covariance) and all its messages of `LIVE_TOPICS`, to pass to
    `write_result_bag`. Raises `BadInputError` when the bag cannot be read or has no `/radar_pose`."""
    from rosbags.rosbag2 import Reader

    path = Path(path)
    if not (path / "metadata.yaml").is_file():
        raise BadInputError(f"recording {path} is not a rosbag2 directory (no metadata.yaml): did the recorder run?")
    ts = _typestore()
    estimates: list[Estimate] = []
    raw: list[RawMessage] = []
    try:
        with Reader(path) as reader:
            conns = [c for c in reader.connections if c.topic in LIVE_TOPICS]
            for conn, stamp, data in reader.messages(connections=conns):
                raw.append((conn.topic, conn.msgtype, int(stamp), bytes(data)))
                if conn.topic == TOPIC_POSE:
                    pose_msg: Any = ts.deserialize_cdr(data, conn.msgtype)
                    p, o = pose_msg.pose.pose.position, pose_msg.pose.pose.orientation
                    estimates.append(Estimate(int(stamp), Pose2(p.x, p.y, quaternion_to_yaw(o.x, o.y, o.z, o.w)),
                                              ros6x6_to_cov3(pose_msg.pose.covariance)))
    except Exception as exc:  # rosbags raises several types for unreadable bags
        if isinstance(exc, BadInputError):
            raise
        raise BadInputError(f"recording {path} cannot be read ({type(exc).__name__}: {exc})") from exc
    if not estimates:
        raise BadInputError(f"recording {path} holds no {TOPIC_POSE}: the tracker published no pose")
    return estimates, raw
