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
