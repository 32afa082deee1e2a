"""Spinning FMCW radar (Navtech CTS350-X-like) simulated against the 2.5D world.

Physically motivated, stage by stage (all in the `radar` frame's own azimuth/range grid):

1. Geometry: one horizontal ray per azimuth from the radar's position at that azimuth's time
   (the vehicle moves during the 0.25 s sweep). The elevation beam is split into slabs with
   a main lobe and a cosec^2 fill-in below it, so low kerbs near by and high facades far away
   both fall into the beam.
2. Scattering: each sample's object intercepts a fraction of every slab; it returns
   `backscatter(material) * cos(incidence)^n` of it and passes `transmission(material)` on
   (foliage and fences: returns behind the first hit). The ground takes the part of each slab
   that dips below it, returning weak grazing-angle clutter. Two-way gains, range loss d^-alpha.
3. Ghosts: a double bounce (radar -> strong target -> vehicle -> target -> radar) at twice the
   range, and a mirror path through the strongest smooth facade of each azimuth.
4. Rendering: scatterers as circular complex Gaussians (speckle), receiver noise with a floor
   falling with range, range point-spread and azimuth beam pattern applied to the complex
   field, azimuth sidelobes on power, the near-range ring (antenna leakage), a log detector
   with saturation, 8-bit quantisation.

Parameters marked "calibrated" are fitted by `scripts/calibrate_radar.py` against the real
Oxford sample and stored in `sim/presets/radar_model.yaml`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from radar_lidar_loc.config import load_config
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.radar import PolarScan, RadarParams
from radar_lidar_loc.sim import materials as M
from radar_lidar_loc.sim.cars import Boxes
from radar_lidar_loc.sim.raycast import march, overlay_boxes
from radar_lidar_loc.sim.world import World

MODEL_FILE = Path(__file__).resolve().parent / "presets" / "radar_model.yaml"


@dataclass
class RadarModelParams:
    mount_height_m: float = 1.9
    beam_azimuth_fwhm_deg: float = 1.8
    elevation_fwhm_deg: float = 1.8
    fill_in_min_deg: float = -25.0  # cosec^2 fill-in down to this elevation
    fill_in_level: float = 1.0  # gain of the fill-in relative to cosec^2 continuity
    slab_edges_deg: list[float] = field(default_factory=lambda: [-25.0, -14.0, -8.0, -4.5, -2.5, -1.2, -0.4,
                                                                 0.4, 1.2, 2.5, 5.0])
    sample_step_bins: int = 6  # ray-march step in range bins
    range_exponent: float = 2.0  # calibrated: received power ~ d^-alpha
    gain_db: float = 45.0  # calibrated: overall gain before the detector
    noise_db: float = -3.0  # calibrated: receiver noise at far range, relative to detector floor
    noise_near_db: float = 6.0  # calibrated: extra noise at zero range (decays with noise_decay_m)
    noise_decay_m: float = 40.0
    floor_db: float = 0.0  # detector output 0 at this power
    span_db: float = 60.0  # calibrated: dB from output 0 to output 1 (before saturation)
    saturation: float = 0.75  # output level where compression starts
    range_psf_sigma_bins: float = 2.5  # calibrated: range point-spread (windowed FFT main lobe)
    range_sidelobe_db: float = -28.0
    azimuth_sidelobe_db: float = -27.0
    azimuth_sidelobe_offset: int = 4  # azimuth rows between main lobe and first sidelobe
    ring_db: float = 30.0  # near-range ring (antenna leakage) peak above the floor
    ring_range_m: float = 0.9
    ring_width_m: float = 0.6
    ghost_double_bounce_db: float = -22.0
    ghost_mirror_db: float = -12.0
    ground_grazing_exp: float = 1.5  # ground clutter ~ sin(grazing)^n
    doppler_beta: float = 0.049  # Doppler range shift (m per m/s of radial speed)


def load_radar_model(path: str | Path | None = None) -> RadarModelParams:
    """Radar model parameters from YAML (default: the calibrated `presets/radar_model.yaml`)."""
    p = Path(path) if path is not None else MODEL_FILE
    if path is None and not p.is_file():
        return RadarModelParams()
    return load_config(RadarModelParams, p)


@dataclass
class RadarGeometry:
    """Stage 1-3 output, before rendering: return power per azimuth and range sample (linear,
    without the range loss, which the renderer applies so calibration can refit it)."""

    power: np.ndarray  # (A, S) float32 at sample ranges
    ranges_m: np.ndarray  # (S,)
    ghost_power: np.ndarray  # (A, S) float32, ghosts on the same grid


def _slab_gains(p: RadarModelParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Slab edges (rad) and two-way power gain per slab (main lobe + cosec^2 fill-in)."""
    edges = np.deg2rad(np.asarray(p.slab_edges_deg, dtype=np.float64))
    centres = (edges[:-1] + edges[1:]) / 2
    sigma = np.deg2rad(p.elevation_fwhm_deg) / 2.355
    main = np.exp(-0.5 * (centres / sigma) ** 2)
    e_c = sigma * 1.5
    below = centres < -e_c
    cosec = np.zeros_like(centres)
    cosec[below] = p.fill_in_level * (np.sin(e_c) / np.sin(-centres[below])) ** 2
    cosec[centres < np.deg2rad(p.fill_in_min_deg)] = 0.0
    one_way = np.maximum(main, cosec)
    # The pattern is taken as the two-way gain (the cosec^2 shape is what the antenna is designed for).
    return edges[:-1].astype(np.float32), edges[1:].astype(np.float32), np.maximum(one_way, 1e-3).astype(np.float32)


def radar_geometry(world: World, radar_pose: Pose2, velocity: tuple[float, float, float], cars: Boxes,
                   params: RadarParams, model: RadarModelParams) -> RadarGeometry:
    """Stages 1-3 for a sweep whose middle azimuth is taken at map-frame `radar_pose`.

    `velocity` = (vx, vy, wz) of the radar in its own frame (m/s, m/s, rad/s): azimuth a is
    taken at time (a - A/2) / (A * rotation_hz) and from the pose moved accordingly.
    """
    a_n = params.azimuths
    step = model.sample_step_bins * params.range_resolution_m
    n_s = int(np.ceil(params.range_bins / model.sample_step_bins))
    t = (np.arange(a_n) - a_n // 2) / (a_n * params.rotation_hz)
    vx, vy, wz = velocity
    dyaw = wz * t
    c0, s0 = np.cos(radar_pose.yaw), np.sin(radar_pose.yaw)
    # Body-frame displacement, integrated exactly for constant velocity (small-angle form).
    bx, by = vx * t - 0.5 * vy * wz * t * t, vy * t + 0.5 * vx * wz * t * t
    ox = radar_pose.x + c0 * bx - s0 * by
    oy = radar_pose.y + s0 * bx + c0 * by
    origins = np.stack([ox, oy], axis=1)
    enc = (np.arange(a_n) * params.encoder_size // a_n).astype(np.float64)
    az_rep = -enc * 2 * np.pi / params.encoder_size  # REP-103 azimuth of each row
    angles = radar_pose.yaw + dyaw + az_rep
    max_range = n_s * step
    prof = march(world, origins, angles, step, n_s)
    overlay_boxes(prof, origins, angles, cars.near(radar_pose.x, radar_pose.y, max_range))
    d = np.maximum(prof.ranges_m, 0.3)[None, :]
    sensor_z = float(world.ground_height(np.array([radar_pose.x]), np.array([radar_pose.y]))[0]) + \
        model.mount_height_m
    lo, hi, gain = _slab_gains(model)
    lo, hi = lo[:, None, None], hi[:, None, None]  # slabs first: (J, A, S) keeps range contiguous
    width = hi - lo
    occ = prof.occupied
    e_lo = np.where(occ, np.arctan2(prof.z_lo - sensor_z, d), 0.0).astype(np.float32)
    e_hi = np.where(occ, np.arctan2(prof.z_hi - sensor_z, d), 0.0).astype(np.float32)
    # Fraction of each slab the object intercepts.
    f = np.minimum(e_hi[None], hi)
    f -= np.maximum(e_lo[None], lo)
    np.maximum(f, 0.0, out=f)
    f /= width
    # Ground: the part of each slab below the (running-max) ground elevation is gone.
    e_g = np.maximum.accumulate(np.arctan2(prof.ground_z - sensor_z, d), axis=1).astype(np.float32)
    below = np.clip((e_g[None] - lo) / width, 0.0, 1.0)
    d_below = np.diff(below, axis=2, prepend=np.float32(0.0))
    opacity = (1.0 - M.RADAR_TRANSMISSION[prof.material])[None]
    # Power left in each slab when reaching a sample (two-way), then what the sample returns.
    pass_frac = 1.0 - f * opacity
    t_cum = np.cumprod(pass_frac, axis=2)
    t_before = np.empty_like(t_cum)
    t_before[:, :, 0] = 1.0
    t_before[:, :, 1:] = t_cum[:, :, :-1]
    t_before *= 1.0 - below + d_below
    t_before *= t_before
    inc = _incidence(world, prof, angles, occ)
    obj_ret = (M.RADAR_BACKSCATTER[prof.material] * inc)[None]
    graz = np.clip(-e_g, 1e-3, None)
    gnd_ret = (M.RADAR_GROUND_BACKSCATTER[prof.ground_material] * (np.sin(graz) / np.sin(np.pi / 4)) **
               model.ground_grazing_exp)[None]
    f *= obj_ret
    d_below *= gnd_ret
    f += d_below
    f *= t_before
    power = np.tensordot(gain, f, axes=(0, 0)).astype(np.float32)  # range loss is applied when rendering
    ghosts = _ghosts(world, prof, power, origins, angles, occ, sensor_z, model, step, n_s)
    return RadarGeometry(power.astype(np.float32), prof.ranges_m, ghosts)


def _incidence(world: World, prof, angles: np.ndarray, occ: np.ndarray) -> np.ndarray:
    """cos(incidence)^n per sample from the occupancy gradient around the cell (1 where flat/isolated)."""
    out = np.ones(occ.shape, np.float32)
    entry = occ.copy()
    entry[:, 1:] &= ~occ[:, :-1]  # interior samples get (almost) no power: skip them
    rows, cols = np.nonzero(entry & (prof.cell >= 0))
    if len(rows) == 0:
        return out
    cell = prof.cell[rows, cols]
    h, w = world.z_hi.shape
    flat = world.z_hi.reshape(-1)
    gx = np.zeros(len(cell), np.float32)
    gy = np.zeros(len(cell), np.float32)
    for off in (1, 2):
        for sgn in (-1, 1):
            cx = np.clip(cell + sgn * off, 0, h * w - 1)
            cy = np.clip(cell + sgn * off * w, 0, h * w - 1)
            gx += sgn * (flat[cx] > 0)
            gy += sgn * (flat[cy] > 0)
    norm = np.hypot(gx, gy)
    dx, dy = np.cos(angles[rows]), np.sin(angles[rows])
    cos_inc = np.where(norm > 0, np.abs(gx * dx + gy * dy) / np.maximum(norm, 1e-6), 1.0)
    n_exp = M.RADAR_INCIDENCE_EXP[prof.material[rows, cols]]
    out[rows, cols] = 0.05 + 0.95 * np.clip(cos_inc, 0.0, 1.0) ** n_exp
    return out


def _ghosts(world: World, prof, power: np.ndarray, origins: np.ndarray, angles: np.ndarray, occ: np.ndarray,
            sensor_z: float, model: RadarModelParams, step: float, n_s: int) -> np.ndarray:
    """Multipath ghosts on the (A, S) sample grid: double bounce and one facade mirror per azimuth."""
    ghosts = np.zeros_like(power)
    a_n = power.shape[0]
    hard = occ & (M.RADAR_TRANSMISSION[prof.material] < 0.1)
    strength = np.where(hard, power, 0.0)
    k_best = strength.argmax(axis=1)
    p_best = strength[np.arange(a_n), k_best]
    has = p_best > 0
    # Double bounce: same azimuth, twice the range.
    k2 = 2 * k_best + 1
    ok = has & (k2 < n_s)
    ghosts[np.arange(a_n)[ok], k2[ok]] += p_best[ok] * 10 ** (model.ghost_double_bounce_db / 10)
    # Mirror: the first hard building hit reflects the beam specularly; whatever that reflected
    # ray hits appears at the summed range along the original azimuth.
    bld = hard & (prof.material == M.BUILDING)
    first = np.where(bld.any(axis=1), bld.argmax(axis=1), -1)
    sel = np.flatnonzero(first >= 0)
    if len(sel) == 0:
        return ghosts
    k1 = first[sel]
    cell = prof.cell[sel, k1]
    h, w = world.z_hi.shape
    flat = world.z_hi.reshape(-1)
    gx = (flat[np.clip(cell + 2, 0, h * w - 1)] > 0).astype(np.float32) - (flat[np.clip(cell - 2, 0, h * w - 1)] > 0)
    gy = (flat[np.clip(cell + 2 * w, 0, h * w - 1)] > 0).astype(np.float32) - \
        (flat[np.clip(cell - 2 * w, 0, h * w - 1)] > 0)
    norm = np.hypot(gx, gy)
    good = norm > 0
    sel, k1, gx, gy, norm = sel[good], k1[good], gx[good], gy[good], norm[good]
    if len(sel) == 0:
        return ghosts
    nx, ny = -gx / norm, -gy / norm  # outward normal (towards free space)
    dx, dy = np.cos(angles[sel]), np.sin(angles[sel])
    dot = dx * nx + dy * ny
    rx, ry = dx - 2 * dot * nx, dy - 2 * dot * ny
    r1 = prof.ranges_m[k1] - step
    hit_pt = origins[sel] + np.stack([dx, dy], 1) * r1[:, None]
    n_rem = n_s - k1
    n2 = int(min(n_rem.max(), 60.0 / step))
    if n2 <= 2:
        return ghosts
    prof2 = march(world, hit_pt, np.arctan2(ry, rx), step, n2, start_m=step)
    ok2 = (prof2.material != M.EMPTY) & (prof2.z_hi > sensor_z - 1.5) & (prof2.z_lo < sensor_z + 1.0)
    has2 = ok2.any(axis=1)
    k_second = ok2.argmax(axis=1)
    kg = k1 + 1 + k_second
    valid = has2 & (kg < n_s)
    specular = np.abs(dot[valid]) ** 2  # mirror paths are strongest near normal incidence
    mats = prof2.material[valid, k_second[valid]]
    ghosts[sel[valid], kg[valid]] += 10 ** (model.ghost_mirror_db / 10) * M.RADAR_BACKSCATTER[mats] * specular
    return ghosts


class RadarRenderer:
    """Stage 4: turns sample-grid powers into an 8-bit-quantised polar scan.

    Holds a bank of standard normals so that speckle costs a slice, not a fresh draw per bin;
    the slice offset comes from the caller's generator, so results stay seeded.
    """

    def __init__(self, params: RadarParams, model: RadarModelParams, bank_seed: int = 0) -> None:
        self.params = params
        self.model = model
        n = params.azimuths * params.range_bins
        self._bank = np.random.default_rng(bank_seed).standard_normal(2 * n + 65536, dtype=np.float32)
        r = (np.arange(params.range_bins) + 0.5) * params.range_resolution_m
        self.ranges_m = r.astype(np.float32)
        m = model
        self._noise = (10 ** (m.noise_db / 10) + 10 ** (m.noise_near_db / 10) * np.exp(-r / m.noise_decay_m)
                       ).astype(np.float32) * 10 ** (m.floor_db / 10)
        self._ring = (10 ** ((m.floor_db + m.ring_db) / 10) * np.exp(-0.5 * ((r - m.ring_range_m) / m.ring_width_m) ** 2)
                      ).astype(np.float32)
        sig = max(m.range_psf_sigma_bins, 0.3)
        half = int(np.ceil(4 * sig)) + 3
        x = np.arange(-half, half + 1, dtype=np.float64)
        k_r = np.exp(-0.5 * (x / sig) ** 2)
        # Range sidelobes of the windowed FFT: small lobes just outside the main lobe.
        side = 10 ** (m.range_sidelobe_db / 20)
        k_r += side * np.exp(-0.5 * ((np.abs(x) - 3.2 * sig) / (0.6 * sig)) ** 2)
        self._k_range = (k_r / np.sqrt((k_r ** 2).sum())).astype(np.float32)
        az_step = 360.0 / params.azimuths
        sig_a = m.beam_azimuth_fwhm_deg / 2.355 / az_step
        xa = np.arange(-3, 4, dtype=np.float64)
        k_a = np.exp(-0.5 * (xa / max(sig_a, 0.2)) ** 2)
        self._k_az = (k_a / np.sqrt((k_a ** 2).sum())).astype(np.float32)

    def render(self, geom: RadarGeometry, rng: np.random.Generator, stamp_us: int,
               radial_speed: np.ndarray | None = None) -> PolarScan:
        p, m = self.params, self.model
        a_n, b_n = p.azimuths, p.range_bins
        kstep = m.sample_step_bins
        gain = 10 ** (m.gain_db / 10)
        fine = np.zeros((a_n, b_n), np.float32)
        s_n = geom.power.shape[1]
        # Each sample's scatterer sits at a random bin inside its step (sub-step position).
        jitter = rng.integers(0, kstep, size=(a_n, s_n))
        bins = np.arange(s_n)[None, :] * kstep + jitter
        if radial_speed is not None:
            # Doppler: FMCW range shifts with radial speed (beta m per m/s).
            bins = bins + np.rint(m.doppler_beta * radial_speed[:, None] / p.range_resolution_m).astype(np.int64)
        bins = np.clip(bins, 0, b_n - 1)
        rows = np.broadcast_to(np.arange(a_n)[:, None], bins.shape)
        loss = np.maximum(geom.ranges_m, 0.5) ** -m.range_exponent
        tot = (geom.power + geom.ghost_power) * (gain * loss)[None, :]
        fine[rows, bins] = tot
        fine += self._noise[None, :]
        off = int(rng.integers(0, 65536))
        n = a_n * b_n
        amp = np.sqrt(fine)
        re = amp * self._bank[off:off + n].reshape(a_n, b_n)
        im = amp * self._bank[off + n:off + 2 * n].reshape(a_n, b_n)
        pad = len(self._k_az) // 2
        re = np.concatenate([re[-pad:], re, re[:pad]])
        im = np.concatenate([im[-pad:], im, im[:pad]])
        re = cv2.sepFilter2D(re, cv2.CV_32F, self._k_range, self._k_az, borderType=cv2.BORDER_REFLECT)[pad:-pad]
        im = cv2.sepFilter2D(im, cv2.CV_32F, self._k_range, self._k_az, borderType=cv2.BORDER_REFLECT)[pad:-pad]
        power = re * re + im * im
        # Azimuth sidelobes: strong targets leak into rows a few azimuths away.
        sl = 10 ** (m.azimuth_sidelobe_db / 10)
        o = m.azimuth_sidelobe_offset
        power += sl * (np.roll(power, o, axis=0) + np.roll(power, -o, axis=0))
        power += self._ring[None, :] * (1.0 + 0.2 * rng.standard_normal((a_n, 1), dtype=np.float32))
        db = 10.0 * np.log10(np.maximum(power, 1e-12))
        x = (db - m.floor_db) / m.span_db
        # Saturation: soft compression above the knee, hard limit at 1.
        knee = m.saturation
        sat = x > knee
        x[sat] = knee + (1 - knee) * (1 - np.exp(-(x[sat] - knee) / max(1 - knee, 1e-3)))
        out = np.clip(np.rint(x * 255.0), 0, 255).astype(np.float32) / 255.0
        enc = (np.arange(a_n) * p.encoder_size // a_n).astype(np.uint16)
        period_us = 1e6 / p.rotation_hz
        stamps = stamp_us + np.round((np.arange(a_n) - a_n // 2) * period_us / a_n).astype(np.int64)
        return PolarScan(out, stamps, enc, p.range_resolution_m, p.encoder_size)
