"""ROS message <-> core type conversions (`PolarScan`, `Pose2`, nanosecond stamps), validating
what comes in: a bad field raises `BadInputError` naming it."""

from __future__ import annotations

import importlib
import math

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseWithCovarianceStamped
from sensor_msgs.msg import Image

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import (
    Pose2,
    cov3_to_ros6x6,
    quaternion_to_yaw,
    ros6x6_to_cov3,
    yaw_to_quaternion,
)
from radar_lidar_loc.radar import PolarScan, RadarParams, decode_image, decode_png


def stamp_to_ns(stamp) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    """Integer nanoseconds -> builtin_interfaces/Time."""
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def message_class(name: str) -> type:
    """A message type name as rosbags and the bags spell it ("nav_msgs/msg/OccupancyGrid") -> the
    rclpy message class, for the core's message builders (e.g. `mapping.occupancy_grid`)."""
    package, kind, cls = name.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), cls)


def scan_from_image_msg(msg, layout: str, params: RadarParams) -> PolarScan:
    """sensor_msgs/Image -> PolarScan through the one decoder (`radar.decode_image`)."""
    return decode_image(msg.encoding, int(msg.height), int(msg.width), int(msg.step), msg.data, layout,
                        params, stamp_to_ns(msg.header.stamp) // 1000)


def scan_from_compressed_msg(msg, layout: str, params: RadarParams) -> PolarScan:
    """sensor_msgs/CompressedImage (PNG) -> PolarScan."""
    fmt = msg.format.lower()
    if "png" not in fmt:
        raise BadInputError(f"radar CompressedImage format '{msg.format}' is not supported: publish png")
    return decode_png(bytes(msg.data), layout, params, stamp_to_ns(msg.header.stamp) // 1000)


def image_msg_from_scan(scan: PolarScan, frame_id: str = "radar", stamp_ns: int | None = None) -> Image:
    """PolarScan -> sensor_msgs/Image in the Oxford layout (mono8, header stamp = middle azimuth)."""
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


def odom_from_msg(msg) -> tuple[int, Pose2]:
    """nav_msgs/Odometry -> (header stamp ns, base_link pose in the odom frame, m and rad).
    A non-finite pose raises `BadInputError`."""
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    if not all(math.isfinite(v) for v in (p.x, p.y, o.x, o.y, o.z, o.w)):
        raise BadInputError("/odom message with NaN or infinite pose")
    return stamp_to_ns(msg.header.stamp), Pose2(p.x, p.y, quaternion_to_yaw(o.x, o.y, o.z, o.w))
