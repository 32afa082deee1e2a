"""radar_lidar_loc.lidar: height band, BEV raster, ring x sector images (same convention as radar)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.lidar import (
    HeightBand,
    bev_counts,
    bev_occupancy,
    height_band,
    max_height_cells,
    ring_sector_counts,
    ring_sector_occupancy,
    scan_context_max_height,
    voxel_downsample,
)
from radar_lidar_loc.radar import PolarScan


def test_height_band_keeps_half_open_interval():
    pts = np.array([[0, 0, -0.5], [1, 0, 0.2], [2, 0, 0.79], [3, 0, 0.8], [4, 0, 2.0]], dtype=np.float32)
    kept = height_band(pts, 0.2, 0.8)
    assert kept[:, 0].tolist() == [1, 2]
    with pytest.raises(BadInputError):
        height_band(np.zeros((3, 2)), 0, 1)
    with pytest.raises(BadInputError):
        HeightBand(1.0, 0.5)


def test_bev_raster_convention_forward_is_row0_left_is_col0():
    w, res = 101, 0.5
    c0 = (w - 1) / 2
    pts = np.array([[10.0, 0.0], [0.0, 5.0], [0.0, 0.0], [0.0, 0.0], [-100.0, 0.0]])
    counts = bev_counts(pts, res, w)
    assert counts[int(c0 - 10 / res), int(c0)] == 1  # 10 m ahead: above the centre
    assert counts[int(c0), int(c0 - 5 / res)] == 1  # 5 m left: left of the centre
    assert counts[int(c0), int(c0)] == 2
    assert counts.sum() == 4  # the point 100 m behind is outside
    occ = bev_occupancy(pts, res, w, min_points=2)
    assert occ.sum() == 1 and occ[int(c0), int(c0)] == 1


def test_ring_sector_bins_range_and_clockwise_angle():
    # 10 m ahead: ring 5 (2 m rings), sector 0. 10 m to the right (clockwise 90 deg): sector 30.
    # 10 m to the left (REP-103 +90 deg = clockwise 270 deg): sector 90.
    pts = np.array([[10.0, 0.01 * -1e-3], [0.0, -10.0], [0.0, 10.0], [85.0, 0.0]])
    counts = ring_sector_counts(pts, 40, 120, 80.0)
    assert counts[5, 0] == 1 and counts[5, 30] == 1 and counts[5, 90] == 1
    assert counts.sum() == 3  # beyond 80 m is dropped


def test_ring_sector_occupancy_thresholds_and_zeroes_inner_rings():
    rng = np.random.default_rng(0)
    ang = np.radians(46.0)  # REP-103 +46 deg = clockwise 314 deg = sector 104
    near = np.c_[np.full(5, 3.0 * math.cos(ang)), np.full(5, 3.0 * math.sin(ang))]  # ring 1: zeroed
    three = np.c_[np.full(3, 31.0 * math.cos(ang)), np.full(3, 31.0 * math.sin(ang))] + rng.normal(0, 1e-3, (3, 2))
    two = np.array([[50.0, -0.1], [50.0, -0.1]])  # only 2 points -> 0
    occ = ring_sector_occupancy(np.concatenate([near, three, two]))
    assert occ.dtype == np.float32 and occ.shape == (40, 120)
    assert occ[15, 104] == 1.0
    assert occ.sum() == 1.0


@pytest.mark.parametrize("bearing_deg", [0.0, 17.0, 93.0, 181.0, 272.0, 359.0])
def test_lidar_sector_matches_radar_sector_at_same_bearing(bearing_deg):
    """A lidar point and a radar return at the same bearing (REP-103) land in the same sector."""
    a, b, res = 400, 2000, 0.0432
    enc = np.round(np.arange(a) * 5600 / a).astype(np.uint16)  # clockwise encoder angles
    cw = np.radians(-bearing_deg) % (2 * np.pi)  # REP-103 bearing -> clockwise angle
    row = int(np.argmin(np.abs((enc * 2 * np.pi / 5600 - cw + np.pi) % (2 * np.pi) - np.pi)))
    inten = np.zeros((a, b), np.float32)
    rng_m = 41.0  # mid-ring: radar rings are whole range bins, lidar rings exact metres
    inten[row, int(rng_m / res)] = 1.0
    scan = PolarScan(inten, np.arange(a, dtype=np.int64) * 625, enc, res)
    radar_rs = scan.to_ring_sector(40, 120, 80.0)
    r_ring, r_sector = np.unravel_index(np.argmax(radar_rs), radar_rs.shape)
    # Lidar point at the radar azimuth of that row (the scan's own REP-103 azimuth).
    az = float(scan.azimuths_rad[row])
    lidar_rs = ring_sector_counts(np.array([[rng_m * math.cos(az), rng_m * math.sin(az)]]), 40, 120, 80.0)
    l_ring, l_sector = np.unravel_index(np.argmax(lidar_rs), lidar_rs.shape)
    assert (l_ring, l_sector) == (r_ring, r_sector)


def test_scan_context_max_height_and_voxels():
    pts = np.array([[10.0, 0.0, 1.0], [10.1, 0.0, 3.0], [10.0, 0.05, -2.0], [0.0, -20.0, 0.5]])
    sc = scan_context_max_height(pts, 40, 120, 80.0)
    assert sc[5, 0] == pytest.approx(3.0)
    assert sc[10, 30] == pytest.approx(0.5)
    assert np.count_nonzero(sc) == 2
    vox = voxel_downsample(np.array([[0.1, 0.1, 0.1], [0.2, 0.3, 0.4], [0.6, 0.1, 0.1], [-0.1, 0, 0]]), 0.5)
    assert len(vox) == 3
    assert {tuple(v) for v in vox.tolist()} == {(0.25, 0.25, 0.25), (0.75, 0.25, 0.25), (-0.25, 0.25, 0.25)}
    cells = max_height_cells(np.array([[0.1, 0.1, 1.0], [0.2, 0.2, 4.0], [1.1, 0.1, 2.0]]), 0.5)
    assert sorted(cells[:, 2].tolist()) == [2.0, 4.0]


def test_voxels_far_apart_use_the_sorting_path_with_same_result():
    rng = np.random.default_rng(1)
    pts = np.concatenate([rng.uniform(0, 3, (200, 3)), rng.uniform(0, 3, (200, 3)) + [5000.0, -7000.0, 900.0]])
    vox = voxel_downsample(pts, 0.5)  # box too large for the dense grid
    ref = np.unique(np.floor(pts / 0.5).astype(np.int64), axis=0)
    got = np.unique(np.floor(vox / 0.5).astype(np.int64), axis=0)
    assert np.array_equal(ref, got)
