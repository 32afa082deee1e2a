"""Real Oxford radar on a real lidar map, as a user runs it: `rll convert oxford` on the sample as
it is, `rll build-map` with no hand-written configuration, then the offline evaluation (three
odometry settings, three methods) and the live nodes without wheel odometry.

These check that the pipeline works on real data; the figures are in the README (`make bench`,
group real_oxford). The sample is test data: nothing is trained or tuned on it."""

from __future__ import annotations

import json
import random

import pytest
from conftest import OXFORD_DIR, run_rll

from radar_lidar_loc.evaluation.live_faults import LiveRunConfig, run_live
from radar_lidar_loc.evaluation.real_data import run_real_oxford


@pytest.fixture(scope="module")
def real_map(tmp_path_factory):
    """(session without odometry, map store) of the real sample, through the CLI in a child process."""
    root = tmp_path_factory.mktemp("real_oxford")
    res = run_rll("convert", "oxford", str(OXFORD_DIR), "--out", str(root / "session"))
    assert res.returncode == 0, res.stderr[-3000:]
    res = run_rll("build-map", str(root / "session"), "--out", str(root / "map"), "--no-progress")
    assert res.returncode == 0, res.stderr[-3000:]
    return root / "session", root / "map"


@pytest.mark.heavy
def test_whole_method_on_the_real_sample_in_three_odometry_settings(tmp_path):
    r = run_real_oxford(OXFORD_DIR, tmp_path / "work")
    print(json.dumps(r["runs"], indent=1))
    assert r["frames"] == 11 and set(r["runs"]) == {f"{o}/{i}" for o in ("none", "wheel-like", "perfect")
                                                     for i in ("global", "ground_truth")}
    for key, methods in r["runs"].items():
        assert set(methods) == {"shared_embedding", "handcrafted", "odometry_only"}, key
        se = methods["shared_embedding"]
        # Works on real data: the learned matcher keeps the track everywhere (12 m off with 8 of 11
        # frames lost without odometry before radar odometry was the motion prior).
        assert se["lost_frames"] == 0 and se["rmse_translation_m"] < 1.0, (key, se)
        priors = se["motion_priors"]
        if key.startswith("none/"):
            assert priors.get("radar_odometry", 0) >= 9, (key, priors)  # all scans but the first
        else:
            assert priors.get("wheel_odometry", 0) >= 9 and "radar_odometry" not in priors, (key, priors)
    # Odometry alone without odometry stands still while the car drives ~25 m.
    assert r["runs"]["none/ground_truth"]["odometry_only"]["max_translation_error_m"] > 10.0


@pytest.mark.slow
@pytest.mark.parametrize("start", ["initial_pose", "global_localizer"])
def test_live_nodes_track_real_radar_without_wheel_odometry(real_map, tmp_path, start):
    """map_server + tracker (+ global_localizer), shipped parameters, the tracker's map from the
    map server, no /odom: from /initialpose, or from the global localizer's answer carried to the
    current scan by the tracker's radar odometry (the answer takes seconds)."""
    session, map_dir = real_map
    by_pose = start == "initial_pose"
    cfg = LiveRunConfig(rate=0.5 if by_pose else 0.25, initial_pose=by_pose, global_localizer=not by_pose,
                        domain_id=random.randint(101, 200))
    f = run_live(session, map_dir, tmp_path / "run", cfg)
    print(json.dumps({k: v for k, v in f.items() if k != "rss_mb"}, indent=1))
    assert all(f["alive_at_end"].values()), f
    assert f["confident_wrong_poses"] == 0, f
    assert f["answered"] >= (10 if by_pose else 3), f
    assert f["max_translation_error_m"] < 1.0, f
    log = (tmp_path / "run" / "logs" / "tracker.log").read_text()
    assert "motion prior now radar odometry" in log
    if not by_pose:
        assert "initialised from global localization" in log
