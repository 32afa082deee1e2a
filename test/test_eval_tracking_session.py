"""`rll eval tracking` end to end on the shared simulated drive: contract-3 JSON, TUM files, plots."""

from __future__ import annotations

import json

import pytest
from conftest import run_rll


@pytest.mark.heavy
def test_eval_tracking_on_the_shared_simulated_drive(sim_drive, tmp_path):
    session, map_dir = sim_drive
    out, tum = tmp_path / "res.json", tmp_path / "est.tum"
    p = run_rll("eval", "tracking", "--map", str(map_dir), "--query", str(session),
             "--json", str(out), "--tum", str(tum), "--initial", "ground_truth")
    assert p.returncode == 0, p.stderr[-2000:]
    res = json.loads(out.read_text())
    assert set(res) >= {"sequence", "frames", "distance_m", "methods"}
    assert set(res["methods"]) == {"shared_embedding", "odometry_only", "handcrafted"}
    for m in res["methods"].values():
        assert set(m) == {"rmse_translation_m", "rmse_rotation_deg", "max_translation_error_m", "lost_frames",
                          "relocalizations", "runtime_ms", "motion_priors", "on_map"}
        # Every scan from the first ground-truth pose on is predicted; all but the first by wheel odometry.
        assert sum(m["motion_priors"].values()) == res["frames"]
        assert m["motion_priors"]["wheel_odometry"] == res["frames"] - 1
        assert set(m["runtime_ms"]) == {"median", "p95"}
        # The query drive's frames within 20 m of the map drive's path: most of them.
        assert 0.5 * res["frames"] <= m["on_map"]["frames"] <= res["frames_on_map"] <= res["frames"]
        assert m["on_map"]["rmse_translation_m"] <= m["rmse_translation_m"] * 1.5 + 0.05
    lines = tum.read_text().splitlines()
    assert len(lines) == res["frames"] and len(lines[0].split()) == 8
    assert len((tmp_path / "est_ground_truth.tum").read_text().splitlines()) == res["frames"]
    assert (tmp_path / "res_errors.png").stat().st_size > 1000 and (tmp_path / "res_trajectory.png").is_file()
    assert res["methods"]["shared_embedding"]["rmse_translation_m"] < 1.0
