"""Wheel-like odometry simulated from ground truth, for evaluating on datasets that have none.

`rll convert ... --odometry-noise scale=1.05,yaw_bias_deg=0.29,sigma_m=0.02,seed=0` turns the
ground truth's relative motions into the `/odom` a drifting wheel odometry would give: every step
between consecutive ground-truth poses (base_link, REP-103: x forward, y left, yaw
counter-clockwise) becomes

    dx' = scale * dx + e_x,  dy' = scale * dy + e_y,  dyaw' = dyaw + yaw_bias + e_yaw

with e_x, e_y ~ N(0, sigma_m^2) and e_yaw ~ N(0, sigma_yaw^2) per radar scan period (a step of
another length dt gets the variance times dt / period and the bias times dt / period, so the
drift per second does not depend on the ground truth's rate; Oxford's ground truth is one pose
per scan, so there each step is one scan). The chain starts at the identity (`odom` = the first
pose). Covariances state the spec's own error budget per step (noise, the scale error on that
step's distance, the bias), propagated along the chain, so they grow as the drift does.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2

_MIN_VARIANCE = 1e-8  # per step: a covariance is never exactly zero (docs/contracts.md §4)


@dataclass(frozen=True)
class OdometryNoise:
    """Error model of simulated wheel odometry (see the module docstring).

    scale: factor on every step's translation (1.05 = 5 % too long); yaw_bias_deg: constant
    heading error added per radar scan period (degrees, counter-clockwise positive); sigma_m:
    standard deviation of the translation noise per scan period and axis (metres);
    sigma_yaw_deg: the same for heading (degrees); seed: of the noise.
    """

    scale: float = 1.0
    yaw_bias_deg: float = 0.0
    sigma_m: float = 0.0
    sigma_yaw_deg: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("scale", "yaw_bias_deg", "sigma_m", "sigma_yaw_deg"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise BadInputError(f"odometry noise {name} must be a finite number, got {v!r}")
        if not 0.5 <= self.scale <= 2.0:
            raise BadInputError(f"odometry noise scale must be in [0.5, 2] (a factor on distance), got {self.scale}")
        if self.sigma_m < 0 or self.sigma_yaw_deg < 0:
            raise BadInputError(f"odometry noise sigma_m and sigma_yaw_deg must be >= 0, got {self.sigma_m}, "
                                f"{self.sigma_yaw_deg}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise BadInputError(f"odometry noise seed must be a non-negative integer, got {self.seed!r}")

    @staticmethod
    def parse(text: str) -> OdometryNoise:
        """`key=value,key=value` (keys: scale, yaw_bias_deg, sigma_m, sigma_yaw_deg, seed; any
        subset, each at most once) -> OdometryNoise; `BadInputError` naming the bad part."""
        names = [f.name for f in fields(OdometryNoise)]
        usage = f"expected key=value pairs separated by commas, keys {', '.join(names)}"
        if not text or not text.strip():
            raise BadInputError(f"--odometry-noise is empty: {usage}")
        values: dict[str, Any] = {}  # float, but int for seed
        for part in text.split(","):
            key, sep, raw = part.partition("=")
            key, raw = key.strip(), raw.strip()
            if not sep or not key or not raw:
                raise BadInputError(f"--odometry-noise part {part.strip()!r} is not key=value: {usage}")
            if key not in names:
                raise BadInputError(f"--odometry-noise key {key!r} is unknown: use {', '.join(names)}")
            if key in values:
                raise BadInputError(f"--odometry-noise key {key!r} is given twice")
            try:
                values[key] = int(raw) if key == "seed" else float(raw)
            except ValueError as exc:
                kind = "a non-negative integer" if key == "seed" else "a number"
                raise BadInputError(f"--odometry-noise {key}={raw!r} is not {kind}") from exc
        try:
            return OdometryNoise(**values)
        except BadInputError as exc:
            raise BadInputError(f"--odometry-noise {text.strip()!r}: {exc}") from exc

    def to_dict(self) -> dict:
        return {k: (int(v) if k == "seed" else float(v)) for k, v in asdict(self).items()}


@dataclass
class SimulatedOdometry:
    """Odometry samples at the ground truth's stamps: `stamps_ns` (N,), `poses` (N, 3) of
    base_link in `odom`, `twists` (N, 3) vx, vy (m/s), wz (rad/s) in base_link over the step that
    ends at the sample, `pose_covs` / `twist_covs` (N, 3, 3) over (x, y, yaw)."""

    stamps_ns: np.ndarray
    poses: np.ndarray
    twists: np.ndarray
    pose_covs: np.ndarray
    twist_covs: np.ndarray


def simulate_odometry_from_poses(stamps_ns: np.ndarray, poses: np.ndarray, noise: OdometryNoise,
                                 scan_period_s: float) -> SimulatedOdometry:
    """Wheel-like odometry from ground-truth poses (N, 3) of base_link in `map` at `stamps_ns`
    (N,) int64 ns, strictly increasing; `scan_period_s` (the radar's, s) is the unit of the
    per-scan bias and noise."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    gt = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    if len(stamps) != len(gt) or len(stamps) < 2:
        raise BadInputError(f"simulated odometry needs >= 2 ground-truth poses with one stamp each, got "
                            f"{len(gt)} poses, {len(stamps)} stamps")
    if np.any(np.diff(stamps) <= 0):
        raise BadInputError("simulated odometry needs strictly increasing ground-truth stamps")
    if not scan_period_s > 0:
        raise BadInputError(f"scan period must be positive, got {scan_period_s}")
    rng = np.random.default_rng(noise.seed)
    n = len(stamps)
    bias = math.radians(noise.yaw_bias_deg)
    sigma_yaw = math.radians(noise.sigma_yaw_deg)
    out_p = np.zeros((n, 3))
    out_t = np.zeros((n, 3))
    covs = np.zeros((n, 3, 3))
    tcovs = np.zeros((n, 3, 3))
    covs[0] = np.eye(3) * _MIN_VARIANCE
    tcovs[0] = np.eye(3) * _MIN_VARIANCE
    pose = Pose2()
    cov = covs[0].copy()
    e = rng.standard_normal((n - 1, 3))  # drawn at once: the same seed gives the same noise whatever n
    for k in range(n - 1):
        dt = (stamps[k + 1] - stamps[k]) * 1e-9
        f = dt / scan_period_s
        step = Pose2.from_array(gt[k]).inverse() @ Pose2.from_array(gt[k + 1])
        sd_t = noise.sigma_m * math.sqrt(f)
        sd_yaw = sigma_yaw * math.sqrt(f)
        meas = Pose2(noise.scale * step.x + sd_t * e[k, 0], noise.scale * step.y + sd_t * e[k, 1],
                     step.yaw + bias * f + sd_yaw * e[k, 2])
        # The step's error budget: noise + what the scale error does to this step + the bias.
        dist = math.hypot(meas.x, meas.y)
        scale_err = abs(noise.scale - 1.0) / noise.scale * dist
        q = np.diag([sd_t ** 2 + scale_err ** 2, sd_t ** 2 + scale_err ** 2, sd_yaw ** 2 + (bias * f) ** 2])
        q += np.eye(3) * _MIN_VARIANCE
        # Chain pose @ meas: Jacobians w.r.t. the pose so far and w.r.t. the step.
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        ja = np.array([[1.0, 0.0, -s * meas.x - c * meas.y], [0.0, 1.0, c * meas.x - s * meas.y], [0.0, 0.0, 1.0]])
        jb = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        cov = ja @ cov @ ja.T + jb @ q @ jb.T
        pose = pose @ meas
        out_p[k + 1] = pose.as_array()
        out_t[k + 1] = (meas.x / dt, meas.y / dt, meas.yaw / dt)
        covs[k + 1] = cov
        tcovs[k + 1] = q / dt ** 2
    out_t[0] = out_t[1]  # the first sample moves as the first step does
    tcovs[0] = tcovs[1]
    return SimulatedOdometry(stamps, out_p, out_t, covs, tcovs)


__all__ = ["OdometryNoise", "SimulatedOdometry", "simulate_odometry_from_poses"]
