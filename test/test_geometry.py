"""SE(2) maths, quaternions and covariance conversions."""

import math

import numpy as np
import pytest

from radar_lidar_loc.geometry import (
    Pose2,
    cov3_to_ros6x6,
    interpolate_poses,
    quaternion_to_yaw,
    ros6x6_to_cov3,
    wrap_angle,
    yaw_to_quaternion,
)


def test_compose_inverse_and_points():
    a = Pose2(1.0, 2.0, math.pi / 2)
    b = Pose2(3.0, 0.0, 0.0)
    c = a @ b
    assert c.x == pytest.approx(1.0) and c.y == pytest.approx(5.0) and c.yaw == pytest.approx(math.pi / 2)
    ident = a @ a.inverse()
    assert np.allclose(ident.as_array(), 0.0, atol=1e-12)
    pts = np.array([[1.0, 0.0], [0.0, 1.0]])
    out = a.transform_points(pts)
    assert np.allclose(out, [[1.0, 3.0], [0.0, 2.0]])
    assert np.allclose(Pose2.from_matrix(a.as_matrix() @ b.as_matrix()).as_array(), c.as_array())


def test_interpolate_across_pi():
    a, b = Pose2(0, 0, math.pi - 0.1), Pose2(2, 0, -math.pi + 0.1)
    m = a.interpolate(b, 0.5)
    assert m.x == pytest.approx(1.0)
    assert abs(wrap_angle(m.yaw - math.pi)) < 1e-9
    out = interpolate_poses(np.array([0.0, 10.0]), np.array([a.as_array(), b.as_array()]), np.array([5.0, -1.0, 20.0]))
    assert out[0, 0] == pytest.approx(1.0) and abs(wrap_angle(out[0, 2] - math.pi)) < 1e-9
    assert np.allclose(out[1], a.as_array()) and np.allclose(out[2, :2], b.as_array()[:2])


def test_quaternion_round_trip_and_wrap():
    for yaw in np.linspace(-3.1, 3.1, 13):
        assert quaternion_to_yaw(*yaw_to_quaternion(yaw)) == pytest.approx(yaw)
    assert wrap_angle(3 * math.pi) == pytest.approx(-math.pi)
    assert -math.pi <= wrap_angle(7.0) < math.pi


def test_covariance_conversion_keeps_values_and_fills_unused_axes():
    cov3 = np.array([[0.5, 0.1, 0.02], [0.1, 0.4, 0.03], [0.02, 0.03, 0.01]])
    c6 = cov3_to_ros6x6(cov3).reshape(6, 6)
    assert c6[0, 0] == 0.5 and c6[0, 5] == 0.02 and c6[5, 1] == 0.03 and c6[5, 5] == 0.01
    assert all(c6[k, k] > 0 for k in (2, 3, 4))
    assert np.allclose(ros6x6_to_cov3(c6.reshape(36)), cov3)
    with pytest.raises(ValueError):
        cov3_to_ros6x6(np.eye(2))
