"""SE(2) poses, yaw <-> quaternion, angle wrapping and covariance conversions.

All maths follows REP-103: x forward, y left, yaw counter-clockwise, metres and radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import overload

import numpy as np

# Variance given to the unused 3D axes (z, roll, pitch) of a 2D estimate: small and positive, so
# consumers that invert the covariance (robot_localization, RViz ellipses) never meet a zero.
UNUSED_AXIS_VARIANCE = 1e-6


@overload
def wrap_angle(angle: float) -> float: ...
@overload
def wrap_angle(angle: np.ndarray) -> np.ndarray: ...
def wrap_angle(angle: float | np.ndarray) -> float | np.ndarray:
    """Wrap radians to [-pi, pi)."""
    wrapped = (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped


@dataclass(frozen=True)
class Pose2:
    """A rigid SE(2) transform `parent <- child`: position (m) and yaw (rad) of the child frame.

    `a @ b` composes: if `a` is the pose of frame B in frame A and `b` the pose of C in B, the
    result is the pose of C in A.
    """

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0

    def __matmul__(self, other: Pose2) -> Pose2:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Pose2(
            self.x + c * other.x - s * other.y,
            self.y + s * other.x + c * other.y,
            float(wrap_angle(self.yaw + other.yaw)),
        )

    def inverse(self) -> Pose2:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Pose2(-c * self.x - s * self.y, s * self.x - c * self.y, float(wrap_angle(-self.yaw)))

    def transform_points(self, points: np.ndarray) -> np.ndarray:
        """Map (N, 2) points from the child frame into the parent frame (metres)."""
        pts = np.asarray(points, dtype=np.float64)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        out = np.empty_like(pts)
        out[:, 0] = self.x + c * pts[:, 0] - s * pts[:, 1]
        out[:, 1] = self.y + s * pts[:, 0] + c * pts[:, 1]
        return out

    def as_array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.yaw], dtype=np.float64)

    @staticmethod
    def from_array(values: np.ndarray | list | tuple) -> Pose2:
        return Pose2(float(values[0]), float(values[1]), float(wrap_angle(float(values[2]))))

    def as_matrix(self) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, -s, self.x], [s, c, self.y], [0.0, 0.0, 1.0]])

    @staticmethod
    def from_matrix(m: np.ndarray) -> Pose2:
        return Pose2(float(m[0, 2]), float(m[1, 2]), math.atan2(m[1, 0], m[0, 0]))

    def interpolate(self, other: Pose2, t: float) -> Pose2:
        """Pose a fraction t in [0, 1] of the way from self to other (linear in x, y and yaw)."""
        dyaw = float(wrap_angle(other.yaw - self.yaw))
        return Pose2(
            self.x + t * (other.x - self.x),
            self.y + t * (other.y - self.y),
            float(wrap_angle(self.yaw + t * dyaw)),
        )

    def distance(self, other: Pose2) -> float:
        """Euclidean distance between the two positions (m)."""
        return math.hypot(self.x - other.x, self.y - other.y)


def rot3(yaw: float) -> np.ndarray:
    """3x3 rotation of (x, y, yaw) vectors by `yaw` (rad): (x, y) rotated, yaw unchanged. Carries
    a covariance on (x, y, yaw) from a frame rotated by `yaw` into its parent."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def compose_jacobian_left(a: Pose2, b: Pose2) -> np.ndarray:
    """d(a @ b)/da (3x3) on (x, y, yaw)."""
    c, s = math.cos(a.yaw), math.sin(a.yaw)
    return np.array([[1.0, 0.0, -s * b.x - c * b.y], [0.0, 1.0, c * b.x - s * b.y], [0.0, 0.0, 1.0]])


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of a rotation by yaw (rad) about +z."""
    return (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rad, about +z) of a quaternion; roll and pitch are ignored."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def cov3_to_ros6x6(cov3: np.ndarray, unused_variance: float = UNUSED_AXIS_VARIANCE) -> np.ndarray:
    """SE(2) covariance over (x, y, yaw) -> ROS 6x6 row-major (x, y, z, roll, pitch, yaw), (36,)."""
    c = np.asarray(cov3, dtype=np.float64)
    if c.shape != (3, 3):
        raise ValueError(f"SE(2) covariance must be 3x3, got shape {c.shape}")
    out = np.zeros((6, 6))
    idx = [0, 1, 5]
    for i, a in enumerate(idx):
        for j, b in enumerate(idx):
            out[a, b] = c[i, j]
    for k in (2, 3, 4):
        out[k, k] = unused_variance
    return out.reshape(36)


def ros6x6_to_cov3(cov36) -> np.ndarray:
    """ROS 6x6 row-major covariance -> (3, 3) over (x, y, yaw)."""
    c = np.asarray(cov36, dtype=np.float64)
    if c.size != 36:
        raise ValueError(f"ROS covariance must have 36 entries, got {c.size}")
    c = c.reshape(6, 6)
    idx = [0, 1, 5]
    return c[np.ix_(idx, idx)].copy()


def body_velocity(earlier: Pose2, later: Pose2, dt_s: float) -> tuple[float, float, float]:
    """Mean velocity (vx m/s, vy m/s, wz rad/s) of a frame that moved from `earlier` to `later`
    (poses in one fixed frame) in `dt_s` seconds, expressed in the frame itself (body frame)."""
    if not dt_s > 0:
        raise ValueError(f"body_velocity needs a positive time step, got {dt_s}")
    step = earlier.inverse() @ later
    return (step.x / dt_s, step.y / dt_s, step.yaw / dt_s)


def velocity_around(pose_at, stamp_ns: int, window_s: float) -> tuple[float, float, float] | None:
    """Mean body-frame velocity (vx m/s, vy m/s, wz rad/s) over `window_s` centred on `stamp_ns`.

    pose_at: stamp (ns) -> Pose2 (one fixed frame, e.g. odometry) or None where unknown; returns
    None when either end is unknown.
    """
    half = int(window_s * 0.5e9)
    a, b = pose_at(stamp_ns - half), pose_at(stamp_ns + half)
    return None if a is None or b is None else body_velocity(a, b, window_s)


def interpolate_poses(stamps: np.ndarray, poses: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Poses (N, 3) at sorted `stamps` (any time unit) interpolated at `query` -> (M, 3).

    x and y linearly, yaw on the circle (through its unwrapped sequence); queries outside the
    stamps' range are clamped to the first/last pose.
    """
    stamps = np.asarray(stamps, dtype=np.float64)
    poses = np.asarray(poses, dtype=np.float64)
    q = np.asarray(query, dtype=np.float64)
    if len(stamps) == 0:
        raise ValueError("interpolate_poses needs at least one pose")
    yaw_unwrapped = np.unwrap(poses[:, 2])
    out = np.empty((len(q), 3))
    out[:, 0] = np.interp(q, stamps, poses[:, 0])
    out[:, 1] = np.interp(q, stamps, poses[:, 1])
    out[:, 2] = wrap_angle(np.interp(q, stamps, yaw_unwrapped))
    return out
