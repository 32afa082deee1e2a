"""Spinning FMCW radar (Navtech CTS350-X-like) simulated against the 2.5D world.

Physically motivated, stage by stage (all in the `radar` frame's own azimuth/range grid):

1. Geometry: one horizontal ray per azimuth from the radar's position at that azimuth's time
   (the vehicle moves during the 0.25 s sweep). The elevation beam is a continuous two-way
   pattern: a Gaussian main lobe plus a cosec^2 fill-in below it, so low kerbs near by and
   high facades far away both fall into the beam. Each range sample returns the integral of
   the pattern over the elevation interval its object exposes above the running horizon.
2. Scattering: `backscatter(material) * cos(incidence)^n * roughness(cell)` (a static random
   texture per world cell: windows, columns, recesses); partially transparent materials
   (foliage, fences) pass `transmission` of the power on, so they show returns behind the
   first hit; rough facades return a little from just behind the face. The ground returns
   weak grazing-angle clutter over the elevation band each sample newly exposes. Received
   power falls as d^-alpha (alpha = 2: the pattern integral already carries the elevation
   extent).
3. Ghosts: a double bounce (radar -> strong target -> vehicle -> target -> radar) at twice the
   range, and a mirror path through the first smooth facade of each azimuth.
4. Rendering on the coarse ray-march grid (one sample per `sample_step_bins` bins): azimuth
   beam smearing and sidelobes, a phase-noise skirt along range, receiver noise falling with range, multi-look speckle
   correlated in range and azimuth, a log detector (output 0 at the detector floor: most of the
   noise clips to 0, as in the real sensor) with saturation, the near-range ring; then one
   remap to the 3768 fine bins that also applies the Doppler range shift, and 8-bit quantisation
   onto the real detector's sparse low output levels.

Parameters marked "calibrated" are fitted by `scripts/calibrate_radar.py`: this model rendered on
the real Oxford sample's lidar at its real radar poses, against its real radar scans
(`sim.realism`, docs/sim-vs-real.md); they are stored in `sim/presets/radar_model.yaml`.

One module, over 400 lines: the radar model's parameters, geometry (stages 1-3) and renderer (stage
4) are calibrated together (`radar_model_fingerprint` keys caches on all of them).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from radar_lidar_loc.config import load_config
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.radar import CTS350X_DOPPLER_BETA_S, PolarScan, RadarParams
from radar_lidar_loc.sim import materials as M
from radar_lidar_loc.sim.cars import Boxes
from radar_lidar_loc.sim.raycast import march, overlay_boxes
from radar_lidar_loc.sim.world import World

MODEL_FILE = Path(__file__).resolve().parent / "presets" / "radar_model.yaml"
_TEXTURE_SIZE = 1 << 16
_TEXTURE_SEED = 20240611  # the static roughness table is the same for every world


@dataclass
class RadarModelParams:
    """Radar model parameters (dB are power dB; output is the 0..1 detector value)."""

    mount_height_m: float = 1.9
    beam_azimuth_fwhm_deg: float = 1.8  # calibrated: antenna beam widened by the rotation per azimuth
    elevation_fwhm_deg: float = 1.8
    fill_in_min_deg: float = -25.0  # cosec^2 fill-in down to this elevation
    fill_in_level: float = 1.0  # calibrated: gain of the fill-in relative to cosec^2 continuity
    sample_step_bins: int = 6  # ray-march and rendering step in range bins
    range_exponent: float = 2.0  # calibrated: received power ~ d^-alpha (net of the IF high-pass filter)
    gain_db: float = 60.0  # calibrated: overall gain before the detector
    noise_db: float = 0.0  # calibrated: mean receiver noise at far range above the detector floor
    noise_near_db: float = 6.0  # calibrated: extra noise at zero range (decays with noise_decay_m)
    noise_decay_m: float = 40.0  # calibrated
    span_db: float = 80.0  # calibrated: dB from output 0 to output 1 (before saturation)
    looks: int = 2  # incoherent looks averaged per sample (narrows the speckle spread)
    saturation: float = 0.42  # output level where compression starts
    max_output: float = 0.5333  # the real sensor's output never exceeds 136/255
    range_smooth_samples: float = 0.7  # range point-spread (Gaussian sigma, coarse samples)
    skirt_db: float = -30.0  # calibrated: phase-noise skirt: strong returns raise their whole azimuth row
    skirt_length_m: float = 8.0  # calibrated: half-length of the (triangular) skirt along range
    azimuth_sidelobe_db: float = -25.0
    azimuth_sidelobe_offset: int = 4  # azimuth rows between main lobe and first sidelobe
    ring_db: float = 14.0  # near-range ring (antenna leakage) peak above the far noise
    ring_range_m: float = 0.9
    ring_width_m: float = 0.5
    ghost_double_bounce_db: float = -22.0
    ghost_mirror_db: float = -12.0  # calibrated
    ground_grazing_exp: float = 1.5  # ground clutter ~ sin(grazing)^n
    ground_db: float = 0.0  # scale of all ground clutter relative to the material table
    texture_db: float = 6.0  # static per-cell roughness of backscatter (std, dB)
    diffuse_floor: float = 0.15  # backscatter at grazing incidence (window frames, ledges, pipes)
    near_fade_m: float = 3.0  # calibrated: near-range sensitivity control: power * (r^2 / (r^2 + r0^2))^2
    penetration_m: float = 0.4  # calibrated: rough facades: returns decaying over this depth behind the face
    doppler_beta: float = CTS350X_DOPPLER_BETA_S  # Doppler range shift (m per m/s of radial speed)


def load_radar_model(path: str | Path | None = None) -> RadarModelParams:
    """Radar model parameters from YAML (default: the calibrated `presets/radar_model.yaml`)."""
    p = Path(path) if path is not None else MODEL_FILE
    if path is None and not p.is_file():
        return RadarModelParams()
    return load_config(RadarModelParams, p)


def radar_model_fingerprint(model: RadarModelParams | None = None) -> str:
    """12 hex digits identifying the radar model's parameters (default: the calibrated model):
    caches of simulated radar (the demo's drives, the place-recognition samples) key on it, so a
    recalibration never reuses scans rendered with the old parameters."""
    import hashlib
    import json
    from dataclasses import asdict

    m = model if model is not None else load_radar_model()
    return hashlib.sha256(json.dumps(asdict(m), sort_keys=True).encode()).hexdigest()[:12]


@dataclass
class RadarGeometry:
    """Stage 1-3 output, before rendering: return power per azimuth and range sample (linear,
    without the range loss, which the renderer applies so calibration can refit it)."""

    power: np.ndarray  # (A, S) float32 at sample ranges
    ranges_m: np.ndarray  # (S,)
    ghost_power: np.ndarray  # (A, S) float32, ghosts on the same grid


class _ElevationPattern:
    """Cumulative two-way elevation gain on a 0.01 deg table, normalised so that an object
    covering the whole main lobe (and nothing of the fill-in) returns 1."""

    def __init__(self, p: RadarModelParams) -> None:
        self.e0 = np.deg2rad(-60.0)
        self.de = np.deg2rad(0.01)
        e = self.e0 + self.de * np.arange(12001)
        sigma = np.deg2rad(p.elevation_fwhm_deg) / 2.355
        main = np.exp(-0.5 * (e / sigma) ** 2)
        e_c = sigma * 1.5
        cosec = np.zeros_like(e)
        below = (e < -e_c) & (e >= np.deg2rad(p.fill_in_min_deg))
        cosec[below] = p.fill_in_level * (np.sin(e_c) / np.sin(-e[below])) ** 2
        g = np.maximum(main, cosec)
        cum = np.concatenate([[0.0], np.cumsum((g[1:] + g[:-1]) / 2) * self.de])
        self.table = (cum / (sigma * np.sqrt(2 * np.pi))).astype(np.float32)
        self.total = float(self.table[-1])
        self.n = len(self.table)

    def cum(self, e: np.ndarray) -> np.ndarray:
        """Cumulative pattern at elevations `e` (radians, any shape)."""
        idx = ((e - self.e0) * (1.0 / self.de)).astype(np.int32)
        np.clip(idx, 0, self.n - 1, out=idx)
        return self.table[idx]


# The real detector's lowest output levels are sparse (0, 6, 9, 12, 14, 15, 17, 18, then every
# integer): map the simulated 8-bit values onto the nearest of them.
_REAL_LOW_LEVELS = np.array([0, 6, 9, 12, 14, 15, 17, 18])
_LEVELS = np.arange(256)
_LEVELS[:19] = _REAL_LOW_LEVELS[np.abs(np.arange(19)[:, None] - _REAL_LOW_LEVELS[None, :]).argmin(axis=1)]
_LEVELS = _LEVELS.astype(np.uint8)

_PATTERNS: dict[tuple, _ElevationPattern] = {}
_TEXTURE = np.exp(np.random.default_rng(_TEXTURE_SEED).standard_normal(_TEXTURE_SIZE).astype(np.float32)
                  * np.float32(np.log(10) / 10))  # 10^(N(0,1)/10); raised to texture_db per use


_TEXTURES: dict[float, np.ndarray] = {}


def _texture(std_db: float) -> np.ndarray:
    """The static roughness table raised to `std_db` (lognormal factors with that dB spread)."""
    if std_db not in _TEXTURES:
        _TEXTURES[std_db] = (_TEXTURE ** np.float32(std_db)).astype(np.float32)
    return _TEXTURES[std_db]


def _pattern(p: RadarModelParams) -> _ElevationPattern:
    key = (p.elevation_fwhm_deg, p.fill_in_min_deg, p.fill_in_level)
    if key not in _PATTERNS:
        _PATTERNS[key] = _ElevationPattern(p)
    return _PATTERNS[key]


def _exclusive_running_max(x: np.ndarray, first: float) -> np.ndarray:
    """out[:, k] = max(x[:, :k]) along axis 1 (`first` at k = 0)."""
    out = np.empty_like(x)
    out[:, 0] = first
    np.maximum.accumulate(x[:, :-1], axis=1, out=out[:, 1:])
    return out


def _spread_grazing(obj: np.ndarray, rows: np.ndarray, cols: np.ndarray, cos_inc: np.ndarray, ranges_m: np.ndarray,
                    step: float, beam_rad: float, max_samples: int = 60) -> None:
    """Spread each surface hit over the range interval the azimuth beam's footprint covers on
    it (long at grazing incidence: facades along a street show as radial streaks), in place."""
    if len(rows) == 0:
        return
    c = np.clip(cos_inc, 0.02, 1.0)
    length = ranges_m[cols] * beam_rad * np.sqrt(1.0 - c * c) / c / step
    wide = length > 1.5
    rows, cols, length = rows[wide], cols[wide], np.minimum(length[wide], max_samples)
    if len(rows) == 0:
        return
    n_s = obj.shape[1]
    half = (length / 2).astype(np.int64)
    k0 = np.clip(cols - half, 0, n_s)
    k1 = np.clip(cols + half + 1, 0, n_s)
    # Not power-conserving on purpose: the footprint holds discrete scatterers (window frames,
    # pipes, signs) that a single ray's facade sample stands for; 1/sqrt(L) matches the look.
    val = obj[rows, cols] / np.sqrt(k1 - k0)
    delta = np.zeros((obj.shape[0], n_s + 1), np.float32)
    np.add.at(delta, (rows, k0), val)
    np.add.at(delta, (rows, k1), -val)
    obj[rows, cols] = 0.0
    obj += np.cumsum(delta[:, :n_s], axis=1)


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
    inv_d = (1.0 / np.maximum(prof.ranges_m, 0.3)).astype(np.float32)[None, :]
    sensor_z = np.float32(float(world.ground_height(np.array([radar_pose.x]), np.array([radar_pose.y]))[0]) +
                          model.mount_height_m)
    pat = _pattern(model)
    occ = prof.occupied
    low = np.float32(-np.pi / 2)
    # Elevations (small-angle arctan is not enough near the vehicle: use the real one).
    e_hi = np.where(occ, np.arctan((prof.z_hi - sensor_z) * inv_d), low)
    e_lo = np.where(occ, np.arctan((prof.z_lo - sensor_z) * inv_d), low)
    e_g = np.maximum.accumulate(np.arctan((prof.ground_z - sensor_z) * inv_d), axis=1)
    trans = M.RADAR_TRANSMISSION[prof.material]
    opaque = occ & (trans < 0.1)
    # Horizon in front of each sample: opaque objects and the ground hide what lies below it.
    horizon = np.maximum(_exclusive_running_max(np.where(opaque, e_hi, low), float(low)),
                         _exclusive_running_max(e_g, float(low)))
    c_hi = pat.cum(e_hi)
    vis = c_hi - pat.cum(np.maximum(e_lo, horizon))
    np.maximum(vis, 0.0, out=vis)
    # Partly transparent objects attenuate everything behind them (two-way) by the share of
    # the main lobe they cover.
    cover = np.minimum(vis, 1.0)
    pass_frac = 1.0 - cover * (1.0 - trans)
    t_cum = np.cumprod(pass_frac, axis=1)
    t_before = np.empty_like(t_cum)
    t_before[:, 0] = 1.0
    t_before[:, 1:] = t_cum[:, :-1]
    t_before *= t_before
    inc, rows, cols, cos_inc = _incidence(world, prof, angles, occ, model.diffuse_floor)
    obj = M.RADAR_BACKSCATTER[prof.material] * inc * vis
    if model.texture_db > 0:
        h = (prof.cell * 2654435761) >> 13 & (_TEXTURE_SIZE - 1)
        obj *= _texture(model.texture_db)[h]
    if model.penetration_m > 0:
        # Rough facades (recessed windows, balconies): a decaying tail just behind the face.
        a = np.float32(np.exp(-step / model.penetration_m))
        hard = np.where(opaque, obj, np.float32(0.0))
        tail = np.zeros_like(obj)
        for k in range(1, min(6, n_s)):  # a few samples hold all of a short decay
            tail[:, k:] += hard[:, :-k] * np.float32(a ** k)
        obj += np.float32(0.5) * tail
    _spread_grazing(obj, rows, cols, cos_inc, prof.ranges_m, step, np.deg2rad(model.beam_azimuth_fwhm_deg))
    # Ground: the elevation band each sample newly exposes above the horizon.
    # (`horizon` already holds the ground elevation of the previous sample.)
    g_new = pat.cum(e_g) - pat.cum(horizon)
    np.maximum(g_new, 0.0, out=g_new)
    graz = np.sin(np.clip(-e_g, 1e-3, None)) / np.float32(np.sin(np.pi / 4))
    gnd_bs = M.RADAR_GROUND_BACKSCATTER * np.float32(10 ** (model.ground_db / 10))
    gnd = gnd_bs[prof.ground_material] * graz ** np.float32(model.ground_grazing_exp) * g_new
    power = ((obj + gnd) * t_before).astype(np.float32)
    ghosts = _ghosts(world, prof, power, origins, angles, occ, float(sensor_z), model, step, n_s)
    return RadarGeometry(power, prof.ranges_m, ghosts)


def _incidence(world: World, prof, angles: np.ndarray, occ: np.ndarray, floor: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Backscatter factor `floor + (1 - floor) cos(incidence)^n` per sample (1 off the surface
    entries), from the occupancy gradient around the cell, and the entries' (rows, cols, cos)."""
    out = np.ones(occ.shape, np.float32)
    entry = occ.copy()
    entry[:, 1:] &= ~occ[:, :-1]  # interior samples get (almost) no power: skip them
    rows, cols = np.nonzero(entry & (prof.cell >= 0))
    if len(rows) == 0:
        return out, rows, cols, np.ones(0, np.float32)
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
    cos_inc = np.clip(cos_inc, 0.0, 1.0).astype(np.float32)
    out[rows, cols] = floor + (1.0 - floor) * cos_inc ** n_exp
    return out, rows, cols, cos_inc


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
        m = model
        k = m.sample_step_bins
        self.n_s = int(np.ceil(params.range_bins / k))
        self._looks = max(1, int(m.looks))
        n = params.azimuths * self.n_s * 2 * self._looks
        self._bank = np.random.default_rng(bank_seed).standard_normal(n + 65536, dtype=np.float32)
        step = k * params.range_resolution_m
        r = ((np.arange(self.n_s) + 0.5) * step).astype(np.float64)
        self.sample_ranges_m = r.astype(np.float32)
        self._noise = (10 ** (m.noise_db / 10) * (1.0 + 10 ** (m.noise_near_db / 10) * np.exp(-r / m.noise_decay_m))
                       ).astype(np.float32)
        self._ring = (10 ** ((m.noise_db + m.ring_db) / 10) *
                      np.exp(-0.5 * ((r - m.ring_range_m) / m.ring_width_m) ** 2)).astype(np.float32)
        fade = (r * r / (r * r + m.near_fade_m ** 2)) ** 2
        self._loss = (np.maximum(r, 0.5) ** -m.range_exponent * fade).astype(np.float32)
        az_step = 360.0 / params.azimuths
        sig_a = max(m.beam_azimuth_fwhm_deg / 2.355 / az_step, 0.2)
        xa = np.arange(-3, 4, dtype=np.float64)
        k_a = np.exp(-0.5 * (xa / sig_a) ** 2)
        self._k_az = (k_a / k_a.sum()).astype(np.float32)
        sig_r = max(m.range_smooth_samples, 0.2)
        xr = np.arange(-3, 4, dtype=np.float64)
        k_r = np.exp(-0.5 * (xr / sig_r) ** 2)
        self._k_range = (k_r / k_r.sum()).astype(np.float32)
        # Fine bin b shows coarse coordinate u = (b + 0.5) / k - 0.5 (before the Doppler shift).
        self._u0 = ((np.arange(params.range_bins) + 0.5) / k - 0.5).astype(np.float32)

    def _smooth(self, x: np.ndarray, k_range: np.ndarray, k_az: np.ndarray) -> np.ndarray:
        """Separable filter along range (wrap-free) and azimuth (circular)."""
        pad = len(k_az) // 2
        x = np.concatenate([x[-pad:], x, x[:pad]])
        return cv2.sepFilter2D(x, cv2.CV_32F, k_range, k_az, borderType=cv2.BORDER_REFLECT)[pad:-pad]

    def render(self, geom: RadarGeometry, rng: np.random.Generator, stamp_us: int,
               radial_speed: np.ndarray | None = None) -> PolarScan:
        p, m = self.params, self.model
        a_n, s_n = geom.power.shape
        gain = np.float32(10 ** (m.gain_db / 10))
        loss = self._loss[:s_n] if s_n <= self.n_s else np.maximum(geom.ranges_m, 0.5) ** -m.range_exponent
        sig = (geom.power + geom.ghost_power) * (gain * loss)[None, :]
        # Azimuth beam and range point-spread (incoherent), then azimuth sidelobes.
        sig = self._smooth(sig, self._k_range, self._k_az)
        if m.skirt_db > -100:
            # Phase-noise skirt: a strong return leaks along its azimuth row, both ways
            # (the radial streaks through bright targets in real scans).
            # Two box passes = a triangle of half-length w with peak 1/w; scaled to peak 1.
            w = max(1, int(round(m.skirt_length_m / (m.sample_step_bins * p.range_resolution_m))))
            sk = cv2.blur(cv2.blur(sig, (w, 1), borderType=cv2.BORDER_REPLICATE), (w, 1),
                          borderType=cv2.BORDER_REPLICATE)
            sig += np.float32(2 * 10 ** (m.skirt_db / 10) * w) * sk
        sl = np.float32(10 ** (m.azimuth_sidelobe_db / 10))
        o = m.azimuth_sidelobe_offset
        sig += sl * (np.roll(sig, o, axis=0) + np.roll(sig, -o, axis=0))
        sig += self._noise[None, :s_n]
        # Multi-look speckle: mean-1 gamma(L) from the normal bank, correlated over neighbours.
        n = a_n * s_n
        off = int(rng.integers(0, 65536))
        z = self._bank[off:off + 2 * self._looks * n].reshape(2 * self._looks, a_n, s_n)
        speckle = np.einsum("lij,lij->ij", z, z) * np.float32(1.0 / (2 * self._looks))
        pw = sig * speckle
        pw += self._ring[None, :s_n] * (1.0 + 0.2 * rng.standard_normal((a_n, 1), dtype=np.float32))
        x = 10.0 * np.log10(np.maximum(pw, 1e-12)) * np.float32(1.0 / m.span_db)
        # Saturation: soft compression above the knee towards max_output.
        knee, top = m.saturation, m.max_output
        sat = x > knee
        x[sat] = knee + (top - knee) * (1 - np.exp(-(x[sat] - knee) / max(top - knee, 1e-3)))
        # One remap: coarse samples -> fine bins, with the per-azimuth Doppler range shift.
        u = np.broadcast_to(self._u0[None, :], (a_n, p.range_bins))
        if radial_speed is not None:
            shift = (m.doppler_beta * np.asarray(radial_speed, np.float64) /
                     (m.sample_step_bins * p.range_resolution_m)).astype(np.float32)
            u = u - shift[:, None]
        v = np.broadcast_to(np.arange(a_n, dtype=np.float32)[:, None], (a_n, p.range_bins))
        fine = cv2.remap(x.astype(np.float32), np.ascontiguousarray(u), np.ascontiguousarray(v), cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)
        q = _LEVELS[np.clip(np.rint(fine * 255.0), 0, 255).astype(np.uint8)]
        out = q.astype(np.float32) * np.float32(1.0 / 255.0)
        enc = (np.arange(a_n) * p.encoder_size // a_n).astype(np.uint16)
        period_us = 1e6 / p.rotation_hz
        stamps = stamp_us + np.round((np.arange(a_n) - a_n // 2) * period_us / a_n).astype(np.int64)
        return PolarScan(out, stamps, enc, p.range_resolution_m, p.encoder_size)
