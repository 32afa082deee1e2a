"""Radar odometry (the motion prior of scans without wheel odometry) on real Oxford scans."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import OXFORD_DIR, oxford_scan_paths

from radar_lidar_loc.commands.eval_radar_odometry import read_oxford_gt
from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.evaluation.metrics import relative_motion
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.radar import PolarScan
from radar_lidar_loc.tracking.localizer import LocalizerConfig
from radar_lidar_loc.tracking.radar_odometry import RadarOdometry, RadarOdometryConfig
from radar_lidar_loc.tracking.scan_matching import make_embedder


@pytest.fixture(scope="module")
def real_scans() -> list[tuple[int, PolarScan]]:
    return [(int(p.stem), PolarScan.from_oxford_png(p)) for p in oxford_scan_paths()]


def _odometry(method: str = "shared_embedding", base_to_radar: Pose2 = Pose2(), **kw) -> RadarOdometry:
    cfg = LocalizerConfig(method=method)
    return RadarOdometry(make_embedder(cfg), cfg.matcher, base_to_radar, RadarOdometryConfig(**kw), True,
                         cfg.doppler_beta_s)


@pytest.mark.parametrize("method", ["shared_embedding", "handcrafted"])
def test_real_consecutive_scans_give_the_ground_truth_motion(real_scans, method):
    gt = read_oxford_gt(OXFORD_DIR / "gt" / "radar_odometry.csv")
    odo = _odometry(method)
    assert odo.step(real_scans[0][0] * 1000, real_scans[0][1]) is None  # nothing to pair with yet
    errors = []
    for (t0, _), (t1, scan) in zip(real_scans[:-1], real_scans[1:], strict=True):
        inc = odo.step(t1 * 1000, scan)
        assert inc is not None, f"pair {t0} -> {t1} refused: confidence {odo.last_match.confidence:.2f}"
        truth = np.array(gt[(t0, t1)])
        e = relative_motion(truth, inc.u.as_array())
        errors.append((math.hypot(e[0], e[1]), abs(math.degrees(e[2]))))
        # The car drives 1.6-2.5 m forward per scan: the increment says so, from standstill on.
        assert 1.4 < inc.u.x < 2.7 and abs(inc.u.y) < 0.5
        assert inc.velocity[0] == pytest.approx(inc.u.x / inc.dt_s)
        std = np.sqrt(np.diag(inc.covariance))
        assert np.all(np.linalg.eigvalsh(inc.covariance) > 0) and std[0] >= odo.cfg.noise_floor_m
    med_m, med_deg = np.median(np.array(errors), axis=0)
    # Radar-to-radar target of the tracking matcher (docs/tracking.md): 0.2 m / 0.5 deg per pair.
    assert med_m < 0.2 and med_deg < 0.5, errors
    assert odo.pairs == len(real_scans) - 1 and odo.refused == 0


def test_mounting_turns_the_radar_motion_into_base_link_motion(real_scans):
    """A radar mounted 1.5 m ahead of base_link turned by 90 deg: the base increment is E m E^-1."""
    e = Pose2(1.5, 0.2, math.pi / 2)
    plain, mounted = _odometry(), _odometry(base_to_radar=e)
    for t, scan in real_scans[:3]:
        a, b = plain.step(t * 1000, scan), mounted.step(t * 1000, scan)
    np.testing.assert_allclose((e @ a.u @ e.inverse()).as_array(), b.u.as_array(), atol=1e-6)


def test_gaps_and_time_going_back_give_no_increment(real_scans):
    odo = _odometry(max_gap_s=0.3)
    (t0, s0), (t1, s1), (t2, s2) = real_scans[:3]
    odo.step(t0 * 1000, s0)
    assert odo.step(t2 * 1000, s2) is None and odo.last_match is None  # 0.5 s apart: over max_gap_s
    assert odo.step(t1 * 1000, s1) is None  # backwards in time
    assert odo.step(t2 * 1000, s2) is not None  # consecutive again
    odo.reset()
    assert odo.step(t1 * 1000, s1) is None


@pytest.mark.parametrize("kw", [{"max_gap_s": 0.0}, {"noise_floor_m": -1.0}, {"min_confidence": float("nan")}])
def test_bad_configuration_is_refused(kw):
    with pytest.raises(BadInputError, match="radar_odometry"):
        RadarOdometryConfig(**kw)


class _CountingEmbedder:
    """The shipped tracking net, counting the images it embeds by width."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.calls: list[int] = []
        for name in ("name", "temperature", "doppler_corrected"):
            setattr(self, name, getattr(inner, name))

    def embed(self, image, kind):
        self.calls.append(image.shape[0])
        return self.inner.embed(image, kind)


def test_each_pass_embeds_the_pair_once_and_keeps_the_later_scan(real_scans):
    cfg = LocalizerConfig()
    emb = _CountingEmbedder(make_embedder(cfg))
    odo = RadarOdometry(emb, cfg.matcher, Pose2(), RadarOdometryConfig(), True, cfg.doppler_beta_s)
    passes = 0
    for t, scan in real_scans[:5]:
        inc = odo.step(t * 1000, scan)
        passes += inc.passes if inc is not None else 0
        if inc is not None:
            stamp, radar, _ = odo.last_scan
            assert stamp == t * 1000 and tuple(radar.embedding.shape[-2:]) == (cfg.matcher.radar_px,) * 2
    # Per pass the earlier scan as the window and the later one as the radar side, nothing more.
    assert emb.calls == [cfg.matcher.anchor_px, cfg.matcher.radar_px] * passes


def test_the_localizer_reuses_the_radar_odometry_embedding_for_its_map_match(real_scans):
    """Without wheel odometry the map match takes the radar odometry's embedding of the scan: no
    forward pass beyond the pair's on a scan that radar odometry predicted."""
    from radar_lidar_loc.datasets.session import RadarFrame
    from radar_lidar_loc.tracking.localizer import PRIOR_RADAR, Localizer

    class Window:  # the previous scan's BEV as a 'map' that every pose is inside
        def window(self, x, y, yaw, size_px, resolution_m):
            return np.full((size_px, size_px), 0.0, np.float32)

    cfg = LocalizerConfig()
    emb = _CountingEmbedder(make_embedder(cfg))
    loc = Localizer(Window(), cfg, None, embedder=emb)
    loc.set_initial_pose(Pose2())
    for t, scan in real_scans[:4]:
        before = len(emb.calls)
        res = loc.process(RadarFrame(t * 1000, scan, None, None))
        if res.motion_prior == PRIOR_RADAR:  # only the pair's own passes ran the network
            assert emb.calls[before:] == [cfg.matcher.anchor_px, cfg.matcher.radar_px] * loc.radar_odometry.last_passes
    assert res.motion_prior == PRIOR_RADAR
