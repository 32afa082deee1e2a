"""FFT descriptor rotation invariance and yaw on real Oxford scans; the exact descriptor index."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from conftest import oxford_scan_paths

from radar_lidar_loc.nn.fft_descriptor import fft_descriptor
from radar_lidar_loc.nn.place_recognition_net import PlaceRecognitionNet
from radar_lidar_loc.place_recognition.descriptors import estimate_yaw
from radar_lidar_loc.place_recognition.index import DescriptorIndex
from radar_lidar_loc.radar import PolarScan


@pytest.fixture(scope="module")
def scans() -> list[PolarScan]:
    return [PolarScan.from_oxford_png(p) for p in oxford_scan_paths()[:4]]


def _rotated(scan: PolarScan, rows: int) -> PolarScan:
    """The same scene seen by a vehicle turned counter-clockwise by rows * 360/A degrees."""
    return PolarScan(np.roll(scan.intensities, rows, axis=0), scan.timestamps_us, scan.encoder_values,
                     scan.range_resolution_m, scan.encoder_size)


def test_fft_descriptor_is_invariant_to_any_sector_shift(scans):
    img = scans[0].to_ring_sector()
    d0 = fft_descriptor(img)
    assert d0.shape == (1024,)
    assert np.linalg.norm(d0) == pytest.approx(1.0)
    for k in (1, 7, 60, 119):
        np.testing.assert_allclose(fft_descriptor(np.roll(img, k, axis=1)), d0, atol=1e-6)
    other = fft_descriptor(scans[3].to_ring_sector())
    assert np.linalg.norm(other - d0) > 1e-3


def test_network_descriptor_and_yaw_of_rotated_real_scan(scans):
    torch.manual_seed(0)
    net = PlaceRecognitionNet().eval()
    scan = scans[0]
    # 40 azimuth rows = 36 deg = 12 sectors: a multiple of the U-Net's pooling grid (4 sectors),
    # so embedding and descriptor are exactly equivariant / invariant.
    with torch.no_grad():
        e0, d0 = net(torch.from_numpy(scan.to_ring_sector())[None])
        e1, d1 = net(torch.from_numpy(_rotated(scan, 40).to_ring_sector())[None])
    np.testing.assert_allclose(d1.numpy(), d0.numpy(), atol=1e-5)
    yaw, peak = estimate_yaw(e1[0].numpy(), e0[0].numpy())
    assert yaw == pytest.approx(math.radians(36.0), abs=math.radians(0.5))
    assert peak > 0.99
    # An angle off the grid (-50.4 deg = -56 rows): still the right yaw within one sector.
    with torch.no_grad():
        e2, d2 = net(torch.from_numpy(_rotated(scan, -56).to_ring_sector())[None])
    yaw2, _ = estimate_yaw(e2[0].numpy(), e0[0].numpy())
    assert yaw2 == pytest.approx(math.radians(-50.4), abs=math.radians(3.0))


def test_yaw_sign_follows_the_ring_sector_convention():
    rng = np.random.default_rng(2)
    img = rng.uniform(size=(40, 120)).astype(np.float32)
    # Query turned +45 deg counter-clockwise: features move 15 sectors clockwise (larger index).
    yaw, _ = estimate_yaw(np.roll(img, 15, axis=1), img)
    assert yaw == pytest.approx(math.radians(45.0), abs=1e-6)


def test_index_exact_top_k_matches_brute_force():
    rng = np.random.default_rng(4)
    db = rng.normal(size=(500, 64)).astype(np.float32)
    db /= np.linalg.norm(db, axis=1, keepdims=True)
    q = rng.normal(size=(7, 64)).astype(np.float32)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    index = DescriptorIndex(db)
    brute = np.linalg.norm(q[:, None] - db[None], axis=-1)
    for i in range(len(q)):
        idx, dist = index.search(q[i], k=5)
        np.testing.assert_array_equal(idx, np.argsort(brute[i])[:5])
        np.testing.assert_allclose(dist, np.sort(brute[i])[:5], atol=1e-5)
    bidx, bdist = index.search_batch(q, k=5)
    np.testing.assert_array_equal(bidx, np.argsort(brute, axis=1)[:, :5])
    idx, _ = index.search(q[0], k=10_000)
    assert len(idx) == 500


def test_index_rejects_bad_input():
    with pytest.raises(ValueError, match="non-empty"):
        DescriptorIndex(np.zeros((0, 4)))
    with pytest.raises(ValueError, match="non-finite"):
        DescriptorIndex(np.full((2, 4), np.nan))
    with pytest.raises(ValueError, match="values"):
        DescriptorIndex(np.ones((2, 4))).search(np.ones(3))
