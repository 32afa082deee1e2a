"""EKF on SE(2) (filterpy) for the base_link pose in the map frame.

State x = (x m, y m, yaw rad) of base_link in `map`. Prediction composes the state with a motion
increment u = (dx, dy, dyaw) expressed in the previous base_link frame (from wheel odometry, or
from a constant-velocity model when no odometry arrives); the process noise grows with the
distance travelled and the turn. Update: a direct pose measurement z (H = I) from the matcher,
with its covariance R, after a Mahalanobis gate on the innovation: d^2 = y' (H P H' + R)^-1 y
must be below the chi-square quantile for 3 degrees of freedom. Yaw residuals are wrapped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy.stats import chi2

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2, rot3, wrap_angle


@dataclass
class FilterConfig:
    """Noise model and gate of the EKF.

    Process noise per step, standard deviations in the previous base_link frame:
      translation: odom_trans_per_m * |dt| + odom_trans_floor_m (m), for x and y;
      yaw: odom_yaw_per_rad * |dyaw| + odom_yaw_per_m * |dt| + odom_yaw_floor_rad (rad).
    Constant-velocity prediction (no odometry) multiplies these by `cv_noise_scale`.
    gate_probability: chi-square quantile (3 dof) of the Mahalanobis gate (0.999 -> d^2 < 16.27).
    """

    odom_trans_per_m: float = 0.05
    odom_trans_floor_m: float = 0.05
    odom_yaw_per_rad: float = 0.05
    odom_yaw_per_m: float = 0.002
    odom_yaw_floor_rad: float = 0.002
    cv_noise_scale: float = 4.0
    gate_probability: float = 0.999

    def __post_init__(self) -> None:
        for name in ("odom_trans_per_m", "odom_trans_floor_m", "odom_yaw_per_rad", "odom_yaw_per_m",
                     "odom_yaw_floor_rad", "cv_noise_scale"):
            if getattr(self, name) < 0:
                raise BadInputError(f"parameter '{name}' must be >= 0, got {getattr(self, name)}")
        if not 0.5 < self.gate_probability < 1.0:
            raise BadInputError(f"parameter 'gate_probability' must be in (0.5, 1), got {self.gate_probability}")

    @property
    def gate_threshold(self) -> float:
        return float(chi2.ppf(self.gate_probability, 3))


def _residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    y = np.asarray(a, dtype=np.float64).reshape(3) - np.asarray(b, dtype=np.float64).reshape(3)
    y[2] = wrap_angle(y[2])
    return y.reshape(3, 1)


def motion_jacobian(yaw: float, u: np.ndarray) -> np.ndarray:
    """d(x @ u)/dx for state yaw and increment u = (dx, dy, dyaw) in the body frame."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[1.0, 0.0, -s * u[0] - c * u[1]],
                     [0.0, 1.0, c * u[0] - s * u[1]],
                     [0.0, 0.0, 1.0]])


@dataclass
class UpdateOutcome:
    """Result of one measurement update: accepted or rejected by the gate, and the innovation."""

    accepted: bool
    mahalanobis_sq: float
    innovation: np.ndarray  # (3,) z - x_prior, yaw wrapped


class PoseEKF:
    """SE(2) pose EKF around filterpy's `ExtendedKalmanFilter`."""

    def __init__(self, cfg: FilterConfig | None = None) -> None:
        self.cfg = cfg or FilterConfig()
        self.kf = ExtendedKalmanFilter(dim_x=3, dim_z=3)
        self.initialized = False

    # ------------------------------------------------------------------ state
    @property
    def pose(self) -> Pose2:
        return Pose2.from_array(self.kf.x.reshape(3))

    @property
    def covariance(self) -> np.ndarray:
        return np.array(self.kf.P, dtype=np.float64)

    def initialize(self, pose: Pose2, cov: np.ndarray) -> None:
        """Start (or restart) at `pose` (map frame) with covariance `cov` (3x3, positive definite)."""
        cov = np.asarray(cov, dtype=np.float64)
        if cov.shape != (3, 3) or not np.all(np.isfinite(cov)):
            raise BadInputError(f"initial covariance must be a finite 3x3 matrix, got shape {cov.shape}")
        cov = 0.5 * (cov + cov.T)
        if np.min(np.linalg.eigvalsh(cov)) <= 0:
            raise BadInputError("initial covariance must be positive definite")
        if not np.all(np.isfinite(pose.as_array())):
            raise BadInputError("initial pose contains NaN or infinite values")
        self.kf.x = pose.as_array().reshape(3, 1)
        self.kf.P = cov.copy()
        self.initialized = True

    # ------------------------------------------------------------------ predict
    def process_noise(self, u: np.ndarray, constant_velocity: bool) -> np.ndarray:
        """Q (3x3, map frame) for increment u (body frame of the state before the step)."""
        c = self.cfg
        dist = math.hypot(u[0], u[1])
        st = c.odom_trans_per_m * dist + c.odom_trans_floor_m
        sy = c.odom_yaw_per_rad * abs(u[2]) + c.odom_yaw_per_m * dist + c.odom_yaw_floor_rad
        if constant_velocity:
            st, sy = st * c.cv_noise_scale, sy * c.cv_noise_scale
        rot = rot3(float(self.kf.x[2, 0]))
        return rot @ np.diag([st * st, st * st, sy * sy]) @ rot.T

    def predict(self, u: np.ndarray | Pose2, constant_velocity: bool = False,
                noise_cov: np.ndarray | None = None) -> None:
        """x <- x @ u; P <- F P F' + Q. `u` = (dx m, dy m, dyaw rad) in the current body frame.

        `noise_cov`: the increment's own covariance (3x3 over u, body frame; e.g. radar odometry's)
        instead of the configured odometry noise model."""
        if not self.initialized:
            raise BadInputError("filter not initialized: set an initial pose first")
        u = u.as_array() if isinstance(u, Pose2) else np.asarray(u, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(u)):
            raise BadInputError("motion increment contains NaN or infinite values")
        yaw = float(self.kf.x[2, 0])
        self.kf.F = motion_jacobian(yaw, u)
        if noise_cov is None:
            self.kf.Q = self.process_noise(u, constant_velocity)
        else:
            q = np.asarray(noise_cov, dtype=np.float64)
            if q.shape != (3, 3) or not np.all(np.isfinite(q)):
                raise BadInputError(f"motion noise must be a finite 3x3 matrix, got shape {q.shape}")
            rot = rot3(yaw)
            self.kf.Q = rot @ (0.5 * (q + q.T)) @ rot.T
        new = (self.pose @ Pose2.from_array(u)).as_array()
        # filterpy's predict() applies F to x (linear); the motion is nonlinear, so set x ourselves
        # and let filterpy propagate the covariance with the Jacobian.
        self.kf.predict_x = lambda _u=0, _new=new: setattr(self.kf, "x", _new.reshape(3, 1))
        self.kf.predict()

    # ------------------------------------------------------------------ update
    def innovation(self, z: Pose2, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """(y, S, d^2) for measurement z with covariance r, without changing the state."""
        y = _residual(z.as_array(), self.kf.x).reshape(3)
        s = self.kf.P + np.asarray(r, dtype=np.float64)
        d2 = float(y @ np.linalg.solve(s, y))
        return y, s, d2

    def update(self, z: Pose2, r: np.ndarray, gate: bool = True) -> UpdateOutcome:
        """Fuse a pose measurement (map frame) with covariance r (3x3) unless the gate rejects it."""
        if not self.initialized:
            raise BadInputError("filter not initialized: set an initial pose first")
        r = 0.5 * (np.asarray(r, dtype=np.float64) + np.asarray(r, dtype=np.float64).T)
        if r.shape != (3, 3) or not np.all(np.isfinite(r)) or not np.all(np.isfinite(z.as_array())):
            raise BadInputError("measurement or its covariance is not finite 3x3")
        y, _, d2 = self.innovation(z, r)
        if gate and d2 > self.cfg.gate_threshold:
            return UpdateOutcome(False, d2, y)
        self.kf.update(z.as_array().reshape(3, 1), lambda _x: np.eye(3), lambda x: x, R=r, residual=_residual)
        self.kf.x[2, 0] = wrap_angle(float(self.kf.x[2, 0]))
        self.kf.P = 0.5 * (self.kf.P + self.kf.P.T)
        return UpdateOutcome(True, d2, y)


def nees(error: np.ndarray, cov: np.ndarray) -> float:
    """Normalised estimation error squared e' P^-1 e of a 3-vector error (yaw wrapped)."""
    e = np.asarray(error, dtype=np.float64).reshape(3).copy()
    e[2] = wrap_angle(e[2])
    return float(e @ np.linalg.solve(cov, e))
