"""The matcher recovers known offsets on synthetic scan/map pairs; its maths is differentiable."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tracking_fixtures import make_world, radar_scan, window

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.tracking.matcher import (
    Matcher,
    MatcherConfig,
    RawEmbedder,
    candidate_distances,
    posterior,
)


@pytest.fixture(scope="module")
def world() -> np.ndarray:
    return make_world(3)


def test_recovers_known_offset_from_bev_windows(world):
    """Anchor != prediction (phi, g) and an offset within the search: the mean lands on it."""
    rng = np.random.default_rng(7)
    m = Matcher(RawEmbedder())
    for _ in range(4):
        anchor = Pose2(300 + rng.uniform(-5, 5), 300 + rng.uniform(-5, 5), rng.uniform(-3, 3))
        m.set_map(window(world, anchor, 384), anchor)
        predicted = anchor @ Pose2(rng.uniform(-10, 10), rng.uniform(-10, 10), math.radians(rng.uniform(-15, 15)))
        delta = Pose2(rng.uniform(-4.5, 4.5), rng.uniform(-4.5, 4.5), math.radians(rng.uniform(-4.5, 4.5)))
        bev = window(world, predicted @ delta, 256) * rng.uniform(0.5, 1.0, (256, 256)).astype(np.float32)
        r = m.match(bev, predicted)
        assert abs(r.offset[0] - delta.x) < 0.25 and abs(r.offset[1] - delta.y) < 0.25
        assert abs(math.degrees(r.offset[2] - delta.yaw)) < 0.6
        assert r.pose.distance(predicted @ delta) < 0.3
        assert np.all(np.linalg.eigvalsh(r.covariance) > 0)
        assert not r.at_edge


def test_recovers_offset_from_polar_scan(world):
    """Through the real PolarScan -> Cartesian conversion (speckle, noise floor)."""
    rng = np.random.default_rng(11)
    m = Matcher(RawEmbedder())
    predicted = Pose2(310.0, 290.0, 0.7)
    m.set_map(window(world, predicted, 384), predicted)
    truth = predicted @ Pose2(2.3, -3.1, math.radians(-2.5))
    scan = radar_scan(world, truth, 1_000_000, rng)
    r = m.match(scan.to_cartesian(0.5, 256), predicted)
    assert r.pose.distance(truth) < 0.35
    assert abs(math.degrees(r.pose.yaw - truth.yaw)) < 0.7


def test_flat_scan_has_low_confidence(world):
    m = Matcher(RawEmbedder())
    p = Pose2(300.0, 300.0, 0.0)
    m.set_map(window(world, p, 384), p)
    good = m.match(window(world, p, 256), p)
    noise = m.match(np.random.default_rng(0).uniform(0, 1, (256, 256)).astype(np.float32), p)
    assert good.confidence > noise.confidence + 0.2


def test_distances_match_direct_sum():
    """The FFT expansion equals the brute-force sum of squared differences for a few candidates."""
    cfg = MatcherConfig(radar_px=64, fft_px=64, disc_radius_px=24, search_px=4, rotation_steps=1,
                        rotation_step_deg=3.0, anchor_px=96, reanchor_distance_m=5.0)
    gen = torch.Generator().manual_seed(0)
    e_r = torch.rand(1, 2, 64, 64, generator=gen)
    e_m = torch.rand(1, 2, 64, 64, generator=gen)
    phi = torch.tensor([0.0])
    g = torch.tensor([[0.0, 0.0]])
    d = candidate_distances(e_r, e_m, phi, g, cfg)
    # theta index 1 is zero rotation: the warp is the identity; shift (row i-K, col k-K).
    c0 = 31.5
    rr, cc = np.meshgrid(np.arange(64), np.arange(64), indexing="ij")
    mask = ((rr - c0) ** 2 + (cc - c0) ** 2) <= 24 ** 2
    a, b = e_r[0].numpy(), e_m[0].numpy()
    for dr, dc in [(0, 0), (2, -3), (-4, 4)]:
        shifted = np.roll(b, (-dr, -dc), axis=(1, 2))
        direct = ((a - shifted) ** 2).sum(0)[mask].sum() / mask.sum()
        assert d[0, 1, dr + 4, dc + 4].item() == pytest.approx(direct, rel=1e-4)


def test_posterior_is_differentiable():
    cfg = MatcherConfig(radar_px=64, fft_px=64, disc_radius_px=24, search_px=4, rotation_steps=1,
                        anchor_px=96, reanchor_distance_m=5.0)
    e_r = torch.rand(2, 1, 64, 64, requires_grad=True)
    e_m = torch.rand(2, 1, 64, 64, requires_grad=True)
    phi = torch.zeros(2)
    post = posterior(candidate_distances(e_r, e_m, phi, torch.zeros(2, 2), cfg), 0.05, phi, cfg)
    (post.mean.square().sum() - post.marg_theta[:, 1].log().sum()).backward()
    assert e_r.grad is not None and torch.isfinite(e_r.grad).all() and e_r.grad.abs().sum() > 0
    assert e_m.grad is not None and e_m.grad.abs().sum() > 0
    assert torch.allclose(post.prob.sum(dim=(1, 2, 3)), torch.ones(2))


def test_bad_inputs_are_rejected(world):
    m = Matcher(RawEmbedder())
    with pytest.raises(BadInputError, match="no map window"):
        m.match(np.zeros((256, 256), np.float32), Pose2())
    with pytest.raises(BadInputError, match="384 x 384"):
        m.set_map(np.zeros((100, 100), np.float32), Pose2())
    p = Pose2(300.0, 300.0, 0.0)
    m.set_map(window(world, p, 384), p)
    with pytest.raises(BadInputError, match="256 x 256"):
        m.match(np.zeros((200, 200), np.float32), p)
    with pytest.raises(BadInputError, match="outside the window"):
        m.match(np.zeros((256, 256), np.float32), p @ Pose2(60.0, 0.0, 0.0))
    with pytest.raises(BadInputError, match="fft_px"):
        MatcherConfig(disc_radius_px=126)


def test_fast_warp_equals_torch_warp():
    from radar_lidar_loc.tracking.matcher import warp_radar, warp_radar_fast

    cfg = MatcherConfig()
    e = torch.rand(1, 4, 256, 256, generator=torch.Generator().manual_seed(1))
    angles = torch.tensor([[0.3, -0.05]])
    g = torch.tensor([[0.2, -0.1]])
    ref = warp_radar(e, angles, g, cfg)
    fast = warp_radar_fast(e[0].numpy(), angles[0].numpy(), g[0].numpy(), cfg)
    inner = (slice(None), slice(None), slice(None), slice(20, 236), slice(20, 236))
    assert torch.allclose(ref[inner], fast[inner], atol=0.03)
    assert (ref[inner] - fast[inner]).abs().mean() < 0.005


def test_fast_motion_compensated_bev_matches_full_compensation():
    from conftest import oxford_scan_paths

    from radar_lidar_loc.radar import PolarScan
    from radar_lidar_loc.tracking.bev import radar_bev

    scan = PolarScan.from_oxford_png(oxford_scan_paths()[1])
    ref = scan.motion_compensated(8.0, 0.0, 0.05).to_cartesian(0.5, 256)
    fast = radar_bev(scan, 0.5, 256, (8.0, 0.0, 0.05))
    raw = radar_bev(scan, 0.5, 256, None)
    assert np.array_equal(raw, scan.to_cartesian(0.5, 256))
    assert np.abs(fast - ref).mean() < 0.3 * np.abs(raw - ref).mean()
