"""Simulated urban radar against the real Oxford sample: percentiles and range profile."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from conftest import OXFORD_DIR, require_oxford

REPO = Path(__file__).resolve().parents[1]
DATA = OXFORD_DIR
sys.path.insert(0, str(REPO / "scripts"))


def test_simulated_urban_scans_match_real_statistics():
    require_oxford("radar")
    import calibrate_radar as cal

    from radar_lidar_loc.sim.samples import SampleGenerator

    real = cal.real_stats(DATA)
    gen = SampleGenerator("urban", 21)
    rng = np.random.default_rng(3)
    sims = [gen.radar_scan(gen.random_road_pose(rng), (8.0, 0.0, 0.0), rng=rng).intensities for _ in range(3)]
    sim = cal.scan_stats(np.stack(sims))
    # The median sits on the detector's sparse low levels (0, 6, 9, 12 /255): one level apart at
    # most (a relative tolerance there admits only the same level); the upper percentiles +-30%.
    assert abs(sim["p50"] - real["p50"]) <= 3.5 / 255, ("p50", sim["p50"], real["p50"])
    for k in ("p90", "p99"):
        assert abs(sim[k] / real[k] - 1) < 0.3, (k, sim[k], real[k])
    assert abs(sim["zero_fraction"] - real["zero_fraction"]) < 0.08, (sim["zero_fraction"], real["zero_fraction"])
    assert np.corrcoef(sim["range_deciles"], real["range_deciles"])[0, 1] > 0.9
