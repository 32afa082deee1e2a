"""Scoring a recorded trajectory against a session's ground truth (demo, end-to-end test).

Poses are (N, 3) arrays of base_link in the map frame (x m, y m, yaw rad); stamps in ns.
"""

from __future__ import annotations

import numpy as np

from radar_lidar_loc.evaluation.metrics import path_length, pose_errors, rmse
from radar_lidar_loc.geometry import Pose2, interpolate_poses


def dead_reckoning(odom_stamps: np.ndarray, odom_poses: np.ndarray, start: Pose2, start_ns: int,
                   stamps: np.ndarray) -> np.ndarray:
    """Odometry-only trajectory: the odometry's motion since `start_ns` applied to `start`.

    map <- base(t) = start  @  (odom <- base(t0))^-1 @ (odom <- base(t)); returns (M, 3).
    """
    o0 = Pose2.from_array(interpolate_poses(odom_stamps, odom_poses, np.array([start_ns]))[0])
    odo = interpolate_poses(odom_stamps, odom_poses, np.asarray(stamps))
    anchor = start @ o0.inverse()
    return np.array([(anchor @ Pose2.from_array(p)).as_array() for p in odo]).reshape(-1, 3)


def score(stamps: np.ndarray, estimate: np.ndarray, gt_stamps: np.ndarray, gt_poses: np.ndarray) -> dict:
    """Translation/rotation RMSE, max error and distance of an estimate at `stamps`."""
    truth = interpolate_poses(gt_stamps, gt_poses, np.asarray(stamps))
    trans, rot = pose_errors(estimate, truth)
    return {
        "frames": int(len(stamps)),
        "distance_m": round(path_length(truth), 2),
        "rmse_translation_m": round(rmse(trans), 4),
        "rmse_rotation_deg": round(rmse(rot), 4),
        "max_translation_error_m": round(float(trans.max()) if trans.size else float("nan"), 4),
        "median_translation_error_m": round(float(np.median(trans)) if trans.size else float("nan"), 4),
    }


def errors_over_time(stamps: np.ndarray, estimate: np.ndarray, gt_stamps: np.ndarray,
                     gt_poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-pose translation (m) and rotation (deg) errors."""
    return pose_errors(estimate, interpolate_poses(gt_stamps, gt_poses, np.asarray(stamps)))
