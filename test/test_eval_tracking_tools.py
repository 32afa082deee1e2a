"""Evaluation tools: radar odometry on the real Oxford scans (contract-3 JSON), TUM files, metrics."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import OXFORD_DIR, run_rll

from radar_lidar_loc.evaluation.metrics import path_length, pose_errors, relative_motion, rmse
from radar_lidar_loc.evaluation.tum import read_tum, write_tum


@pytest.mark.slow
def test_radar_odometry_on_real_oxford_scans(tmp_path):
    out = tmp_path / "ro.json"
    p = run_rll("eval", "radar-odometry", str(OXFORD_DIR), "--gt", str(OXFORD_DIR / "gt" / "radar_odometry.csv"),
             "--json", str(out), timeout=300)
    assert p.returncode == 0, p.stderr
    res = json.loads(out.read_text())
    assert len(res["pairs"]) == 10
    for pair in res["pairs"]:
        assert {"from", "to", "error_translation_m", "error_rotation_deg"} <= set(pair)
        assert pair["to"] > pair["from"]
        assert 1.3 < pair["estimate"][0] < 2.8  # the vehicle drives forward ~1.6-2.5 m per scan
    assert res["median_translation_error_m"] <= 0.2
    assert res["median_rotation_error_deg"] <= 0.5
    again = run_rll("eval", "radar-odometry", str(OXFORD_DIR), "--gt", str(OXFORD_DIR / "gt" / "radar_odometry.csv"),
                 "--json", str(out), timeout=300)
    assert again.returncode == 2 and "--force" in again.stderr


def test_eval_commands_reject_bad_input(tmp_path):
    p = run_rll("eval", "radar-odometry", str(tmp_path / "nope"), "--gt", str(tmp_path / "gt.csv"),
             "--json", str(tmp_path / "o.json"), timeout=300)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "not a directory" in p.stderr
    p = run_rll("eval", "tracking", "--map", str(tmp_path / "nomap"), "--query", str(tmp_path / "noq"),
             "--json", str(tmp_path / "o.json"), "--tum", str(tmp_path / "o.tum"), timeout=300)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o.json").exists() and not (tmp_path / "o.tum").exists()


def test_tum_round_trip_and_metrics(tmp_path):
    stamps = np.array([1_000_000_000, 1_250_000_001, 1_500_000_000], dtype=np.int64)
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.5, 0.3], [2.0, 1.0, -3.0]])
    write_tum(tmp_path / "t.tum", stamps, poses)
    t, back = read_tum(tmp_path / "t.tum")
    assert t == pytest.approx(stamps * 1e-9)
    assert back[:, :2] == pytest.approx(poses[:, :2])
    et, er = pose_errors(back, poses)
    assert et.max() < 1e-6 and er.max() < 1e-5
    assert rmse([3.0, 4.0]) == pytest.approx(math.sqrt(12.5))
    assert path_length(poses) == pytest.approx(2 * math.hypot(1.0, 0.5))
    assert relative_motion(np.array([1.0, 1.0, math.pi / 2]), np.array([1.0, 3.0, math.pi / 2])) == pytest.approx(
        [2.0, 0.0, 0.0])


def test_tracking_result_json_files_and_recorded_score(tmp_path):
    """The offline pipeline's result object (evaluation.tracking) on made-up trajectories: contract-3
    fields, on-map figures, output files; a recorded trajectory scored with the same figures."""
    from radar_lidar_loc.evaluation.tracking import MethodResult, TrackingResult, score_recorded

    stamps = np.arange(1, 5, dtype=np.int64) * 250_000_000
    truth = np.array([[float(i), 0.0, 0.0] for i in range(4)])
    est = truth + np.array([[0.0, 0.3, 0.0], [0.0, 0.4, 0.0], [0.0, 0.0, math.radians(2.0)], [0.0, 0.0, 0.0]])
    run = MethodResult(name="shared_embedding", stamps_ns=stamps, poses=est, truth=truth,
                       runtime_ms=np.array([10.0, 20.0, 30.0, 40.0]), on_map=np.array([True, True, False, False]),
                       lost_frames=1, relocalizations=0, motion_priors={"wheel_odometry": 3})
    empty = MethodResult(name="odometry_only", stamps_ns=np.zeros(0, np.int64), poses=np.zeros((0, 3)),
                         truth=np.zeros((0, 3)), runtime_ms=np.zeros(0), on_map=np.zeros(0, bool), lost_frames=4,
                         relocalizations=0, motion_priors={})
    result = TrackingResult(sequence="s", truth_stamps_ns=stamps, truth=truth, frames_on_map=2,
                            methods={"shared_embedding": run, "odometry_only": empty})
    doc = result.write(tmp_path / "r.json", tmp_path / "e.tum")
    assert (tmp_path / "r.json").read_text() == json.dumps(doc, indent=2) + "\n"
    assert (doc["frames"], doc["distance_m"], doc["frames_on_map"]) == (4, 3.0, 2)
    se = doc["methods"]["shared_embedding"]
    assert se["rmse_translation_m"] == round(math.sqrt((0.09 + 0.16) / 4), 4) and se["max_translation_error_m"] == 0.4
    assert se["rmse_rotation_deg"] == pytest.approx(1.0, abs=1e-4) and se["runtime_ms"]["median"] == 25.0
    assert se["on_map"] == {"frames": 2, "rmse_translation_m": round(math.sqrt(0.125), 4), "rmse_rotation_deg": 0.0}
    assert se["motion_priors"] == {"wheel_odometry": 3} and se["lost_frames"] == 1
    assert math.isnan(doc["methods"]["odometry_only"]["max_translation_error_m"])
    for name in ("e.tum", "e_ground_truth.tum", "e_odometry_only.tum", "r_errors.png", "r_trajectory.png"):
        assert (tmp_path / name).is_file(), name
    assert len(result.table().splitlines()) == 3

    class Recorded:  # what score_recorded reads of a session
        def ground_truth(self):
            return stamps, truth

        def odometry(self):
            return stamps, truth + np.array([5.0, 5.0, 0.0]), None

        def radar_stamps(self):
            return np.arange(6)

    live = score_recorded(stamps, est, Recorded()).to_json()
    assert live["frames_in_session"] == 6 and live["shared_embedding"]["lost_frames"] == 2
    assert live["shared_embedding"]["rmse_translation_m"] == se["rmse_translation_m"]
    assert live["shared_embedding"]["median_translation_error_m"] == 0.15
    # Dead reckoning from the first recorded pose: the odometry's offset cancels, 0.3 m off throughout.
    assert live["odometry_only"]["max_translation_error_m"] == pytest.approx(0.3)
