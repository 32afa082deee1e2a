"""Simulated urban radar against the real Oxford sample: percentiles and range profile."""

from __future__ import annotations

import numpy as np
from conftest import OXFORD_DIR, require_oxford


def test_simulated_urban_scans_match_real_statistics():
    require_oxford("radar")
    from radar_lidar_loc.sim.realism import real_scan_stats, scan_stats
    from radar_lidar_loc.sim.samples import SampleGenerator

    real = real_scan_stats(OXFORD_DIR / "radar")
    gen = SampleGenerator("urban", 21)
    rng = np.random.default_rng(3)
    sims = [gen.radar_scan(gen.random_road_pose(rng), (8.0, 0.0, 0.0), rng=rng).intensities for _ in range(3)]
    sim = scan_stats(np.stack(sims))
    # The median sits on the detector's sparse low levels (0, 6, 9, 12 /255): one level apart at
    # most (a relative tolerance there admits only the same level); the upper percentiles +-30%.
    assert abs(sim["p50"] - real["p50"]) <= 3.5 / 255, ("p50", sim["p50"], real["p50"])
    for k in ("p90", "p99"):
        assert abs(sim[k] / real[k] - 1) < 0.3, (k, sim[k], real[k])
    assert abs(sim["zero_fraction"] - real["zero_fraction"]) < 0.08, (sim["zero_fraction"], real["zero_fraction"])
    assert np.corrcoef(sim["range_deciles"], real["range_deciles"])[0, 1] > 0.9
