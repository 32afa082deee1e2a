"""The EKF against a hand-computed two-step example, its gate, angle wrapping and NEES."""

from __future__ import annotations

import math

import numpy as np
import pytest

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.tracking.filter import FilterConfig, PoseEKF, nees


def test_two_step_example_by_hand():
    cfg = FilterConfig(odom_trans_per_m=0.05, odom_trans_floor_m=0.05, odom_yaw_per_rad=0.05,
                       odom_yaw_per_m=0.002, odom_yaw_floor_rad=0.002)
    ekf = PoseEKF(cfg)
    ekf.initialize(Pose2(0.0, 0.0, 0.0), np.diag([1.0, 1.0, 0.1]))
    # Step 1: predict u = (1, 0, 0). F = [[1,0,0],[0,1,1],[0,0,1]] at yaw 0;
    # Q = diag(0.1^2, 0.1^2, 0.004^2); P = F P F' + Q = [[1.01,0,0],[0,1.11,0.1],[0,0.1,0.100016]].
    ekf.predict((1.0, 0.0, 0.0))
    assert ekf.pose.as_array() == pytest.approx([1.0, 0.0, 0.0])
    p1 = np.array([[1.01, 0.0, 0.0], [0.0, 1.11, 0.1], [0.0, 0.1, 0.100016]])
    assert ekf.covariance == pytest.approx(p1, abs=1e-12)
    # Update with z = (1.5, 0.2, 0.05), R = diag(0.25, 0.25, 0.01).
    # x-axis is decoupled: K_xx = 1.01 / 1.26; x = 1 + 0.5 * 1.01 / 1.26.
    # (y, yaw) block: S = [[1.36, 0.1], [0.1, 0.110016]], K = P_blk S^-1.
    out = ekf.update(Pose2(1.5, 0.2, 0.05), np.diag([0.25, 0.25, 0.01]))
    assert out.accepted
    det = 1.36 * 0.110016 - 0.01
    s_inv = np.array([[0.110016, -0.1], [-0.1, 1.36]]) / det
    pb = np.array([[1.11, 0.1], [0.1, 0.100016]])
    k = pb @ s_inv
    yb = k @ np.array([0.2, 0.05])
    assert ekf.pose.as_array() == pytest.approx([1.0 + 0.5 * 1.01 / 1.26, yb[0], yb[1]], abs=1e-9)
    assert out.mahalanobis_sq == pytest.approx(0.5 ** 2 / 1.26 + np.array([0.2, 0.05]) @ s_inv @ [0.2, 0.05])
    pb_post = (np.eye(2) - k) @ pb
    assert ekf.covariance[0, 0] == pytest.approx(1.01 - 1.01 ** 2 / 1.26)
    assert ekf.covariance[1:, 1:] == pytest.approx(pb_post, abs=1e-9)
    # Step 2: predict u = (2, 0, 0.1) from yaw = yb[1]: position moves along the heading.
    x1 = ekf.pose
    ekf.predict((2.0, 0.0, 0.1))
    assert ekf.pose.x == pytest.approx(x1.x + 2.0 * math.cos(x1.yaw))
    assert ekf.pose.y == pytest.approx(x1.y + 2.0 * math.sin(x1.yaw))
    assert ekf.pose.yaw == pytest.approx(x1.yaw + 0.1)


def test_gate_rejects_outlier_and_keeps_state():
    ekf = PoseEKF()
    ekf.initialize(Pose2(10.0, 5.0, 0.3), np.diag([0.04, 0.04, 0.001]))
    before, cov = ekf.pose, ekf.covariance
    out = ekf.update(Pose2(14.0, 5.0, 0.3), np.diag([0.01, 0.01, 0.0001]))
    assert not out.accepted and out.mahalanobis_sq > ekf.cfg.gate_threshold
    assert ekf.pose == before and np.array_equal(ekf.covariance, cov)
    assert ekf.update(Pose2(10.1, 5.05, 0.31), np.diag([0.01, 0.01, 0.0001])).accepted


def test_yaw_residual_wraps_across_pi():
    ekf = PoseEKF()
    ekf.initialize(Pose2(0.0, 0.0, math.pi - 0.01), np.diag([0.1, 0.1, 0.01]))
    out = ekf.update(Pose2(0.0, 0.0, -math.pi + 0.01), np.diag([0.1, 0.1, 0.01]))
    assert out.accepted and out.innovation[2] == pytest.approx(0.02)
    assert abs(abs(ekf.pose.yaw) - math.pi) < 0.011


def test_nees_is_consistent_on_simulated_drive():
    """Odometry with noise drawn from the model and pose fixes: mean NEES near 3 (3 dof)."""
    rng = np.random.default_rng(0)
    cfg = FilterConfig()
    ekf = PoseEKF(cfg)
    truth = Pose2(0.0, 0.0, 0.0)
    ekf.initialize(truth, np.diag([0.01, 0.01, 1e-4]))
    vals = []
    r = np.diag([0.3 ** 2, 0.3 ** 2, math.radians(0.5) ** 2])
    for _ in range(600):
        u = np.array([2.0, 0.0, rng.normal(0, 0.05)])
        truth = truth @ Pose2.from_array(u)
        # odometry noise with exactly the filter's model (in the body frame)
        q_body = np.diag([(cfg.odom_trans_per_m * 2 + cfg.odom_trans_floor_m) ** 2] * 2
                         + [(cfg.odom_yaw_per_rad * abs(u[2]) + cfg.odom_yaw_per_m * 2 + cfg.odom_yaw_floor_rad) ** 2])
        noisy = u + rng.multivariate_normal(np.zeros(3), q_body)
        ekf.predict(noisy)
        z = truth.as_array() + rng.multivariate_normal(np.zeros(3), r)
        ekf.update(Pose2.from_array(z), r)
        vals.append(nees(ekf.pose.as_array() - truth.as_array(), ekf.covariance))
    assert 2.2 < float(np.mean(vals)) < 3.9


def test_bad_initialization_rejected():
    ekf = PoseEKF()
    with pytest.raises(BadInputError):
        ekf.predict((1.0, 0.0, 0.0))
    with pytest.raises(BadInputError, match="positive definite"):
        ekf.initialize(Pose2(), np.diag([1.0, -1.0, 1.0]))
    with pytest.raises(BadInputError, match="NaN"):
        ekf.initialize(Pose2(float("nan"), 0.0, 0.0), np.eye(3))
    with pytest.raises(BadInputError, match="gate_probability"):
        FilterConfig(gate_probability=1.5)
