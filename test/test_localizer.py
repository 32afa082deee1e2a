"""The Localizer on synthetic drives: tracking with odometry, kidnap -> relocalization -> recovery,
bad initial poses rejected, time jumps reset."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from tracking_fixtures import KeyframeGlobalLocalizer, WorldMap, make_world, radar_scan

from radar_lidar_loc.config import load_config
from radar_lidar_loc.datasets.session import RadarFrame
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
    """A handcrafted localizer on `world`; `kw`: LocalizerConfig fields, sections as dicts."""
    cfg = load_config(LocalizerConfig, {"method": "handcrafted", "motion_compensation": False, **kw})
    return Localizer(WorldMap(world), cfg, gl, base_to_radar=E, embedder=RawEmbedder())


def test_tracks_synthetic_drive_better_than_odometry(world):
    rng = np.random.default_rng(0)
    truth = drive(30, Pose2(200.0, 300.0, 0.0))
    odom = noisy_odometry(truth, rng)
    loc = make_localizer(world)
    assert loc.process(RadarFrame(0, radar_scan(world, truth[0] @ E, 0, rng), None, odom[0])) is None  # no initial pose yet
    loc.set_initial_pose(truth[0] @ Pose2(1.0, -0.8, math.radians(1.5)), np.diag([1.0, 1.0, math.radians(2) ** 2]))
    errs, dr = [], []
    for i, (t, o) in enumerate(zip(truth, odom, strict=True)):
        res = loc.process(RadarFrame(i * 250_000_000, radar_scan(world, t @ E, i * 250_000, rng), None, o))
        errs.append(res.pose.distance(t))
        dr.append(odom[0].inverse() @ o)
    assert res.status == "tracking" and res.update is not None
    assert max(errs[5:]) < 0.4
    assert abs(math.degrees(res.pose.yaw - truth[-1].yaw)) < 0.5
    assert np.all(np.linalg.eigvalsh(res.covariance) > 0)
    # dead reckoning from the true start drifts by metres over the same drive
    assert (truth[0] @ dr[-1]).distance(truth[-1]) > 5 * max(errs[5:])


KIDNAP_AT = 15


def kidnap_drive(seed: int):
    """40 scans; from scan 15 on the vehicle is carried 60 m further along (the radar sees another
    place) and odometry knows nothing of it. Returns (true poses, odometry, rng)."""
    rng = np.random.default_rng(seed)
    truth = drive(40, Pose2(150.0, 290.0, 0.0))
    odom = noisy_odometry(truth, rng)
    kidnapped = truth[:KIDNAP_AT] + [p @ Pose2(60.0, 0.0, 0.0) for p in truth[KIDNAP_AT:]]
    return kidnapped, odom, rng


def run_drive(loc, world, truth, odom, rng):
    return [loc.process(RadarFrame(i * 250_000_000, radar_scan(world, truth[i] @ E, i * 250_000, rng), None, odom[i]))
            for i in range(len(truth))]


@pytest.mark.slow
def test_kidnap_triggers_relocalization_and_recovery(world):
    kidnapped, odom, rng = kidnap_drive(1)
    gl = KeyframeGlobalLocalizer(world, drive(24, Pose2(150.0, 290.0, 0.0), step=6.0))
    loc = make_localizer(world, gl, relocalization={"every": 1})  # default loss criteria
    results = run_drive(loc, world, kidnapped, odom, rng)
    assert results[0] is not None and results[0].relocalizations == 0  # the initial pose is no relocalization
    errs = [r.pose.distance(k) for r, k in zip(results, kidnapped, strict=True)]
    assert max(errs[3:KIDNAP_AT]) < 0.3  # tracking before the kidnap
    assert errs[KIDNAP_AT - 1] < 0.3
    # Detected and relocalized within 5 scans (1.25 s) of the jump: the loss is declared when the
    # matches fail, and the place 60 m off the dead-reckoned track is taken once two verified
    # answers >= 4 m of travel apart agree (localizer.relocalization.confirmations, spacing_m).
    relocs = [i for i, r in enumerate(results) if r.relocalized and i > 0]
    assert relocs and KIDNAP_AT + 2 <= relocs[0] <= KIDNAP_AT + 4, relocs
    assert all(r.status == "tracking" for r in results[:KIDNAP_AT])  # no false loss before it
    assert loc.relocalizations == 1 and gl.calls >= 3  # the start, then two agreeing answers after the jump
    # Accurate right after the recovery and from then on; no loss left unrecovered.
    assert errs[relocs[0]] < 0.3
    assert max(errs[relocs[0]:]) < 1.0
    assert all(r.status == "tracking" for r in results[relocs[0]:])
    assert abs(math.degrees(results[-1].pose.yaw - kidnapped[-1].yaw)) < 1.0


class WrongPlaceGlobalLocalizer:
    """A place recognizer that is confidently wrong: it answers the true pose (from an honest
    `KeyframeGlobalLocalizer`) moved 30 m along the street, with a tight covariance; with
    `true_as_candidate` the honest answer is among its ranked candidates (second)."""

    def __init__(self, honest: KeyframeGlobalLocalizer, true_as_candidate: bool) -> None:
        self.honest = honest
        self.true_as_candidate = true_as_candidate
        self.wrong_answers: list[Pose2] = []

    def localize(self, scan, base_to_radar=Pose2()):
        from radar_lidar_loc.place_recognition.localizer import GlobalPose

        gp = self.honest.localize(scan, base_to_radar)
        wrong = gp.pose @ Pose2(30.0, 0.0, 0.0)
        self.wrong_answers.append(wrong)
        cands = ((0, 0.1, wrong), (1, 0.2, gp.pose)) if self.true_as_candidate else ((0, 0.1, wrong),)
        return GlobalPose(wrong, np.diag([0.5, 0.5, 0.001]), 0.1, True, "confidently wrong", cands)


@pytest.mark.slow
def test_confident_but_wrong_global_pose_is_refused(world):
    kidnapped, odom, rng = kidnap_drive(3)
    honest = KeyframeGlobalLocalizer(world, drive(24, Pose2(150.0, 290.0, 0.0), step=6.0))
    gl = WrongPlaceGlobalLocalizer(honest, true_as_candidate=False)
    loc = make_localizer(world, gl, relocalization={"every": 1})
    loc.set_initial_pose(kidnapped[0], np.diag([0.25, 0.25, math.radians(1.0) ** 2]))
    results = run_drive(loc, world, kidnapped[:KIDNAP_AT + 6], odom, rng)
    assert gl.wrong_answers, "the global localizer was never asked"
    assert loc.relocalizations == 0  # every (wrong) answer was refused by the matcher
    assert "no hypothesis verified" in loc.last_verification
    assert results[-1].status == "lost"  # and the loss stays reported, not hidden
    for r in results:  # the estimate never jumped to a wrong answer
        assert min(r.pose.distance(w) for w in gl.wrong_answers) > 10.0


@pytest.mark.slow
def test_relocalization_uses_the_verified_candidate(world):
    kidnapped, odom, rng = kidnap_drive(4)
    honest = KeyframeGlobalLocalizer(world, drive(24, Pose2(150.0, 290.0, 0.0), step=6.0))
    gl = WrongPlaceGlobalLocalizer(honest, true_as_candidate=True)
    loc = make_localizer(world, gl, relocalization={"every": 1})
    loc.set_initial_pose(kidnapped[0], np.diag([0.25, 0.25, math.radians(1.0) ** 2]))
    results = run_drive(loc, world, kidnapped[:KIDNAP_AT + 6], odom, rng)
    relocs = [i for i, r in enumerate(results) if r.relocalized]
    assert relocs and relocs[0] <= KIDNAP_AT + 4
    assert results[relocs[0]].pose.distance(kidnapped[relocs[0]]) < 0.3  # the right place, not the best-ranked
    assert results[-1].status == "tracking" and results[-1].pose.distance(kidnapped[len(results) - 1]) < 0.5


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
    assert loc.process(RadarFrame(10_000_000_000, radar_scan(world, p @ E, 10_000_000, rng), None, None)) is not None
    assert loc.process(RadarFrame(1_000_000_000, radar_scan(world, p @ E, 1_000_000, rng), None, None)) is None  # reset: no pose
    assert not loc.initialized


def _verifier_confidences(loc: Localizer, scan, gp) -> list[float]:
    """Match confidences of `gp`'s hypotheses computed as `HypothesisVerifier.verify` computes them
    (same hypotheses and order, matcher starting without a map window, one BEV; at-edge matches left
    out as it leaves them out); the matcher is left without a window, as the verifier leaves it."""
    sm = loc.scan_matcher
    sm.clear()
    bev = sm.bev(scan, loc.cfg.matcher.radar_px, (0.0, 0.0, 0.0))
    matches = [sm.match_at(bev, h, refine=True)[0] for h in loc.verifier.hypotheses(gp)]
    sm.clear()
    return [m.confidence for m in matches if not m.at_edge]


def test_verification_refuses_look_alike_places_and_accepts_a_distinct_one():
    """Two identical copies of a place verify equally well: ambiguous; a unique place: verified."""
    from radar_lidar_loc.place_recognition.localizer import GlobalPose

    w = make_world(7)
    w[600:] = 0.0  # rows are x / 0.5 m
    w[700:1000] = w[300:600]  # the block at x 150-300 m repeats at x 350-500 m
    truth = Pose2(225.0, 300.0, 0.3)  # radar pose = truth @ E
    twin = Pose2(truth.x + 200.0, truth.y, truth.yaw)
    scan = radar_scan(w, truth @ E, 1_000_000, np.random.default_rng(0))
    loc = make_localizer(w, verification={"candidates": 3})
    cands = ((0, 0.1, twin), (1, 0.2, Pose2(truth.x + 0.8, truth.y - 0.6, truth.yaw + 0.02)))
    gp = GlobalPose(twin, np.eye(3), 0.1, True, "", cands)
    assert loc.verify(scan, gp).accepted is False
    assert loc.last_verification.startswith("ambiguous: 2 places match")
    # A bar between the two copies' confidences lets only one pass: still no answer, not one that is
    # wrong half the time. The other fits nearly as well; without the wide map agreement that is
    # ambiguous; with it, the place that agrees with the map best is the one below the bar.
    # The confidences are the verifier's own: its hypotheses (the twin and the offset candidate near
    # the truth, not the truth itself), in its order, from no map window, one BEV for all, as
    # `HypothesisVerifier.verify` matches them; the bar sits mid-gap, and the gap must be far wider than
    # floating-point noise, so which side each lands on is not up to rounding.
    conf = sorted(_verifier_confidences(loc, scan, gp))
    noted = sorted(float(c) for c in re.findall(r"\): confidence ([0-9.]+)", loc.last_verification))
    assert len(conf) == len(noted) == 2, (conf, loc.last_verification)
    assert np.allclose(noted, conf, atol=0.006), (noted, conf, loc.last_verification)  # the same numbers
    assert conf[1] - conf[0] < 0.1 * conf[1]
    assert conf[1] - conf[0] > 0.005, conf  # a real gap: the bar is >= 0.0025 from either side
    loc.cfg.verification.min_confidence = 0.5 * (conf[0] + conf[1])
    assert loc.verify(scan, gp).accepted is False
    assert loc.last_verification.startswith("no hypothesis verified: the place that agrees best with the map")
    loc.cfg.verification.agreement_ratio = 0.0
    assert loc.verify(scan, gp).accepted is False
    assert loc.last_verification.startswith("ambiguous: 2 places match")
    # Without the twin's copy only the true place matches: its matched pose is the answer.
    w2 = w.copy()
    w2[700:1000] = 0.0
    loc2 = make_localizer(w2, verification={"candidates": 3})
    verdict = loc2.verify(scan, gp)
    pose, cov = verdict.pose, verdict.covariance
    assert loc2.last_verification.startswith("verified") and pose.distance(truth) < 0.3
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    # A velocity given with the scan (from odometry) is what the matcher de-skews it with: this scan
    # was taken standing still, so de-skewing it as if driving at 15 m/s makes the match worse.
    loc3 = Localizer(WorldMap(w2), load_config(LocalizerConfig, {"method": "handcrafted",
                                                                  "verification": {"candidates": 3}}), base_to_radar=E,
                     embedder=RawEmbedder())
    loc3.verify(scan, gp)
    still = loc3.last_verification
    loc3.verify(scan, gp, velocity=(15.0, 0.0, 0.3))
    moving = loc3.last_verification
    conf = [[float(c) for c in re.findall(r"\): confidence ([0-9.]+)", text)] for text in (still, moving)]
    assert len(conf[0]) == len(conf[1]) >= 2 and max(conf[1]) < max(conf[0]) - 0.05, (still, moving)
    with pytest.raises(BadInputError, match="verification.ambiguity_ratio"):
        load_config(LocalizerConfig, {"verification": {"ambiguity_ratio": 1.5}})


def test_verification_tells_look_alikes_apart_by_the_map_beyond_the_matcher_disc():
    """Two places identical within the matcher's 56 m disc but not beyond: both match about equally
    peaked, so confidence alone is ambiguous; the scan's returns from 56-100 m lie on the map only at
    the true place, and that place is the answer. A scan from the copy, which sees nothing beyond
    the copied disc, agrees with both maps alike and stays ambiguous."""
    from radar_lidar_loc.place_recognition.localizer import GlobalPose

    w = make_world(7)
    w[600:] = 0.0  # rows are x / 0.5 m
    w[730:970] = w[330:570]  # x 165-285 m (the disc around x 225) repeats at x 365-485 m, with nothing around it
    truth = Pose2(225.0, 300.0, 0.3)
    twin = Pose2(truth.x + 200.0, truth.y, truth.yaw)
    gp = GlobalPose(twin, np.eye(3), 0.1, True, "",
                    ((0, 0.1, twin), (1, 0.2, Pose2(truth.x + 0.8, truth.y - 0.6, truth.yaw + 0.02))))
    scan = radar_scan(w, truth @ E, 1_000_000, np.random.default_rng(0))
    loc = make_localizer(w, verification={"candidates": 3})
    verified = loc.verify(scan, gp)
    assert verified.accepted, loc.last_verification
    assert verified.pose.distance(truth) < 0.3 and "map agreement" in loc.last_verification
    agreement = [float(a) for a in re.findall(r"\) ([0-9.]+)", loc.last_verification.split("map agreement")[1])]
    assert len(agreement) == 2 and min(agreement) < 0.85 * max(agreement)
    assert not make_localizer(w, verification={"candidates": 3, "agreement_ratio": 0.0}).verify(scan, gp).accepted
    twin_scan = radar_scan(w, twin @ E, 1_000_000, np.random.default_rng(0))
    assert loc.verify(twin_scan, gp).accepted is False
    assert loc.last_verification.startswith("ambiguous: 2 places match")
    with pytest.raises(BadInputError, match="verification.agreement_ratio"):
        load_config(LocalizerConfig, {"verification": {"agreement_ratio": 1.5}})
    with pytest.raises(BadInputError, match="agreement_quantile"):
        load_config(LocalizerConfig, {"verification": {"agreement_quantile": 1.0}})


def test_search_widens_with_the_uncertainty_and_finds_a_pose_beyond_the_matcher_range(world):
    """An initial pose 9 m off with an honest 4 m std: the +-6 m search alone cannot reach the
    truth; the widened search (predictions 9.6 m apart) does, and narrows back once tracking."""
    rng = np.random.default_rng(3)
    truth = drive(12, Pose2(200.0, 300.0, 0.0))
    odom = [Pose2(t.x - truth[0].x, t.y - truth[0].y, t.yaw) for t in truth]
    results = {}
    for steps in (0, 1):
        loc = make_localizer(world, widen_max_steps=steps)
        loc.set_initial_pose(truth[0] @ Pose2(9.0, 0.0, 0.0), np.diag([16.0, 16.0, math.radians(1.0) ** 2]))
        errs, searched = [], []
        for i, (t, o) in enumerate(zip(truth, odom, strict=True)):
            res = loc.process(RadarFrame(i * 250_000_000, radar_scan(world, t @ E, i * 250_000, rng), None, o))
            errs.append(res.pose.distance(t))
            searched.append(loc.searched_poses)
        results[steps] = (errs, searched)
    errs, searched = results[1]
    assert searched[0] == 9 and errs[-1] < 0.5, (errs, searched)  # a 3 x 3 grid at first, then found
    assert searched[-1] == 1  # narrowed back to the prediction once the covariance shrank
    assert results[0][0][-1] > 3.0 and set(results[0][1]) == {1}, results[0]  # unreachable without it


def test_failed_matches_widen_the_published_covariance_not_the_filter(world):
    """A scan of another place (a kidnap without the jump in odometry): the match fails as weak, the
    published position std reaches failure_doubt_m at once and grows per failure, the filter's own
    covariance does not; loss after health.lost_after_failures."""
    rng = np.random.default_rng(4)
    truth = drive(20, Pose2(200.0, 300.0, 0.0))
    loc = make_localizer(world)
    loc.set_initial_pose(truth[0], np.diag([0.25, 0.25, math.radians(1.0) ** 2]))
    for i in range(12):
        res = loc.process(RadarFrame(i * 250_000_000, radar_scan(world, truth[i] @ E, i * 250_000, rng), None, truth[i]))
    assert res.status == "tracking" and res.failures_in_row == 0
    stds = []
    for i in range(12, 15):  # the radar sees a place 150 m away
        res = loc.process(RadarFrame(i * 250_000_000, radar_scan(world, truth[i] @ Pose2(150.0, 40.0, 0.0) @ E,
                                                                i * 250_000, rng), None, truth[i]))
        stds.append(math.sqrt(res.covariance[0, 0]))
        assert math.sqrt(loc.ekf.covariance[0, 0]) < 1.0  # the filter itself is unchanged by the failures
    assert stds[0] >= loc.cfg.failure_doubt_m and stds[0] < stds[1] < stds[2], stds
    assert res.status == "lost" and "failed or weak" in res.loss_reason


def test_a_map_source_that_does_not_cover_the_vehicle_is_not_matched_and_costs_no_failure(world):
    """A map window that ends before the vehicle's surroundings: the scan is dead-reckoned (no match,
    `map_missing`), it is no failure and no loss; matching resumes once the map covers it."""

    class PartialMap(WorldMap):
        def __init__(self, world, x_max):
            super().__init__(world)
            self.x_max = x_max

        def covers(self, x, y, radius_m):
            return x + radius_m <= self.x_max

    rng = np.random.default_rng(5)
    truth = drive(16, Pose2(200.0, 300.0, 0.0))
    part = PartialMap(world, x_max=200.0 + 0.5 + 62.0 + 9.0)  # covers the first ~5 scans
    loc = Localizer(part, LocalizerConfig(method="handcrafted", motion_compensation=False), base_to_radar=E,
                    embedder=RawEmbedder())
    assert loc.map_radius_m() == pytest.approx((112 + 12) * 0.5)
    loc.set_initial_pose(truth[0], np.diag([0.25, 0.25, math.radians(1.0) ** 2]))
    missing = []
    for i in range(12):
        res = loc.process(RadarFrame(i * 250_000_000, radar_scan(world, truth[i] @ E, i * 250_000, rng), None, truth[i]))
        missing.append(res.map_missing)
        assert res.status == "tracking" and res.failures_in_row == 0
        assert (res.match is None) == res.map_missing
    assert missing[:5] == [False] * 5 and all(missing[6:]), missing
    part.x_max = 1e9  # the next window covers everything
    res = loc.process(RadarFrame(12 * 250_000_000, radar_scan(world, truth[12] @ E, 12 * 250_000, rng), None, truth[12]))
    assert not res.map_missing and res.update is not None and res.update.accepted
    assert res.pose.distance(truth[12]) < 0.4


def test_a_match_flat_along_a_street_informs_only_across_it():
    """A straight street with nothing along it (two walls 16 m apart): the match's posterior is flat
    along the street and its mean there is only where the search sat. A car standing in it with an
    honest 4 m along-street uncertainty keeps that uncertainty and its position (the widened
    searches 9.6 m along the street, which match as well as the prediction's, pull nothing), while
    the across-street uncertainty shrinks to what the walls tell."""
    from radar_lidar_loc.tracking.localizer import UNINFORMATIVE_VAR_M2, informative_part

    w = np.zeros((1200, 1200), np.float32)
    w[:, 584] = w[:, 616] = 1.0  # walls along x at y = 292 and 308 m (columns are y / 0.5 m)
    w[598:602, 585:588] = 1.0  # one post beside the car: the match peaks there, flat around it
    truth = Pose2(300.0, 300.0, 0.0)
    rng = np.random.default_rng(5)
    for flat_std, steady in ((1.5, True), (0.0, False)):
        loc = make_localizer(w, uninformative_std_m=flat_std)
        loc.set_initial_pose(truth, np.diag([16.0, 1.0, math.radians(1.0) ** 2]))
        moves = []
        for i in range(8):
            res = loc.process(RadarFrame(i * 250_000_000, radar_scan(w, truth @ E, i * 250_000, rng), None, truth))
            assert res.status == "tracking"
            moves.append(abs(res.pose.x - truth.x))
        std_along, std_across = math.sqrt(res.covariance[0, 0]), math.sqrt(res.covariance[1, 1])
        if steady:
            assert max(moves) < 0.5 and std_along > 3.9, (moves, std_along)
            assert std_across < 0.5 and abs(res.pose.y - truth.y) < 0.3, (std_across, res.pose)
        else:  # every match taken as it is: the flat direction is claimed as known within 8 scans
            assert std_along < 1.5, std_along
    # Walls alone: the peak along the street lands anywhere, the search edge included; an edge
    # along the flat direction is no failure (the track is not declared lost), across it still is.
    w[598:602, 585:588] = 0.0
    loc = make_localizer(w)
    loc.set_initial_pose(truth, np.diag([16.0, 1.0, math.radians(1.0) ** 2]))
    for i in range(6):
        res = loc.process(RadarFrame(i * 250_000_000, radar_scan(w, truth @ E, i * 250_000, rng), None, truth))
        assert res.status == "tracking" and res.update is not None and res.update.accepted, res.loss_reason
    assert math.sqrt(res.covariance[0, 0]) > 3.9 and math.sqrt(res.covariance[1, 1]) < 0.5
    r = np.array([[9.0, 0.0, 0.01], [0.0, 0.04, 0.0], [0.01, 0.0, 1e-4]])
    flat = informative_part(r, 1.5)
    assert flat[0, 0] == pytest.approx(UNINFORMATIVE_VAR_M2) and flat[0, 2] == pytest.approx(0.0)
    assert flat[1, 1] == pytest.approx(0.04) and flat[2, 2] == pytest.approx(1e-4)
    assert np.array_equal(informative_part(r, 0.0), r) and np.allclose(informative_part(r * 0.01, 1.5), r * 0.01)


def test_prepare_next_fetches_the_next_window_between_scans(world):
    """With `prepare_next` after the initial pose, after a new map source and after every scan,
    `process` never fetches a window: each was embedded between scans, and the track is as good."""
    rng = np.random.default_rng(3)
    truth = drive(30, Pose2(200.0, 300.0, 0.0))  # 2 m a scan: a new window every ~8 scans
    odom = noisy_odometry(truth, rng)
    loc = make_localizer(world)
    loc.set_initial_pose(truth[0], np.diag([0.04, 0.04, 1e-4]))
    assert loc.prepare_next() and not loc.prepare_next()  # the first window; then nothing to do
    m = loc.scan_matcher.matcher
    in_process = prepared = 0
    for i, (t, o) in enumerate(zip(truth, odom, strict=True)):
        if i == 12:
            loc.set_map_source(loc.map_store)  # as a new /map/local: the embedded window is dropped
            assert m.anchor is None and loc.prepare_next()
        before = m.windows_embedded
        res = loc.process(RadarFrame(i * 250_000_000, radar_scan(world, t @ E, i * 250_000, rng), None, o))
        in_process += m.windows_embedded - before
        prepared += int(loc.prepare_next())
        assert res.pose.distance(t) < 0.4
    assert in_process == 0 and prepared >= 3
