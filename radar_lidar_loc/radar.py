"""Polar radar scans (Navtech / Oxford layout) and the images made from them.

Frames: a scan lives in the `radar` frame (REP-103: x forward, y left). The Oxford dataset stores
azimuths as encoder values that grow CLOCKWISE seen from above; `PolarScan.azimuths_rad` gives
them in REP-103 (counter-clockwise), `PolarScan.azimuths_cw_rad` as stored.

Oxford layout, one row per azimuth: int64 little-endian timestamp (µs), uint16 encoder value, one
valid byte (255), then the range bins as uint8 (power / 255).
"""

from __future__ import annotations

import array
import functools
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from radar_lidar_loc.errors import BadInputError

OXFORD_META_COLUMNS = 11
LAYOUTS = ("oxford", "azimuth_rows", "mulran")

# Navtech CTS350-X (the radar of Oxford Radar RobotCar and of our simulator): every default that
# is a property of the sensor comes from these.
CTS350X_AZIMUTHS = 400
CTS350X_RANGE_BINS = 3768
CTS350X_RANGE_RESOLUTION_M = 0.0432  # m per range bin
CTS350X_ENCODER_SIZE = 5600  # encoder counts per revolution
CTS350X_ROTATION_HZ = 4.0
# Doppler range shift (s: m of apparent range per m/s of radial speed; Burnett et al. 2021).
CTS350X_DOPPLER_BETA_S = 0.049


@dataclass(frozen=True)
class RadarParams:
    """Sensor parameters (defaults: Navtech CTS350-X as in Oxford Radar RobotCar)."""

    azimuths: int = CTS350X_AZIMUTHS
    range_bins: int = CTS350X_RANGE_BINS
    range_resolution_m: float = CTS350X_RANGE_RESOLUTION_M
    encoder_size: int = CTS350X_ENCODER_SIZE
    rotation_hz: float = CTS350X_ROTATION_HZ

    def __post_init__(self) -> None:
        if self.azimuths <= 1 or self.range_bins <= 0:
            raise BadInputError(f"radar params need azimuths > 1 and range_bins > 0, got {self}")
        if self.range_resolution_m <= 0 or self.rotation_hz <= 0 or self.encoder_size <= 0:
            raise BadInputError(f"radar params must be positive, got {self}")


@dataclass
class PolarScan:
    """One radar sweep: azimuths x range bins.

    Attributes:
        intensities: (A, B) float32 in [0, 1] (uint8 power / 255).
        timestamps_us: (A,) int64 time of each azimuth, microseconds (UNIX or bag clock).
        encoder_values: (A,) uint16; clockwise angle = value * 2*pi / encoder_size.
        range_resolution_m: metres per range bin; bin k covers [k, k+1) * resolution.
        encoder_size: encoder counts per revolution.
        valid: (A,) uint8 flag per azimuth (255 = valid).
    """

    intensities: np.ndarray
    timestamps_us: np.ndarray
    encoder_values: np.ndarray
    range_resolution_m: float = CTS350X_RANGE_RESOLUTION_M
    encoder_size: int = CTS350X_ENCODER_SIZE
    valid: np.ndarray | None = field(default=None)

    def __post_init__(self) -> None:
        self.intensities = np.asarray(self.intensities, dtype=np.float32)
        self.timestamps_us = np.asarray(self.timestamps_us, dtype=np.int64)
        self.encoder_values = np.asarray(self.encoder_values, dtype=np.uint16)
        if self.valid is None:
            self.valid = np.full(len(self.timestamps_us), 255, dtype=np.uint8)
        self.valid = np.asarray(self.valid, dtype=np.uint8)
        if self.intensities.ndim != 2 or min(self.intensities.shape) == 0:
            raise BadInputError(f"radar intensities must be a non-empty 2D array, got shape {self.intensities.shape}")
        a = self.intensities.shape[0]
        for name in ("timestamps_us", "encoder_values", "valid"):
            if getattr(self, name).shape != (a,):
                raise BadInputError(f"radar {name} must have one entry per azimuth ({a}), got {getattr(self, name).shape}")
        if self.range_resolution_m <= 0:
            raise BadInputError(f"range_resolution_m must be positive, got {self.range_resolution_m}")

    # ------------------------------------------------------------------ angles and time
    @property
    def azimuths_cw_rad(self) -> np.ndarray:
        """(A,) angle of each azimuth, clockwise from forward seen from above (Oxford), radians."""
        return self.encoder_values.astype(np.float64) * (2.0 * np.pi / self.encoder_size)

    @property
    def azimuths_rad(self) -> np.ndarray:
        """(A,) REP-103 azimuth (counter-clockwise from forward), radians: `-azimuths_cw_rad`."""
        return -self.azimuths_cw_rad

    @property
    def stamp_us(self) -> int:
        """Timestamp of the scan's middle azimuth (µs): the scan's reference time."""
        return int(self.timestamps_us[len(self.timestamps_us) // 2])

    @property
    def shape(self) -> tuple[int, int]:
        return self.intensities.shape

    # ------------------------------------------------------------------ readers
    @staticmethod
    def from_oxford_array(raw: np.ndarray, range_resolution_m: float = CTS350X_RANGE_RESOLUTION_M,
                        encoder_size: int = CTS350X_ENCODER_SIZE) -> PolarScan:
        """Parse an Oxford-layout uint8 array (A, 11 + B) into a scan."""
        raw = np.asarray(raw)
        if raw.dtype != np.uint8 or raw.ndim != 2:
            raise BadInputError(f"Oxford radar data must be a 2D uint8 image, got {raw.dtype} with shape {raw.shape}")
        if raw.shape[1] <= OXFORD_META_COLUMNS or raw.shape[0] < 2:
            raise BadInputError(
                f"Oxford radar image must have >= 2 rows and more than {OXFORD_META_COLUMNS} columns "
                f"(8 timestamp + 2 encoder + 1 valid + bins), got {raw.shape}"
            )
        raw = np.ascontiguousarray(raw)
        stamps = raw[:, 0:8].copy().view("<i8").reshape(-1).astype(np.int64)
        encoders = raw[:, 8:10].copy().view("<u2").reshape(-1).astype(np.uint16)
        valid = raw[:, 10].copy()
        if np.any(encoders >= encoder_size):
            bad = int(encoders.max())
            raise BadInputError(
                f"radar encoder value {bad} >= encoder size {encoder_size}: not an Oxford-layout scan "
                "(check the radar.layout parameter)"
            )
        if np.any(np.diff(stamps) < 0):
            raise BadInputError("radar azimuth timestamps go backwards within the scan: corrupt or not Oxford layout")
        return PolarScan(_unit_intensities(raw[:, OXFORD_META_COLUMNS:]), stamps, encoders,
                         range_resolution_m, encoder_size, valid)

    @staticmethod
    def from_oxford_png(path: str | Path, range_resolution_m: float = CTS350X_RANGE_RESOLUTION_M,
                        encoder_size: int = CTS350X_ENCODER_SIZE) -> PolarScan:
        """Read an Oxford Radar RobotCar polar PNG (see module docstring)."""
        path = Path(path)
        if not path.is_file():
            raise BadInputError(f"radar PNG {path} does not exist")
        data = np.fromfile(path, dtype=np.uint8)
        try:
            return decode_png(data.tobytes(), "oxford", RadarParams(range_resolution_m=range_resolution_m,
                                                                   encoder_size=encoder_size), 0)
        except BadInputError as exc:
            raise BadInputError(f"{path}: {exc}") from exc

    @staticmethod
    def from_azimuth_rows(raw: np.ndarray, stamp_us: int, params: RadarParams = RadarParams()) -> PolarScan:
        """Plain (A, B) uint8 azimuth rows with no metadata.

        Azimuths are assumed evenly spaced clockwise starting at 0, swept in `1 / rotation_hz`
        seconds with `stamp_us` the middle azimuth's time.
        """
        raw = np.asarray(raw)
        if raw.dtype != np.uint8 or raw.ndim != 2 or min(raw.shape) == 0:
            raise BadInputError(f"azimuth-rows radar data must be a non-empty 2D uint8 array, got {raw.dtype} {raw.shape}")
        a = raw.shape[0]
        encoders = np.round(np.arange(a) * params.encoder_size / a).astype(np.uint16)
        period_us = 1e6 / params.rotation_hz
        stamps = stamp_us + np.round((np.arange(a) - a // 2) * period_us / a).astype(np.int64)
        return PolarScan(_unit_intensities(raw), stamps, encoders, params.range_resolution_m, params.encoder_size)

    @staticmethod
    def from_mulran(raw: np.ndarray, stamp_us: int, params: RadarParams = RadarParams(range_resolution_m=0.0595238)) -> PolarScan:
        """MulRan's transposed polar image: (B range rows, A azimuth columns), uint8."""
        raw = np.asarray(raw)
        if raw.dtype != np.uint8 or raw.ndim != 2:
            raise BadInputError(f"MulRan radar data must be a 2D uint8 array, got {raw.dtype} {raw.shape}")
        return PolarScan.from_azimuth_rows(np.ascontiguousarray(raw.T), stamp_us, params)

    # ------------------------------------------------------------------ writers
    def to_oxford_array(self) -> np.ndarray:
        """Oxford-layout uint8 array (A, 11 + B); bit-exact inverse of `from_oxford_array`."""
        a, b = self.intensities.shape
        out = np.empty((a, OXFORD_META_COLUMNS + b), dtype=np.uint8)
        out[:, 0:8] = self.timestamps_us.astype("<i8").view(np.uint8).reshape(a, 8)
        out[:, 8:10] = self.encoder_values.astype("<u2").view(np.uint8).reshape(a, 2)
        out[:, 10] = self.valid
        out[:, OXFORD_META_COLUMNS:] = np.clip(np.rint(self.intensities * 255.0), 0, 255).astype(np.uint8)
        return out

    def to_oxford_png(self, path: str | Path) -> None:
        """Write the scan as an Oxford-layout 8-bit grey PNG (lossless)."""
        ok, buf = cv2.imencode(".png", self.to_oxford_array())
        if not ok:
            raise BadInputError(f"could not encode radar scan as PNG for {path}")
        Path(path).write_bytes(buf.tobytes())

    # ------------------------------------------------------------------ images
    def wrapped_rows(self) -> np.ndarray:
        """(A + 2, B) float32: the intensities with the last azimuth above the first and the first
        below the last, so that bilinear sampling (`cv2.remap`) wraps across 0/360 degrees; row r
        + 1 is azimuth r. Built once per intensity array (6 MB for a Navtech scan: every BEV of the
        scan shares it); read-only."""
        cached = getattr(self, "_wrapped", None)
        if cached is None or cached[0] is not self.intensities:
            arr = np.concatenate([self.intensities[-1:], self.intensities, self.intensities[:1]], axis=0)
            arr.flags.writeable = False
            cached = (self.intensities, arr)
            self._wrapped = cached
        return cached[1]

    def to_cartesian(self, resolution_m: float, width_px: int,
                     velocity: tuple[float, float, float] | None = None) -> np.ndarray:
        """Cartesian BEV image (W, W) float32 in the radar frame.

        Row 0 = forward (+x), column 0 = left (+y), the sensor at the centre; sampled exactly as
        the Oxford SDK's `radar_polar_to_cartesian` with crossover interpolation (bilinear,
        wrap-around across 0/360 degrees). Pixels beyond the last range bin are 0.

        `velocity` = (vx, vy, yaw_rate) of the radar during the sweep (m/s, m/s, rad/s, radar
        frame) motion-compensates the image to the reference time `stamp_us` (see
        `motion_compensated`); the maps are then computed per scan (about a millisecond per
        10^4 pixels) instead of cached.
        """
        if resolution_m <= 0 or width_px <= 0:
            raise BadInputError(f"to_cartesian needs resolution_m > 0 and width_px > 0, got {resolution_m}, {width_px}")
        az = self.azimuths_cw_rad
        padded = self.wrapped_rows()
        if velocity is None:
            map_u, map_v = _cartesian_maps(float(resolution_m), int(width_px), float(self.range_resolution_m),
                                           float(az[0]), float(az[1] - az[0]))
        else:
            c0 = (width_px - 1) / 2.0
            idx = (c0 - np.arange(width_px, dtype=np.float32)) * np.float32(resolution_m)
            px, py = np.meshgrid(idx, idx, indexing="ij")  # x from rows, y from columns (BEV convention)
            map_u, map_v = self._polar_source(px, py, *velocity)
        return cv2.remap(padded, map_u, map_v, cv2.INTER_LINEAR)

    def _polar_source(self, px: np.ndarray, py: np.ndarray, vx: float, vy: float,
                      yaw_rate: float) -> tuple[np.ndarray, np.ndarray]:
        """remap coordinates (range index, padded row index) in this scan of points (px, py) given
        in the radar frame at the reference time, for a radar moving at constant velocity.

        The azimuth that saw a point is found from its bearing, the sensor pose at that azimuth's
        time from the velocity, and the point re-expressed in that pose (one fixed-point step:
        the error is second order in the sweep's small motion).
        """
        a = len(self.timestamps_us)
        t_rel = ((self.timestamps_us - self.stamp_us) * 1e-6).astype(np.float32)  # s, per azimuth
        az_cw = self.azimuths_cw_rad
        step = np.float32(az_cw[1] - az_cw[0])
        two_pi = np.float32(2.0 * np.pi)
        row = np.mod(np.mod(-np.arctan2(py, px), two_pi) - np.float32(az_cw[0]), two_pi) / step
        t = np.interp(row.ravel(), np.arange(a, dtype=np.float32), t_rel).astype(np.float32).reshape(row.shape)
        qx, qy = px - np.float32(vx) * t, py - np.float32(vy) * t
        dth = np.float32(-yaw_rate) * t
        c, s = np.cos(dth), np.sin(dth)
        sx, sy = c * qx - s * qy, s * qx + c * qy
        row = np.mod(np.mod(-np.arctan2(sy, sx), two_pi) - np.float32(az_cw[0]), two_pi) / step
        rr = np.float32(self.range_resolution_m)
        map_u = (np.hypot(sx, sy) - rr / 2) / rr
        return map_u.astype(np.float32), (row + 1.0).astype(np.float32)

    def motion_compensated(self, vx: float, vy: float, yaw_rate: float) -> PolarScan:
        """The scan as if every azimuth had been measured at the reference time `stamp_us`.

        Args:
            vx, vy: radar velocity during the sweep in the radar frame (m/s, REP-103).
            yaw_rate: counter-clockwise rotation rate (rad/s).

        Assumes constant velocity over the sweep. Each output cell (azimuth row i, range bin k) is
        the point at that range and azimuth in the radar frame at the reference time, sampled
        bilinearly from the azimuth that saw it. All timestamps of the result equal `stamp_us`.
        For a Cartesian image, `to_cartesian(..., velocity=...)` does the same on fewer pixels.
        """
        a, b = self.intensities.shape
        ranges = ((np.arange(b) + 0.5) * self.range_resolution_m).astype(np.float32)
        ang = (-self.azimuths_cw_rad).astype(np.float32)[:, None]
        px = ranges[None, :] * np.cos(ang)
        py = ranges[None, :] * np.sin(ang)
        map_u, map_v = self._polar_source(px, py, vx, vy, yaw_rate)
        padded = self.wrapped_rows()
        out = cv2.remap(padded, map_u, map_v, cv2.INTER_LINEAR)
        assert self.valid is not None  # set in __post_init__
        return PolarScan(out, np.full(a, self.stamp_us, dtype=np.int64), self.encoder_values.copy(),
                         self.range_resolution_m, self.encoder_size, self.valid.copy())

    def to_ring_sector(self, rings: int = 40, sectors: int = 120, max_range_m: float = 80.0) -> np.ndarray:
        """Polar image for place recognition: (rings, sectors) float32, mean intensity per cell.

        Ring i covers range [i, i+1) * max_range_m / rings; sector j covers the clockwise angle
        [j, j+1) * 2*pi / sectors from forward (see docs/internal-api.md).
        """
        if rings <= 0 or sectors <= 0 or max_range_m <= 0:
            raise BadInputError(
                f"to_ring_sector needs positive rings, sectors, max_range_m; got {rings}, {sectors}, {max_range_m}")
        a, b = self.intensities.shape
        n_bins = min(b, int(round(max_range_m / self.range_resolution_m)))
        ring_starts = -(-np.arange(rings) * n_bins // rings)  # first bin of each ring (ceil division)
        per_ring = np.add.reduceat(self.intensities[:, :n_bins], ring_starts, axis=1, dtype=np.float64)
        per_ring /= np.diff(np.append(ring_starts, n_bins))[None, :]
        # Integer arithmetic on encoder counts: exact at sector boundaries.
        sector_of_row = (self.encoder_values.astype(np.int64) * sectors // self.encoder_size) % sectors
        onehot = np.zeros((sectors, a))
        onehot[sector_of_row, np.arange(a)] = 1.0
        out = onehot @ per_ring
        counts = onehot.sum(axis=1)
        filled = counts > 0
        out[filled] /= counts[filled, None]
        if not filled.all():
            # Fewer azimuths than sectors: fill empty sectors from their circular neighbours.
            idx = np.arange(sectors)
            src = idx[filled]
            for j in idx[~filled]:
                out[j] = out[src[np.argmin(np.abs(((src - j) + sectors / 2) % sectors - sectors / 2))]]
        return out.T.astype(np.float32)


@functools.lru_cache(maxsize=16)
def _cartesian_maps(res: float, width: int, range_res: float, az0: float, az_step: float) -> tuple[np.ndarray, np.ndarray]:
    """cv2.remap maps for `to_cartesian`, cached per (resolution, width, bin size, azimuth grid).

    Grid as the Oxford SDK: coordinates symmetric about the centre; the angle is measured from
    forward towards the right; range index (r - res/2) / res; azimuth index (angle - az0) / step,
    plus 1 for the wrap-around row padded on top.
    """
    half = (width / 2.0 - 0.5) * res if width % 2 == 0 else (width // 2) * res
    coords = np.linspace(-half, half, width)
    right, fwd = np.meshgrid(coords, -coords)  # right: columns, fwd: rows (row 0 = forward)
    rng = np.sqrt(right * right + fwd * fwd)
    ang = np.arctan2(right, fwd)
    ang = ang + (ang < 0) * 2.0 * np.pi
    map_u = ((rng - range_res / 2.0) / range_res).astype(np.float32)
    map_v = ((ang - az0) / az_step + 1.0).astype(np.float32)
    map_u.setflags(write=False)
    map_v.setflags(write=False)
    return map_u, map_v


def _unit_intensities(raw: np.ndarray) -> np.ndarray:
    """uint8 power -> float32 in [0, 1], divided in place (one 6 MB array per scan, not two)."""
    out = raw.astype(np.float32)
    out /= np.float32(255.0)
    return out


def _check_layout(layout: str) -> None:
    if layout not in LAYOUTS:
        raise BadInputError(f"radar layout '{layout}' is unknown: use one of {', '.join(LAYOUTS)}")


def _scan_from_array(raw: np.ndarray, layout: str, params: RadarParams, stamp_us: int) -> PolarScan:
    """Interpret a decoded 2D uint8 array in the given layout."""
    if layout == "oxford":
        return PolarScan.from_oxford_array(raw, params.range_resolution_m, params.encoder_size)
    if layout == "azimuth_rows":
        return PolarScan.from_azimuth_rows(raw, stamp_us, params)
    return PolarScan.from_mulran(raw, stamp_us, params)


def decode_image(encoding: str, height: int, width: int, step: int,
                 data: bytes | bytearray | memoryview | array.array | np.ndarray, layout: str,
                 params: RadarParams = RadarParams(), stamp_us: int = 0) -> PolarScan:
    """Turn `sensor_msgs/Image` fields into a scan, validating each field.

    `data`: the pixels, any bytes-like buffer (rclpy gives `Image.data` as an `array.array`,
    rosbags as a numpy array), read where it lies: a copy of the 1.5 MB first was a third of
    the decode (the scan's float intensities are its one conversion).
    `stamp_us` (the message's header stamp) is used only by layouts without per-azimuth
    timestamps. Raises `BadInputError` naming the field and value that do not fit.
    """
    _check_layout(layout)
    if encoding not in ("mono8", "8UC1"):
        raise BadInputError(f"radar image encoding '{encoding}' is not supported: publish mono8")
    if height <= 0 or width <= 0:
        raise BadInputError(f"radar image has zero size (height={height}, width={width})")
    if step != width:
        raise BadInputError(f"radar image step {step} must equal width {width} for mono8")
    try:
        flat = np.frombuffer(data, dtype=np.uint8)
    except (TypeError, ValueError, BufferError):  # not a buffer, or not a contiguous one
        raise BadInputError(f"radar image data ({type(data).__name__}) is not a contiguous byte buffer") from None
    if flat.size != height * step:
        raise BadInputError(f"radar image data has {flat.size} bytes, expected height*step = {height * step} (truncated?)")
    if layout == "oxford" and width <= OXFORD_META_COLUMNS:
        raise BadInputError(f"radar image width {width} does not fit the oxford layout (needs > {OXFORD_META_COLUMNS} columns)")
    raw = flat.reshape(height, width)
    raw.flags.writeable = False  # a view of the caller's buffer: nothing downstream may write it
    return _scan_from_array(raw, layout, params, stamp_us)


def decode_png(data: bytes, layout: str, params: RadarParams = RadarParams(), stamp_us: int = 0) -> PolarScan:
    """Turn PNG bytes (a file, or `sensor_msgs/CompressedImage` data) into a scan."""
    _check_layout(layout)
    if len(data) < 8 or data[:8] != b"\x89PNG\r\n\x1a\n":
        raise BadInputError("radar data is not a PNG (missing PNG signature)")
    raw = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise BadInputError("radar PNG could not be decoded (truncated or corrupt)")
    if raw.ndim != 2 or raw.dtype != np.uint8:
        raise BadInputError(f"radar PNG must be 8-bit single-channel, got dtype {raw.dtype} with shape {raw.shape}")
    return _scan_from_array(raw, layout, params, stamp_us)


@dataclass(frozen=True)
class RadarInputConfig:
    """How to read radar messages on a topic: the layout and the sensor parameters.

    `layout`: "oxford" (per-azimuth metadata), "azimuth_rows" (plain azimuth rows) or "mulran"
    (transposed range rows). The other fields are `RadarParams` (used where the layout carries no
    metadata, and for the range resolution always).
    """

    layout: str = "oxford"
    azimuths: int = CTS350X_AZIMUTHS
    range_bins: int = CTS350X_RANGE_BINS
    range_resolution_m: float = CTS350X_RANGE_RESOLUTION_M
    encoder_size: int = CTS350X_ENCODER_SIZE
    rotation_hz: float = CTS350X_ROTATION_HZ

    def __post_init__(self) -> None:
        _check_layout(self.layout)
        self.params()  # validates the numbers

    def params(self) -> RadarParams:
        return RadarParams(self.azimuths, self.range_bins, self.range_resolution_m, self.encoder_size,
                           self.rotation_hz)
