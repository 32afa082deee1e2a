"""Rotating multi-beam lidar (HDL-32E-like) ray-cast against the 2.5D world.

Output points are in the `lidar` frame (x forward, y left, z up, origin at the sensor) at the
scan's reference time: the simulator gives de-skewed scans (as most pipelines use them), so the
vehicle's motion during the 0.1 s sweep is not modelled. Intensity in [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.sim import materials as M
from radar_lidar_loc.sim.cars import Boxes
from radar_lidar_loc.sim.raycast import march, overlay_boxes
from radar_lidar_loc.sim.world import World


@dataclass
class LidarParams:
    beams: int = 32
    min_elevation_deg: float = -30.67
    max_elevation_deg: float = 10.67
    azimuth_step_deg: float = 0.4  # HDL-32E: ~0.17 deg at 10 Hz; coarser keeps bags small
    rate_hz: float = 10.0
    max_range_m: float = 80.0
    min_range_m: float = 1.0
    step_m: float = 0.2  # ray-march step
    mount_height_m: float = 2.0  # above the ground below base_link
    range_noise_m: float = 0.02
    dropout_prob: float = 0.03
    intensity_noise: float = 0.05

    def __post_init__(self) -> None:
        if self.beams < 1 or self.beams > 127:
            raise BadInputError(f"lidar beams must be 1..127, got {self.beams}")
        if not self.max_elevation_deg > self.min_elevation_deg:
            raise BadInputError("lidar max_elevation_deg must exceed min_elevation_deg")
        if self.azimuth_step_deg <= 0 or self.max_range_m <= self.min_range_m or self.step_m <= 0:
            raise BadInputError("lidar azimuth_step_deg, step_m must be positive and max_range_m > min_range_m")

    @property
    def elevations_rad(self) -> np.ndarray:
        return np.deg2rad(np.linspace(self.min_elevation_deg, self.max_elevation_deg, self.beams))

    @property
    def azimuths_rad(self) -> np.ndarray:
        n = int(round(360.0 / self.azimuth_step_deg))
        return np.arange(n) * (2 * np.pi / n)


def simulate_lidar(world: World, sensor_pose: Pose2, cars: Boxes, params: LidarParams,
                   rng: np.random.Generator) -> np.ndarray:
    """One sweep from the lidar at map-frame `sensor_pose` -> (N, 4) float32 x, y, z, intensity (lidar frame)."""
    az = params.azimuths_rad
    n_az = len(az)
    n_s = int(np.ceil(params.max_range_m / params.step_m))
    origins = np.tile([sensor_pose.x, sensor_pose.y], (n_az, 1))
    angles = sensor_pose.yaw + az
    prof = march(world, origins, angles, params.step_m, n_s)
    overlay_boxes(prof, origins, angles, cars.near(sensor_pose.x, sensor_pose.y, params.max_range_m))
    elev = params.elevations_rad
    e0 = elev[0]
    de = (elev[-1] - elev[0]) / max(params.beams - 1, 1)
    sensor_z = float(world.ground_height(np.array([sensor_pose.x]), np.array([sensor_pose.y]))[0]) + \
        params.mount_height_m
    d = prof.ranges_m[None, :]
    occ = prof.occupied
    # Foliage and fences stop only a fraction of the beams that cross them.
    p_hit = M.LIDAR_HIT_PROB[prof.material]
    thin = occ & (p_hit < 1.0)
    if thin.any():
        occ = occ & ~(thin & (rng.random(occ.shape, dtype=np.float32) > p_hit))
    # Beam index interval [b_lo, b_hi) each sample's object covers; beams below b_g hit ground.
    e_lo = np.arctan2(prof.z_lo - sensor_z, d)
    e_hi = np.arctan2(prof.z_hi - sensor_z, d)
    b_lo = np.clip(np.ceil((e_lo - e0) / de), 0, params.beams).astype(np.int8)
    b_hi = np.clip(np.floor((e_hi - e0) / de) + 1, 0, params.beams).astype(np.int8)
    b_hi[~occ] = 0
    e_g = np.maximum.accumulate(np.arctan2(prof.ground_z - sensor_z, d), axis=1)
    b_g = np.clip(np.ceil((e_g - e0) / de), 0, params.beams).astype(np.int8)
    b = np.arange(params.beams, dtype=np.int8)[None, :, None]
    hit = ((b >= b_lo[:, None, :]) & (b < b_hi[:, None, :])) | (b < b_g[:, None, :])  # (A, beams, S)
    first = hit.argmax(axis=2)
    any_hit = hit[np.arange(n_az)[:, None], np.arange(params.beams)[None, :], first]
    a_idx, b_idx = np.nonzero(any_hit)
    k = first[a_idx, b_idx]
    e_b = elev[b_idx]
    is_obj = (b_idx >= b_lo[a_idx, k]) & (b_idx < b_hi[a_idx, k])
    rng_obj = prof.ranges_m[k] - params.step_m * rng.random(len(k), dtype=np.float32)
    # Ground hit: exact range where the beam meets the ground plane below that sample.
    drop = np.maximum(sensor_z - prof.ground_z[a_idx, k], 0.05)
    with np.errstate(divide="ignore"):
        rng_ground = np.where(e_b < 0, drop / np.tan(-e_b) / np.cos(e_b), np.inf)
    horiz = np.where(is_obj, rng_obj, np.minimum(rng_ground * np.cos(e_b), prof.ranges_m[k] + params.step_m / 2))
    mat = prof.material[a_idx, k]
    gmat = prof.ground_material[a_idx, k]
    refl = np.where(is_obj, M.LIDAR_REFLECTIVITY[mat], M.LIDAR_GROUND_REFLECTIVITY[gmat] * np.sin(np.abs(e_b)) * 3.0)
    keep = (horiz >= params.min_range_m) & (refl > 0.0)
    # Dropouts: random, and more likely for weak returns far away.
    p_keep = (1.0 - params.dropout_prob) * np.clip(1.2 - (horiz / params.max_range_m) ** 2 * 0.15 / np.maximum(refl, 0.02),
                                                   0.0, 1.0)
    keep &= rng.random(len(k)) < p_keep
    a_idx, e_b, horiz, refl = a_idx[keep], e_b[keep], horiz[keep], refl[keep]
    slant = horiz / np.cos(e_b) + rng.normal(0.0, params.range_noise_m, len(horiz))
    horiz = slant * np.cos(e_b)
    out = np.empty((len(horiz), 4), np.float32)
    out[:, 0] = horiz * np.cos(az[a_idx])
    out[:, 1] = horiz * np.sin(az[a_idx])
    out[:, 2] = slant * np.sin(e_b)
    out[:, 3] = np.clip(refl * (1.0 + params.intensity_noise * rng.standard_normal(len(refl))), 0.0, 1.0)
    return out
