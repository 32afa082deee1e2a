"""Trajectory error metrics (generic: any estimate against ground truth at the same stamps).

Poses are (N, 3) arrays of (x m, y m, yaw rad) in one frame (e.g. base_link in map).
"""

from __future__ import annotations

import numpy as np

from radar_lidar_loc.geometry import wrap_angle


def pose_errors(estimate: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-pose translation error (m) and absolute yaw error (deg), each (N,)."""
    est = np.asarray(estimate, dtype=np.float64).reshape(-1, 3)
    gt = np.asarray(truth, dtype=np.float64).reshape(-1, 3)
    if est.shape != gt.shape:
        raise ValueError(f"estimate {est.shape} and truth {gt.shape} differ in shape")
    trans = np.hypot(est[:, 0] - gt[:, 0], est[:, 1] - gt[:, 1])
    rot = np.degrees(np.abs(wrap_angle(est[:, 2] - gt[:, 2])))
    return trans, np.asarray(rot).reshape(-1)


def rmse(values: np.ndarray) -> float:
    v = np.asarray(values, dtype=np.float64)
    return float(np.sqrt(np.mean(v * v))) if v.size else float("nan")


def path_length(poses: np.ndarray) -> float:
    """Length (m) of the polyline through the poses' positions."""
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    return float(np.hypot(np.diff(p[:, 0]), np.diff(p[:, 1])).sum()) if len(p) > 1 else 0.0


def relative_motion(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """SE(2) motion a^-1 b (pose b in the frame of pose a), each (3,) -> (3,)."""
    c, s = np.cos(a[2]), np.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, float(wrap_angle(b[2] - a[2]))])


def runtime_summary(ms: list[float] | np.ndarray) -> dict:
    v = np.asarray(ms, dtype=np.float64)
    if not v.size:
        return {"median": float("nan"), "p95": float("nan")}
    return {"median": round(float(np.median(v)), 2), "p95": round(float(np.percentile(v, 95)), 2)}
