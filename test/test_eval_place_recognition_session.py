"""`rll eval place-recognition` end to end on the shared simulated drive: contract-3 JSON with the
sequence and verification additions, Table I, the recall PNG."""

from __future__ import annotations

import json

import pytest
from conftest import run_rll

from radar_lidar_loc.tracking.localizer import LocalizerConfig


@pytest.mark.heavy
def test_eval_place_recognition_on_the_shared_simulated_drive(sim_drive, tmp_path):
    session, map_dir = sim_drive
    out = tmp_path / "pr.json"
    p = run_rll("eval", "place-recognition", "--map", str(map_dir), "--query", str(session),
             "--json", str(out), "--sequence", "4", "--sequence-step", "2", "--verify-every", "6")
    assert p.returncode == 0, p.stderr[-2000:]
    res = json.loads(out.read_text())
    assert set(res) == {"threshold_m", "n_database", "n_queries", "methods", "query_ms", "search", "sequence",
                        "verification"}
    assert res["search"] == "exact"  # a small map: the approximate search starts at 10 000 keyframes
    # The query drive's 257 radar scans, those with a keyframe within 3 m: about 230.
    assert res["threshold_m"] == 3.0 and res["n_database"] > 120 and res["n_queries"] >= 180
    for method in ("scan_context", "shared_embedding"):
        assert set(res["methods"][method]) == {"L2L", "R2R", "R2L"}
        assert all(0.0 <= v <= 100.0 for v in res["methods"][method].values())
        assert res["query_ms"][method] > 0
    se, sc = res["methods"]["shared_embedding"], res["methods"]["scan_context"]
    # An urban drive (the hardest preset): the shared embedding finds most radar scans on the lidar
    # map (92 % with the shipped weights), Scan Context (radar intensity vs lidar height) few (4 %).
    assert se["R2L"] >= 80.0 and se["R2L"] >= sc["R2L"] + 40.0
    seq = res["sequence"]
    assert (seq["scans"], seq["step"]) == (4, 2) and 0 < seq["queries"] <= res["n_queries"]
    assert seq["R2L"] >= 85.0 and 0.0 < seq["answered_pct"] <= 100.0
    # Every 6th sequence query again, answered as the node answers with odometry (sequence + verifier).
    sv = seq["verified"]
    assert sv["every"] == 6 and sv["queries"] == (seq["queries"] + 5) // 6
    assert sv["precision_pct"] >= 90.0 and sv["R2L"] <= sv["answered_pct"] and sv["query_ms"] > 0
    v = res["verification"]
    assert v["every"] == 6 and v["candidates"] == LocalizerConfig().verification.candidates and v["precision_pct"] >= 90.0
    table = p.stdout
    for row in ("L2L", "R2R", "R2L", "R2L*", "R2L+s", "R2L+sv", "R2L+v"):
        assert any(line.startswith(row + " ") for line in table.splitlines()), (row, table)
    assert (tmp_path / "pr_recall.png").stat().st_size > 1000
