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
