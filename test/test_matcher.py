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
    LearnedEmbedder,
    MapSide,
    Matcher,
    MatcherConfig,
    RawEmbedder,
    map_distances,
    radar_side,
)
from radar_lidar_loc.training.candidate_scoring import candidate_distances, posterior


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


@pytest.mark.parametrize("inference_first", [False, True])
def test_posterior_is_differentiable(inference_first):
    # search_px 5 is this test's own: the search's cached matrices are first made here, in
    # inference mode when inference_first (as training's validation epoch makes them).
    cfg = MatcherConfig(radar_px=64, fft_px=64, disc_radius_px=24, search_px=5 if inference_first else 4,
                        rotation_steps=1, anchor_px=96, reanchor_distance_m=5.0)
    if inference_first:
        with torch.inference_mode():
            candidate_distances(torch.rand(1, 1, 64, 64), torch.rand(1, 1, 64, 64), torch.zeros(1),
                                torch.zeros(1, 2), cfg)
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
    with pytest.raises(BadInputError, match="at least 258 pixels"):
        m.set_map(np.zeros((100, 100), np.float32), Pose2())
    p = Pose2(300.0, 300.0, 0.0)
    m.set_map(window(world, p, 384), p)
    with pytest.raises(BadInputError, match="256 x 256"):
        m.match(np.zeros((200, 200), np.float32), p)
    with pytest.raises(BadInputError, match="outside the window"):
        m.match(np.zeros((256, 256), np.float32), p @ Pose2(60.0, 0.0, 0.0))
    with pytest.raises(BadInputError, match="fft_px"):
        MatcherConfig(disc_radius_px=126)


def test_inference_warp_equals_training_warp():
    from radar_lidar_loc.tracking.matcher import _warped, channels_last
    from radar_lidar_loc.training.candidate_scoring import warp_radar

    cfg = MatcherConfig()
    e = torch.rand(1, 4, 256, 256, generator=torch.Generator().manual_seed(1))
    angles = torch.tensor([[0.3, -0.05]])
    g = torch.tensor([[0.2, -0.1]])
    ref = warp_radar(e, angles, g, cfg)[0].numpy()  # (R, C, N, N)
    fast = np.stack([w.transpose(2, 0, 1) for w in _warped(channels_last(e[0].numpy()), angles[0].numpy(),
                                                             g[0].numpy(), cfg)])
    inner = (slice(None), slice(None), slice(20, 236), slice(20, 236))
    assert np.allclose(ref[inner], fast[inner], atol=0.03)
    assert np.abs(ref[inner] - fast[inner]).mean() < 0.005


def test_inference_distances_equal_the_trained_ones():
    """The numpy/OpenCV search the nodes run scores the candidates as training's torch one does:
    the same distances (up to the warps' difference at the disc's rim) and the same best candidate,
    on a real radar scan and the shipped network."""
    from radar_lidar_loc.nn.tracking_net import load_tracking_net
    from radar_lidar_loc.radar import PolarScan
    from radar_lidar_loc.sample_data import OXFORD_SAMPLE

    cfg = MatcherConfig()
    net, _ = load_tracking_net()
    pngs = sorted((OXFORD_SAMPLE / "radar").glob("*.png"))
    radar = PolarScan.from_oxford_png(pngs[0]).to_cartesian(0.5, 256)
    other = PolarScan.from_oxford_png(pngs[1]).to_cartesian(0.5, 256)  # a second real scan as the "map"
    with torch.inference_mode():
        e_r = net(torch.from_numpy(radar)[None, None])
        e_m = net(torch.from_numpy(other)[None, None])
    phi, g = 0.02, np.array([0.15, -0.2])
    for c in (4, 3, 1):  # the network's 4 channels; odd counts (the handcrafted matcher has 1)
        trained = candidate_distances(e_r[:, :c], e_m[:, :c], torch.tensor([phi]),
                                      torch.from_numpy(g[None].astype(np.float32)), cfg)[0].numpy()
        inferred = map_distances(radar_side(e_r[0, :c].numpy(), phi, g, cfg), MapSide.of(e_m[0, :c].numpy()), cfg)
        assert inferred.shape == trained.shape
        assert np.abs(inferred - trained).max() < 0.02 * float(np.ptp(trained)), c
        assert np.unravel_index(np.argmin(inferred), inferred.shape) == np.unravel_index(np.argmin(trained), trained.shape)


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


def test_doppler_correction_puts_a_ring_back_around_the_sensor():
    from radar_lidar_loc.radar import PolarScan
    from radar_lidar_loc.tracking.bev import radar_bev

    # A static ring of radius 30 m seen at 10 m/s forward by an FMCW radar with beta = 0.049 s:
    # each azimuth measures it at 30 m + beta * radial speed (closer ahead, farther behind). All
    # azimuths share one time, so only the Doppler shift (not the sweep's skew) is at play.
    beta, v, radius, res = 0.049, 10.0, 30.0, 0.0432
    a, b = 400, 1000
    enc = np.arange(a) * 5600 // a
    az_rep = -enc * 2 * np.pi / 5600
    measured = radius + beta * (-v * np.cos(az_rep))
    img = np.zeros((a, b), np.float32)
    img[np.arange(a), np.floor(measured / res).astype(int)] = 1.0
    scan = PolarScan(img, np.full(a, 1_000_000), enc, res, 5600)

    def ring_radius_ahead_and_behind(bev: np.ndarray, px: float) -> tuple[float, float]:
        rows, cols = np.nonzero(bev > 0.2)
        x, y = ((bev.shape[0] - 1) / 2 - rows) * px, ((bev.shape[1] - 1) / 2 - cols) * px  # row 0 = forward
        r, ahead = np.hypot(x, y), np.abs(np.arctan2(y, x)) < np.radians(30)
        behind = np.abs(np.arctan2(y, x)) > np.radians(150)
        return float(r[ahead].mean()), float(r[behind].mean())

    raw = radar_bev(scan, 0.1, 701, (v, 0.0, 0.0))
    fixed = radar_bev(scan, 0.1, 701, (v, 0.0, 0.0), doppler_beta_s=beta)
    ahead, behind = ring_radius_ahead_and_behind(raw, 0.1)
    assert ahead < radius - 0.35 and behind > radius + 0.35  # beta * v = 0.49 m at the axis
    ahead, behind = ring_radius_ahead_and_behind(fixed, 0.1)
    assert abs(ahead - radius) < 0.05 and abs(behind - radius) < 0.05
    assert np.array_equal(radar_bev(scan, 0.1, 701, (v, 0.0, 0.0), doppler_beta_s=0.0), raw)


def test_doppler_correction_follows_what_the_weights_were_trained_on(tmp_path):
    from radar_lidar_loc.errors import BadWeightsError
    from radar_lidar_loc.nn.specs import training_doppler_beta
    from radar_lidar_loc.tracking.localizer import Localizer, LocalizerConfig
    from radar_lidar_loc.tracking.scan_matching import make_embedder

    assert training_doppler_beta({"record": "config:\n  doppler_beta_s: 0.049\n"}) == 0.049
    assert training_doppler_beta({"record": "config:\n  epochs: 4\n"}) == 0.0  # older records
    with pytest.raises(BadWeightsError, match="record"):
        training_doppler_beta({"record": "config: [unclosed"})
    # The shipped net (2026-12-15) was trained with the shift undone, as the handcrafted matcher
    # always gets it; a net trained without it gets uncorrected scans.
    assert make_embedder(LocalizerConfig()).doppler_corrected is True
    assert Localizer(None, LocalizerConfig()).scan_matcher.doppler_beta_s == 0.049
    from radar_lidar_loc.nn.tracking_net import TrackingNet, save_tracking_net

    older = tmp_path / "uncorrected.pt"
    save_tracking_net(TrackingNet(), older, {"record": "config:\n  epochs: 4\n"})
    assert Localizer(None, LocalizerConfig(weights=str(older))).scan_matcher.doppler_beta_s == 0.0
    hand = Localizer(None, LocalizerConfig(method="handcrafted"))
    assert hand.scan_matcher.doppler_beta_s == 0.049
    assert Localizer(None, LocalizerConfig(method="handcrafted", motion_compensation=False)).scan_matcher.doppler_beta_s == 0.0


def test_refined_peak_finds_a_minimum_between_grid_points():
    from radar_lidar_loc.tracking.matcher import MatcherConfig, candidate_offsets, refined_peak
    from radar_lidar_loc.training import candidate_scoring

    cfg = MatcherConfig()
    offsets = candidate_offsets(0.3, cfg)  # (R, S, S, 3)
    trained = candidate_scoring.candidate_offsets(torch.tensor([0.3]), cfg)[0].double().numpy()
    assert np.allclose(offsets, trained, atol=1e-6)  # training's candidates are the same
    # A quadratic bowl whose minimum lies between candidates: (0.8 m, -1.3 m, 0.9 deg).
    true = np.array([0.8, -1.3, math.radians(0.9)])
    d = (((offsets[..., :2] - true[:2]) ** 2).sum(-1) / 0.5 ** 2
         + ((offsets[..., 2] - true[2]) / math.radians(1.5)) ** 2)
    peak = refined_peak(d, offsets, cfg)
    assert np.hypot(*(peak[:2] - true[:2])) < 0.05  # the grid is 0.5 m
    assert abs(math.degrees(peak[2] - true[2])) < 0.05  # and 1.5 deg
    # At the edge of the grid there is no parabola: the best candidate itself.
    edge = refined_peak(-offsets[..., 0], offsets, cfg)
    assert np.allclose(edge[:2], offsets[..., :2].reshape(-1, 2)[np.argmax(offsets[..., 0])])


def test_best_candidate_on_the_border_is_at_edge(world):
    """The scan fits best beyond the search range: the peak sits on the border and the match is
    flagged, even when a flat posterior (high temperature) keeps its mean well inside."""
    m = Matcher(RawEmbedder(spread_fraction=5.0))
    predicted = Pose2(305.0, 295.0, 0.3)
    m.set_map(window(world, predicted, 384), predicted)
    truth = predicted @ Pose2(8.0, 1.0, 0.0)  # 8 m: beyond the +-6 m search
    r = m.match(window(world, truth, 256), predicted)
    assert abs(r.offset[0]) > 0.9 * m.cfg.search_m  # the reported (peak) offset is on the border
    assert r.at_edge
    inside = Matcher(RawEmbedder(spread_fraction=5.0))
    inside.set_map(window(world, predicted, 384), predicted)
    ok = inside.match(window(world, predicted @ Pose2(2.0, 1.0, 0.0), 256), predicted)
    assert not ok.at_edge and abs(ok.offset[0] - 2.0) < 0.3


def test_an_embedded_scan_matches_as_its_bev_and_shares_the_radar_side(world):
    m = Matcher(RawEmbedder())
    p = Pose2(300.0, 300.0, 0.2)
    m.set_map(window(world, p, 384), p)
    bev = window(world, p @ Pose2(1.0, -0.5, 0.01), 256)
    predicted = p @ Pose2(0.3, 0.2, 0.0)
    direct = m.match(bev, predicted)
    scan = m.embed_scan(bev)
    again = m.match(scan, predicted)
    assert np.array_equal(direct.offset, again.offset) and np.array_equal(direct.covariance, again.covariance)
    side = scan.side(0.1, (0.05, -0.1))
    assert scan.side(0.1, (0.05, -0.1)) is side  # the same placement: computed once


def test_snapped_matches_share_the_radar_side_by_rotation(world):
    """`snap`: the search is centred on the grid pose nearest the prediction (the same match as
    predicting that pose), and its radar side comes from one spectrum per rotation angle, equal to
    the placement computed directly; neighbouring placements reuse the angles they share."""
    m = Matcher(RawEmbedder())
    step = math.radians(m.cfg.rotation_step_deg)
    p = Pose2(300.0, 300.0, 0.2)
    m.set_map(window(world, p, 384), p)
    truth = p @ Pose2(2.0, -1.0, math.radians(4.0))
    scan = m.embed_scan(window(world, truth, 256))
    predicted = p @ Pose2(1.13, -0.62, math.radians(3.4))
    snapped = m.match(scan, predicted, snap=True)
    grid = p @ Pose2(1.0, -0.5, 2 * step)  # 0.5 m pixels, 1.5 deg steps: the nearest grid pose
    plain = m.match(m.embed_scan(window(world, truth, 256)), grid)
    assert np.allclose(snapped.offset, plain.offset, atol=1e-6) and snapped.pose.distance(plain.pose) < 1e-6
    assert snapped.pose.distance(truth) < 0.3
    for k in (2, -13, 25):  # 25: beyond the angles set aside at first (the grid grows)
        side = scan.grid_side(k)
        direct = radar_side(scan.embedding, k * step, np.zeros(2), m.cfg)
        assert np.allclose(side.energy, direct.energy, rtol=1e-5)
        assert np.abs(side.spectrum - direct.spectrum).max() <= 1e-4 * np.abs(direct.spectrum).max()
        assert np.array_equal(side.mask_spectrum, direct.mask_spectrum) and side.area == direct.area
    done = int(scan._rotations.done.sum())
    scan.grid_side(3)  # shares 8 of its 9 angles with k = 2
    assert int(scan._rotations.done.sum()) == done + 1
    other = m.embed_scan(window(world, p, 256))  # the next scan takes the matcher's grid over, empty
    other.grid_side(0)
    assert int(other._rotations.done.sum()) == 2 * m.cfg.rotation_steps + 1
    again = scan.grid_side(2)  # and the first one computes its angles again
    assert np.abs(again.spectrum - radar_side(scan.embedding, 2 * step, np.zeros(2), m.cfg).spectrum).max() \
        <= 1e-4 * np.abs(again.spectrum).max()


def test_a_smaller_window_reaches_as_far_as_its_margin(world):
    m = Matcher(RawEmbedder())
    p = Pose2(300.0, 300.0, 0.0)
    m.set_map(window(world, p, 288), p)  # 16 px of margin around the 256 px canvas: 7.5 m of reach
    assert m.reach_m() == pytest.approx(7.5)
    assert not m.needs_map(p @ Pose2(7.0, -7.0, 0.0)) and m.needs_map(p @ Pose2(8.0, 0.0, 0.0))
    truth = p @ Pose2(6.5, 1.0, 0.0)
    r = m.match(window(world, truth, 256), p @ Pose2(7.0, 0.5, 0.0))
    assert r.pose.distance(truth) < 0.5
    m.set_map(window(world, p, 384), p)
    assert m.reach_m() == pytest.approx(MatcherConfig().reanchor_distance_m)


def test_the_onnx_twin_embeds_as_the_trained_network_without_torch():
    import subprocess
    import sys

    from radar_lidar_loc.nn.onnx_net import OnnxNet
    from radar_lidar_loc.nn.specs import DEFAULT_TRACKING_WEIGHTS
    from radar_lidar_loc.nn.tracking_net import load_tracking_net
    from radar_lidar_loc.radar import PolarScan
    from radar_lidar_loc.sample_data import OXFORD_SAMPLE

    net, _ = load_tracking_net()
    bev = PolarScan.from_oxford_png(sorted((OXFORD_SAMPLE / "radar").glob("*.png"))[0]).to_cartesian(0.5, 256)
    twin = LearnedEmbedder(OnnxNet(DEFAULT_TRACKING_WEIGHTS, "tracking"))
    with torch.inference_mode():
        trained = net(torch.from_numpy(bev)[None, None])[0].numpy()  # batch norm not folded
    for kind in ("radar", "map"):
        out = twin.embed(bev, kind)
        assert out.shape == trained.shape and float(np.abs(out - trained).max()) < 1e-4 * float(np.abs(trained).max())
    assert twin.temperature == pytest.approx(float(net.temperature.detach()))
    # A process that builds the tracking embedder and matches with it imports no torch (244 MB
    # resident before its first tensor; docs/performance.md).
    code = ("import sys, numpy as np; from radar_lidar_loc.tracking.localizer import LocalizerConfig; "
            "from radar_lidar_loc.tracking.scan_matching import make_embedder; "
            "from radar_lidar_loc.tracking.matcher import Matcher; from radar_lidar_loc.geometry import Pose2; "
            "m = Matcher(make_embedder(LocalizerConfig())); m.set_map(np.random.rand(384, 384).astype(np.float32), Pose2()); "
            "m.match(np.random.rand(256, 256).astype(np.float32), Pose2(1.0, 0.5, 0.1)); "
            "print(sorted(k for k in sys.modules if k == 'torch' or k.startswith('torch.')))")
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "[]"


def test_onnx_metadata_round_trip_and_bad_files():
    from radar_lidar_loc.errors import BadWeightsError
    from radar_lidar_loc.nn.onnx_metadata import read_metadata, with_metadata
    from radar_lidar_loc.nn.specs import DEFAULT_TRACKING_WEIGHTS

    shipped = DEFAULT_TRACKING_WEIGHTS.with_suffix(".onnx").read_bytes()
    meta = read_metadata(shipped)
    assert set(meta) == {"radar_lidar_loc"}
    more = with_metadata(shipped, "note", "é" * 300)  # a multi-byte length
    assert read_metadata(more) == {**meta, "note": "é" * 300}
    for garbage in (b"\x00" * 64, shipped[: len(shipped) // 2], b"\x0f\x01"):
        with pytest.raises(BadWeightsError, match="ONNX file"):
            read_metadata(garbage)
