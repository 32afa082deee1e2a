"""Shared ROS 2 plumbing for the nodes: QoS, diagnostics, throttled logs, parameters, conversions.

Only modules under `radar_lidar_loc.ros` import rclpy; everything here is a thin adapter over the
core types (`PolarScan`, `Pose2`).
"""

from __future__ import annotations

import ctypes
import dataclasses
import math
import sys
import time
import typing
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseWithCovarianceStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

from radar_lidar_loc.config import load_config
from radar_lidar_loc.errors import BadInputError, RllError
from radar_lidar_loc.geometry import (
    Pose2,
    cov3_to_ros6x6,
    interpolate_poses,
    quaternion_to_yaw,
    ros6x6_to_cov3,
    velocity_around,
    yaw_to_quaternion,
)
from radar_lidar_loc.radar import PolarScan, RadarParams, decode_image, decode_png

# ---------------------------------------------------------------------------------------- QoS


def sensor_qos() -> QoSProfile:
    """Sensor data: best effort, keep last 5 (also matches reliable publishers)."""
    return qos_profile_sensor_data


def latest_sensor_qos() -> QoSProfile:
    """Sensor data where only the newest message matters: best effort, keep last 1 (a slow
    subscriber gets the newest scan, never a queue of old ones)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


def reliable_qos(depth: int = 10) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def latched_qos() -> QoSProfile:
    """Reliable + transient_local, depth 1: late subscribers get the last message (maps, poses)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


# Deep best-effort queue (matches reliable and best-effort publishers): ~5 s of 20 Hz odometry, so
# no message is dropped while a scan is being processed.
ODOM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
# Odometry further than this from a scan's stamp is not used (it is extrapolated up to this far:
# under load the player's and the driver's odometry arrive late, and a scan tracked without
# odometry after a gap of 1-2 s is predicted metres off).
ODOM_MAX_GAP_NS = 1_000_000_000

# ---------------------------------------------------------------------------------------- time


def stamp_to_ns(stamp) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int):
    from builtin_interfaces.msg import Time

    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


# ---------------------------------------------------------------------------------------- logs


class ThrottledLog:
    """At most one log line per key per `period_s`; says how many were suppressed meanwhile."""

    def __init__(self, node: Node, period_s: float = 5.0) -> None:
        self._node = node
        self._period = period_s
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def _emit(self, level: str, key: str, message: str) -> str | None:
        """The text to log now, or None while this key is throttled."""
        now = time.monotonic()
        key = f"{level}:{key}"
        if now - self._last.get(key, -math.inf) < self._period:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return None
        n = self._suppressed.pop(key, 0)
        suffix = f" ({n} similar suppressed)" if n else ""
        self._last[key] = now
        return message + suffix

    # One logger call site per level: rclpy refuses to change a call site's severity.
    def info(self, key: str, message: str) -> None:
        if (text := self._emit("info", key, message)) is not None:
            self._node.get_logger().info(text)

    def warn(self, key: str, message: str) -> None:
        if (text := self._emit("warning", key, message)) is not None:
            self._node.get_logger().warning(text)

    def error(self, key: str, message: str) -> None:
        if (text := self._emit("error", key, message)) is not None:
            self._node.get_logger().error(text)


# ---------------------------------------------------------------------------------------- diagnostics


class DiagnosticsReporter:
    """Counters and values of one node, published on `/diagnostics` at `rate_hz`.

    `level` follows diagnostic_msgs: OK, WARN, ERROR; `message` is a plain-language status
    ("waiting for map", "tracking").
    """

    OK = DiagnosticStatus.OK
    WARN = DiagnosticStatus.WARN
    ERROR = DiagnosticStatus.ERROR

    def __init__(self, node: Node, name: str, rate_hz: float = 1.0) -> None:
        self._node = node
        self._name = name
        self._pub = node.create_publisher(DiagnosticArray, "/diagnostics", reliable_qos(10))
        self.counters: dict[str, int] = {}
        self.values: dict[str, Any] = {}
        self.level = DiagnosticStatus.OK
        self.message = "starting"
        self._timer = node.create_timer(1.0 / rate_hz, self.publish)

    def count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def set(self, key: str, value: Any) -> None:
        self.values[key] = value

    def status(self, level: int, message: str) -> None:
        """Set the status; a change is published at once (a loss is seen when it happens, not up to
        a period later)."""
        changed = (level, message) != (self.level, self.message)
        self.level = level
        self.message = message
        if changed:
            self.publish()

    def publish(self) -> None:
        st = DiagnosticStatus()
        st.level = self.level  # diagnostic_msgs levels are single bytes (OK = b"\x00")
        st.name = f"{self._node.get_name()}: {self._name}"
        st.message = self.message
        st.hardware_id = self._node.get_fully_qualified_name()
        items = {**{k: str(v) for k, v in self.counters.items()}, **{k: _fmt(v) for k, v in self.values.items()}}
        st.values = [KeyValue(key=k, value=v) for k, v in sorted(items.items())]
        arr = DiagnosticArray()
        arr.header.stamp = self._node.get_clock().now().to_msg()
        arr.status = [st]
        self._pub.publish(arr)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


# ---------------------------------------------------------------------------------------- parameters


def _flatten_fields(cls: type, prefix: str = "") -> list[tuple[str, Any, Any]]:
    """(dotted name, default, type) of every leaf field of a (nested) config dataclass."""
    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        t = hints[f.name]
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        if dataclasses.is_dataclass(t):
            out.extend(_flatten_fields(t, f"{prefix}{f.name}."))
        else:
            out.append((f"{prefix}{f.name}", default, t))
    return out


def declare_config(node: Node, cls: type) -> Any:
    """Declare every field of config dataclass `cls` as a ROS parameter (dotted names for nested
    configs), read them back and validate through `load_config`. Raises `BadInputError` naming the
    parameter on a bad value."""
    nested: dict[str, Any] = {}
    for name, default, _t in _flatten_fields(cls):
        value = default if not isinstance(default, tuple) else list(default)
        node.declare_parameter(name, value, ParameterDescriptor(dynamic_typing=True))
        got = node.get_parameter(name).value
        d = nested
        parts = name.split(".")
        for p in parts[:-1]:
            d = d.setdefault(p, {})
        d[parts[-1]] = got
    return load_config(cls, nested)


def return_large_buffers_to_the_os(threshold_bytes: int = 1 << 20) -> None:
    """Keep allocations of `threshold_bytes` and more out of the heap (glibc `mallopt`).

    glibc raises its mmap threshold after large frees (up to 32 MB), so the 1.5-6 MB buffers of
    every radar scan end up on the heap and fragment it: in a 30 minute soak the global
    localizer's resident memory crept up 6.7 %. A fixed threshold keeps them mmapped, returned to
    the system when freed. No-op where glibc is not the C library.
    """
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-3, int(threshold_bytes))  # M_MMAP_THRESHOLD; setting it stops the adjustment
    except (OSError, AttributeError):
        pass


def run_node(make_node: Callable[[], Node], argv: list[str] | None = None) -> int:
    """rclpy boilerplate for `main()`: init, build the node, spin, shut down cleanly.

    A configuration or start-up `RllError` is printed as one line and the process exits 1.
    """
    return_large_buffers_to_the_os()
    rclpy.init(args=argv if argv is not None else sys.argv)
    node = None
    try:
        node = make_node()
        rclpy.spin(node)
    except RllError as exc:
        print(f"[radar_lidar_loc] fatal: {exc}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


# ---------------------------------------------------------------------------------------- conversions


def scan_from_image_msg(msg, layout: str, params: RadarParams) -> PolarScan:
    """sensor_msgs/Image -> PolarScan through the one decoder (`radar.decode_image`)."""
    return decode_image(msg.encoding, int(msg.height), int(msg.width), int(msg.step), bytes(msg.data), layout,
                        params, stamp_to_ns(msg.header.stamp) // 1000)


def scan_from_compressed_msg(msg, layout: str, params: RadarParams) -> PolarScan:
    """sensor_msgs/CompressedImage (PNG) -> PolarScan."""
    fmt = msg.format.lower()
    if "png" not in fmt:
        raise BadInputError(f"radar CompressedImage format '{msg.format}' is not supported: publish png")
    return decode_png(bytes(msg.data), layout, params, stamp_to_ns(msg.header.stamp) // 1000)


def image_msg_from_scan(scan: PolarScan, frame_id: str = "radar", stamp_ns: int | None = None):
    """PolarScan -> sensor_msgs/Image in the Oxford layout (mono8, header stamp = middle azimuth)."""
    from sensor_msgs.msg import Image

    raw = scan.to_oxford_array()
    msg = Image()
    msg.header.frame_id = frame_id
    msg.header.stamp = ns_to_stamp(stamp_ns if stamp_ns is not None else scan.stamp_us * 1000)
    msg.height, msg.width = raw.shape
    msg.encoding = "mono8"
    msg.is_bigendian = 0
    msg.step = raw.shape[1]
    msg.data = raw.tobytes()
    return msg


def pose_to_msg(pose: Pose2, cov3: np.ndarray, stamp, frame_id: str = "map") -> PoseWithCovarianceStamped:
    """Pose2 + (3,3) covariance -> PoseWithCovarianceStamped (6x6 row-major, z/roll/pitch small)."""
    msg = PoseWithCovarianceStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.pose.pose.position.x = float(pose.x)
    msg.pose.pose.position.y = float(pose.y)
    qx, qy, qz, qw = yaw_to_quaternion(pose.yaw)
    o = msg.pose.pose.orientation
    o.x, o.y, o.z, o.w = qx, qy, qz, qw
    msg.pose.covariance = [float(v) for v in cov3_to_ros6x6(cov3)]
    return msg


def pose_from_msg(msg: PoseWithCovarianceStamped, expected_frame: str = "map") -> tuple[Pose2, np.ndarray]:
    """Validate and convert a PoseWithCovarianceStamped; raises `BadInputError` naming the field."""
    if msg.header.frame_id != expected_frame:
        raise BadInputError(f"pose header.frame_id is '{msg.header.frame_id}', expected '{expected_frame}'")
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    vals = {"position.x": p.x, "position.y": p.y, "orientation.x": o.x, "orientation.y": o.y,
            "orientation.z": o.z, "orientation.w": o.w}
    for k, v in vals.items():
        if not math.isfinite(v):
            raise BadInputError(f"pose {k} is {v}: must be finite")
    norm = math.sqrt(o.x**2 + o.y**2 + o.z**2 + o.w**2)
    if abs(norm - 1.0) > 1e-2:
        raise BadInputError(f"pose orientation quaternion has norm {norm:.4f}, expected 1")
    cov = np.asarray(msg.pose.covariance, dtype=np.float64)
    if not np.all(np.isfinite(cov)):
        raise BadInputError("pose covariance contains NaN or inf")
    cov3 = ros6x6_to_cov3(cov)
    if np.any(np.diag(cov3) < 0):
        raise BadInputError(f"pose covariance has negative variances {np.diag(cov3).tolist()}")
    return Pose2(p.x, p.y, quaternion_to_yaw(o.x, o.y, o.z, o.w)), cov3


class OdometryHistory:
    """Recent wheel odometry (base_link in the odom frame) by stamp, as a node receives it.

    `at(stamp)` interpolates between the two messages around a scan's stamp (as the session
    reader does offline), or extrapolates at constant velocity from the last two when the scan is
    newer (messages of two topics arrive in any order), up to `ODOM_MAX_GAP_NS`. A stamp older
    than the newest message clears the history (a time jump: a replay restarted).
    """

    def __init__(self, keep_ns: int) -> None:
        self.keep_ns = int(keep_ns)
        self._odom: deque[tuple[int, Pose2]] = deque(maxlen=100_000)  # the cap only bounds memory

    def __len__(self) -> int:
        return len(self._odom)

    def clear(self) -> None:
        self._odom.clear()

    @property
    def last_stamp(self) -> int | None:
        return self._odom[-1][0] if self._odom else None

    def add_msg(self, msg) -> int:
        """Add a `nav_msgs/Odometry`; returns its stamp (ns). Non-finite poses: BadInputError."""
        p, o = msg.pose.pose.position, msg.pose.pose.orientation
        if not all(math.isfinite(v) for v in (p.x, p.y, o.x, o.y, o.z, o.w)):
            raise BadInputError("/odom message with NaN or infinite pose")
        stamp = stamp_to_ns(msg.header.stamp)
        self.add(stamp, Pose2(p.x, p.y, quaternion_to_yaw(o.x, o.y, o.z, o.w)))
        return stamp

    def add(self, stamp_ns: int, pose: Pose2) -> None:
        if self._odom and stamp_ns < self._odom[-1][0]:
            self._odom.clear()  # time jump: old odometry is of no use
        self._odom.append((stamp_ns, pose))
        while stamp_ns - self._odom[0][0] > self.keep_ns:
            self._odom.popleft()

    def due(self, stamp_ns: int) -> bool:
        """True when odometry is flowing but has not reached `stamp_ns` yet (it will shortly)."""
        last = self.last_stamp
        return last is not None and last < stamp_ns <= last + ODOM_MAX_GAP_NS

    def velocity(self, stamp_ns: int, window_s: float) -> tuple[float, float, float] | None:
        """base_link's mean velocity (vx m/s, vy m/s, wz rad/s; own frame) over `window_s` centred
        on `stamp_ns`; None when the odometry does not reach both ends."""
        return velocity_around(self.at, stamp_ns, window_s)

    def at(self, stamp_ns: int) -> Pose2 | None:
        """Odometry pose at `stamp_ns` (class docstring); None when missing or too far away."""
        if len(self._odom) < 2:
            return None
        (s0, p0), (s1, p1) = self._odom[-2], self._odom[-1]
        if stamp_ns > s1:
            if stamp_ns - s1 > ODOM_MAX_GAP_NS or s1 <= s0:
                return None
            step = p0.inverse() @ p1
            f = (stamp_ns - s1) / (s1 - s0)
            return p1 @ Pose2(step.x * f, step.y * f, step.yaw * f)
        first = self._odom[0][0]
        if stamp_ns < first - ODOM_MAX_GAP_NS:
            return None
        if stamp_ns <= first:
            return self._odom[0][1]
        # The bracketing pair, searched from the newest end (scans and carried poses are recent):
        # per scan this costs a few steps, not a pass over the whole history.
        j = len(self._odom) - 2
        while self._odom[j][0] > stamp_ns:
            j -= 1
        (sa, pa), (sb, pb) = self._odom[j], self._odom[j + 1]
        # Relative times, as the session reader: float64 cannot hold UNIX nanoseconds exactly.
        return Pose2.from_array(interpolate_poses(np.array([0.0, float(sb - sa)]),
                                                  np.array([pa.as_array(), pb.as_array()]),
                                                  np.array([float(stamp_ns - sa)]))[0])
