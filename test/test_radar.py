"""PolarScan on the real Oxford sample: reading, Cartesian conversion, round trips, ring x sector."""

import array
import math

import cv2
import numpy as np
import pytest
from conftest import OXFORD_DIR, oxford_scan_paths

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.radar import PolarScan, RadarParams, decode_image, decode_png


def test_reads_every_real_scan():
    paths = oxford_scan_paths()
    assert len(paths) == 11
    listed = [int(line.split()[0]) for line in (OXFORD_DIR / "radar.timestamps").read_text().split("\n") if line]
    for p in paths:
        s = PolarScan.from_oxford_png(p)
        assert s.intensities.shape == (400, 3768) and s.intensities.dtype == np.float32
        assert 0.0 <= s.intensities.min() and s.intensities.max() <= 1.0
        assert np.all(np.diff(s.timestamps_us) > 0), "per-azimuth timestamps must increase"
        name_us = int(p.stem)
        assert name_us in listed
        # The file is named by its first azimuth's time; one sweep lasts about 250 ms.
        assert s.timestamps_us[0] == name_us
        assert 0.2e6 < s.timestamps_us[-1] - s.timestamps_us[0] < 0.3e6
        assert np.all(np.diff(s.azimuths_rad) < 0), "REP-103 azimuths decrease in Oxford row order"
        assert np.all(np.diff(s.azimuths_cw_rad) > 0)
        assert s.range_resolution_m == pytest.approx(0.0432)


def test_clear_errors_for_non_radar_pngs(tmp_path):
    src = oxford_scan_paths()[0].read_bytes()
    trunc = tmp_path / "truncated.png"
    trunc.write_bytes(src[: len(src) // 3])
    with pytest.raises(BadInputError, match="truncated.png"):
        PolarScan.from_oxford_png(trunc)
    pic = tmp_path / "picture.png"
    img = np.zeros((64, 64, 3), np.uint8)
    cv2.circle(img, (32, 32), 20, (0, 128, 255), -1)
    cv2.imwrite(str(pic), img)
    with pytest.raises(BadInputError, match="8-bit single-channel"):
        PolarScan.from_oxford_png(pic)
    grey = tmp_path / "grey.png"
    cv2.imwrite(str(grey), np.full((64, 64), 200, np.uint8))  # encoder bytes 200,200 = 51400 > 5600
    with pytest.raises(BadInputError, match="encoder"):
        PolarScan.from_oxford_png(grey)
    with pytest.raises(BadInputError, match="does not exist"):
        PolarScan.from_oxford_png(tmp_path / "missing.png")


def _reference_cartesian(scan: PolarScan, res: float, width: int) -> np.ndarray:
    """Straightforward per-pixel form of the Oxford SDK formula (bilinear, crossover padding)."""
    az = scan.azimuths_cw_rad
    data = np.concatenate([scan.intensities[-1:], scan.intensities, scan.intensities[:1]], 0).astype(np.float64)
    half = (width / 2 - 0.5) * res if width % 2 == 0 else (width // 2) * res
    out = np.zeros((width, width))
    step = (2 * half) / (width - 1)
    for r in range(width):
        fwd = half - r * step
        for c in range(width):
            right = -half + c * step
            rng = math.hypot(fwd, right)
            ang = math.atan2(right, fwd)
            if ang < 0:
                ang += 2 * math.pi
            u = (rng - scan.range_resolution_m / 2) / scan.range_resolution_m
            v = (ang - az[0]) / (az[1] - az[0]) + 1
            u0, v0 = math.floor(u), math.floor(v)
            du, dv = u - u0, v - v0
            acc = 0.0
            for vv, wv in ((v0, 1 - dv), (v0 + 1, dv)):
                for uu, wu in ((u0, 1 - du), (u0 + 1, du)):
                    if 0 <= vv < data.shape[0] and 0 <= uu < data.shape[1]:
                        acc += wv * wu * data[vv, uu]
            out[r, c] = acc
    return out


def test_to_cartesian_matches_sdk_formula_on_real_scan():
    scan = PolarScan.from_oxford_png(oxford_scan_paths()[3])
    for res, width in ((0.25, 101), (0.5, 64)):
        ours = scan.to_cartesian(res, width)
        ref = _reference_cartesian(scan, res, width)
        assert ours.shape == (width, width) and ours.dtype == np.float32
        # cv2.remap interpolates with 5-bit fixed-point weights: differences stay below 1/32 of
        # the local intensity step, i.e. well under 0.02 on these [0, 1] images.
        assert np.max(np.abs(ours - ref)) < 0.02
        assert np.mean(np.abs(ours - ref)) < 1e-3


def test_bright_reflector_lands_at_the_right_pixel():
    params = RadarParams()
    raw = np.zeros((400, 3768), np.uint8)
    # A reflector 40 m away, 30 deg to the LEFT of forward (REP-103 azimuth +30 deg), i.e. at the
    # clockwise angle 330 deg.
    row = int(round(330.0 / 360.0 * 400))
    rng_bin = int(40.0 / params.range_resolution_m)
    raw[row - 1:row + 2, rng_bin - 3:rng_bin + 4] = 255
    scan = PolarScan.from_azimuth_rows(raw, 1_000_000, params)
    img = scan.to_cartesian(0.5, 256)
    r, c = np.unravel_index(np.argmax(img), img.shape)
    c0 = (256 - 1) / 2
    x, y = (c0 - r) * 0.5, (c0 - c) * 0.5
    assert x == pytest.approx(40 * math.cos(math.radians(30)), abs=1.0)
    assert y == pytest.approx(40 * math.sin(math.radians(30)), abs=1.0)  # left is +y: column left of centre
    assert r < c0 and c < c0


def test_round_trips_png_message_bytes(tmp_path):
    p = oxford_scan_paths()[0]
    original = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    scan = PolarScan.from_oxford_png(p)
    raw = scan.to_oxford_array()
    assert np.array_equal(raw, original)
    # -> Image message fields -> scan again
    again = decode_image("mono8", raw.shape[0], raw.shape[1], raw.shape[1], raw.tobytes(), "oxford")
    assert np.array_equal(again.to_oxford_array(), original)
    out = tmp_path / "copy.png"
    again.to_oxford_png(out)
    assert np.array_equal(cv2.imread(str(out), cv2.IMREAD_UNCHANGED), original)
    # CompressedImage path: PNG bytes
    assert np.array_equal(decode_png(p.read_bytes(), "oxford").to_oxford_array(), original)


def test_image_message_data_decoded_without_a_copy():
    """rclpy hands `Image.data` over as an array.array, rosbags as a numpy array: both are read
    where they lie, and the caller's buffer is left as it was."""
    raw = cv2.imread(str(oxford_scan_paths()[0]), cv2.IMREAD_UNCHANGED)
    data = array.array("B", raw.tobytes())
    scan = decode_image("mono8", raw.shape[0], raw.shape[1], raw.shape[1], data, "oxford")
    assert np.array_equal(scan.to_oxford_array(), raw)
    assert data.tobytes() == raw.tobytes()
    # rosbags gives a numpy array: the same path
    again = decode_image("mono8", raw.shape[0], raw.shape[1], raw.shape[1], raw.reshape(-1), "oxford")
    assert np.array_equal(again.intensities, scan.intensities)
    with pytest.raises(BadInputError, match="not a contiguous byte buffer"):
        decode_image("mono8", 2, 2, 2, [0, 1, 2, 3], "azimuth_rows")


def test_other_layouts_and_bad_fields():
    params = RadarParams(range_bins=3360, range_resolution_m=0.0595238)
    rng = np.random.default_rng(0)
    rows = rng.integers(0, 255, (400, 3360), dtype=np.uint8)
    s = decode_image("mono8", 400, 3360, 3360, rows.tobytes(), "azimuth_rows", params, 5_000_000)
    assert s.shape == (400, 3360) and s.stamp_us == 5_000_000
    assert np.all(np.diff(s.azimuths_cw_rad) > 0)
    m = decode_image("mono8", 3360, 400, 400, np.ascontiguousarray(rows.T).tobytes(), "mulran", params, 5_000_000)
    assert np.array_equal(m.intensities, s.intensities)
    with pytest.raises(BadInputError, match="encoding"):
        decode_image("rgb8", 400, 3360, 3360, rows.tobytes(), "azimuth_rows", params)
    with pytest.raises(BadInputError, match="truncated"):
        decode_image("mono8", 400, 3360, 3360, rows.tobytes()[:1000], "azimuth_rows", params)
    with pytest.raises(BadInputError, match="zero size"):
        decode_image("mono8", 0, 0, 0, b"", "oxford", params)
    with pytest.raises(BadInputError, match="layout"):
        decode_image("mono8", 400, 3360, 3360, rows.tobytes(), "velodyne", params)


def test_motion_compensation_moves_returns_to_reference_time():
    params = RadarParams()
    raw = np.zeros((400, 3768), np.uint8)
    # A wall 30 m ahead, perpendicular to the driving direction, seen by every forward azimuth.
    for i in range(400):
        cw = i * 2 * math.pi / 400
        if math.cos(cw) > 0.5:
            rng = 30.0 / math.cos(cw)
            raw[i, int(rng / params.range_resolution_m)] = 255
    scan = PolarScan.from_azimuth_rows(raw, 10_000_000, params)
    # Every row saw the wall 30 m ahead of the sensor AT ITS OWN TIME. Driving forward at 10 m/s,
    # the sensor was at x = v * t relative to its reference pose, so in the reference frame the
    # wall is at x = 30 + v * t: early rows (t < 0) put it nearer, late rows farther.
    comp = scan.motion_compensated(10.0, 0.0, 0.0)
    t_rel = (scan.timestamps_us - scan.stamp_us) * 1e-6
    for i in (5, 395):
        k = int(np.argmax(comp.intensities[i]))
        got = (k + 0.5) * params.range_resolution_m
        cw = i * 2 * math.pi / 400
        expected = (30.0 + 10.0 * t_rel[i]) / math.cos(cw)
        assert got == pytest.approx(expected, abs=0.15)
    assert np.all(comp.timestamps_us == scan.stamp_us)
    # With no motion the resampling is the identity up to float32 geometry (1e-3 of full scale).
    still = scan.motion_compensated(0.0, 0.0, 0.0)
    assert np.abs(still.intensities - scan.intensities).max() < 1e-3
    # The Cartesian path compensates the same way: the wall's forward row in the image moves to
    # the reference-time position, and no motion reproduces the plain SDK image.
    assert np.abs(scan.to_cartesian(0.5, 128, velocity=(0.0, 0.0, 0.0)) - scan.to_cartesian(0.5, 128)).max() < 1e-3
    img = scan.to_cartesian(0.25, 301, velocity=(10.0, 0.0, 0.0))
    c0 = 150
    # Columns just left/right of forward were seen late/early; their wall rows differ by ~2.5 m.
    left_row = np.argmax(img[:, c0 - 8])  # left of forward = late in the sweep (t > 0), farther
    right_row = np.argmax(img[:, c0 + 8])
    x_left, x_right = (c0 - left_row) * 0.25, (c0 - right_row) * 0.25
    assert x_left - x_right == pytest.approx(2.45, abs=0.5)


def test_ring_sector_shape_and_bearing():
    params = RadarParams()
    raw = np.zeros((400, 3768), np.uint8)
    raw[100, int(20 / params.range_resolution_m):int(22 / params.range_resolution_m)] = 255  # cw 90 deg (right)
    scan = PolarScan.from_azimuth_rows(raw, 0, params)
    rs = scan.to_ring_sector(40, 120, 80.0)
    assert rs.shape == (40, 120)
    ring, sector = np.unravel_index(np.argmax(rs), rs.shape)
    assert ring == 10  # 20-22 m with 2 m rings
    assert sector == 30  # 90 deg clockwise / 3 deg per sector
    real = PolarScan.from_oxford_png(oxford_scan_paths()[0]).to_ring_sector()
    assert real.shape == (40, 120) and np.isfinite(real).all() and real.max() > 0.1
