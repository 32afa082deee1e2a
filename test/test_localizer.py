"""The Localizer on synthetic drives: tracking with odometry, kidnap -> relocalization -> recovery,
bad initial poses rejected, time jumps reset."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tracking_fixtures import KeyframeGlobalLocalizer, WorldMap, make_world, radar_scan

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.tracking.localizer import Localizer, LocalizerConfig
from radar_lidar_loc.tracking.matcher import RawEmbedder

E = Pose2(0.5, 0.0, 0.0)  # base_link -> radar


@pytest.fixture(scope="module")
def world() -> np.ndarray:
    return make_world(5)


def drive(n: int, start: Pose2, step: float = 2.0, yaw_rate: float = 0.004) -> list[Pose2]:
    poses = [start]
    for _ in range(n - 1):
        poses.append(poses[-1] @ Pose2(step, 0.0, yaw_rate))
    return poses


def noisy_odometry(truth: list[Pose2], rng: np.random.Generator) -> list[Pose2]:
    """Odometry (own origin) with 3 % scale error and yaw drift: what wheel odometry does."""
    odom = [Pose2(0.0, 0.0, 0.0)]
    for a, b in zip(truth[:-1], truth[1:], strict=True):
        u = a.inverse() @ b
        odom.append(odom[-1] @ Pose2(u.x * 1.03 + rng.normal(0, 0.02), u.y + rng.normal(0, 0.02),
                                     u.yaw + 0.004 + rng.normal(0, 0.001)))
    return odom


def make_localizer(world, gl=None, **kw) -> Localizer:
    cfg = LocalizerConfig(method="handcrafted", motion_compensation=False, **kw)
    return Localizer(WorldMap(world), cfg, gl, base_to_radar=E, embedder=RawEmbedder())


def test_tracks_synthetic_drive_better_than_odometry(world):
    rng = np.random.default_rng(0)
    truth = drive(30, Pose2(200.0, 300.0, 0.0))
    odom = noisy_odometry(truth, rng)
    loc = make_localizer(world)
    assert loc.process(0, radar_scan(world, truth[0] @ E, 0, rng), odom[0]) is None  # no initial pose yet
    loc.set_initial_pose(truth[0] @ Pose2(1.0, -0.8, math.radians(1.5)), np.diag([1.0, 1.0, math.radians(2) ** 2]))
    errs, dr = [], []
    for i, (t, o) in enumerate(zip(truth, odom, strict=True)):
        res = loc.process(i * 250_000_000, radar_scan(world, t @ E, i * 250_000, rng), o)
        errs.append(res.pose.distance(t))
        dr.append(odom[0].inverse() @ o)
    assert res.status == "tracking" and res.update is not None
    assert max(errs[5:]) < 0.4
    assert abs(math.degrees(res.pose.yaw - truth[-1].yaw)) < 0.5
    assert np.all(np.linalg.eigvalsh(res.covariance) > 0)
    # dead reckoning from the true start drifts by metres over the same drive
    assert (truth[0] @ dr[-1]).distance(truth[-1]) > 5 * max(errs[5:])


@pytest.mark.slow
def test_kidnap_triggers_relocalization_and_recovery(world):
    rng = np.random.default_rng(1)
    truth = drive(40, Pose2(150.0, 290.0, 0.0))
    odom = noisy_odometry(truth, rng)
    # From scan 15 on the vehicle is carried 60 m further along (the radar sees another place);
    # odometry knows nothing of it.
    kidnapped = truth[:15] + [p @ Pose2(60.0, 0.0, 0.0) for p in truth[15:]]
    keyframes = drive(24, Pose2(150.0, 290.0, 0.0), step=6.0)
    gl = KeyframeGlobalLocalizer(world, keyframes)
    loc = make_localizer(world, gl, lost_after_failures=3, relocalize_every=1)
    results = [loc.process(i * 250_000_000, radar_scan(world, kidnapped[i] @ E, i * 250_000, rng), odom[i])
               for i in range(len(truth))]
    assert results[0] is not None and results[0].relocalized is False or results[0].relocalizations == 0
    errs = [r.pose.distance(k) for r, k in zip(results, kidnapped, strict=True)]
    assert errs[5] < 0.5 and errs[14] < 0.5  # tracking before the kidnap
    assert errs[15] > 50.0  # the kidnap: the estimate is still at the old place
    relocs = [i for i, r in enumerate(results) if r.relocalized and i > 0]
    assert relocs and 15 < relocs[0] <= 15 + 3 + 2  # after `lost_after_failures` failed matches
    assert loc.relocalizations >= 1 and gl.calls >= 2
    assert results[-1].status == "tracking"
    assert max(errs[relocs[0] + 2:]) < 1.0


def test_bad_initial_pose_rejected(world):
    loc = make_localizer(world)
    with pytest.raises(BadInputError, match="NaN"):
        loc.set_initial_pose(Pose2(float("nan"), 0.0, 0.0))
    with pytest.raises(BadInputError, match="positive definite"):
        loc.set_initial_pose(Pose2(1.0, 2.0, 0.0), np.zeros((3, 3)))
    assert not loc.initialized
    with pytest.raises(BadInputError, match="method"):
        LocalizerConfig(method="magic")


def test_backward_time_jump_resets(world):
    rng = np.random.default_rng(2)
    loc = make_localizer(world)
    p = Pose2(200.0, 300.0, 0.0)
    loc.set_initial_pose(p)
    assert loc.process(10_000_000_000, radar_scan(world, p @ E, 10_000_000, rng), None) is not None
    assert loc.process(1_000_000_000, radar_scan(world, p @ E, 1_000_000, rng), None) is None  # reset: no pose
    assert not loc.initialized
