"""The simulator's radar on the real Oxford lidar map against the real Oxford radar (sim.realism).

Runs the measurement of docs/sim-vs-real.md on the real sample (11 radar scans, 257 lidar sweeps,
ground truth): that it works on real data, and that the calibrated radar model is at least as
close to the real scans as the reference numbers stated there (the recalibration's result, with
margins). The real scans calibrate the simulator only; nothing of the localizer is tuned here.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from conftest import OXFORD_DIR

from radar_lidar_loc.radar import RadarParams

DATA = OXFORD_DIR

pytestmark = [pytest.mark.slow]

# What the recalibrated model reaches (docs/sim-vs-real.md, "after"), with margins: the check fails
# when the calibrated model drifts back towards the old one (whose numbers are in the comments).
REFERENCE = {
    "bev_correlation": ("min", 0.38),  # recalibrated 0.399; before 0.302
    "range_profile_correlation": ("min", 0.70),  # 3-60 m; recalibrated 0.744; before 0.486
    "noise_floor_low80_diff": ("max", 0.014),  # worst range band; recalibrated 0.0106; before 0.0284
    "noise_floor_zero_fraction_diff": ("max", 0.085),  # recalibrated 0.066; before 0.129
    "blur_3db_diff_deg": ("max", 0.25),  # recalibrated 0.19; before 0.28
    "blur_10db_diff_deg": ("max", 0.30),  # recalibrated 0.23; before 0.02 (the price of the fit)
    "percentile_log_ratio_max": ("max", 0.15),  # p50/p90/p99, 3-60 m; recalibrated 0.117; before 0.158
}


def _close_enough(g: dict) -> list[str]:
    """The reference checks that `gaps` fails (empty: at least as close as the reference)."""
    bad = []
    for key, (kind, ref) in REFERENCE.items():
        if (kind == "min" and not g[key] >= ref) or (kind == "max" and not g[key] <= ref):
            bad.append(f"{key} {g[key]:.4f} ({kind} {ref})")
    return bad


@pytest.fixture(scope="module")
def measured():
    from radar_lidar_loc.sim import realism

    return realism.measure(DATA)


def test_measurement_runs_on_the_real_pair(measured):
    result, pairs, lworld = measured
    assert result["scans"] == len(pairs) == 11
    json.dumps(result)  # the JSON output
    # The scene: facades and kerbs from the lidar, moving traffic kept apart.
    rep = lworld.report
    assert rep["sweeps"] == 257 and rep["static_cells"] > 5000 and rep["dynamic_cells"] > 500
    assert rep["cells_by_material"]["building"] > 1000
    # The real scans' own statistics are what the sample holds (3-60 m: p50 12/255, p99 89/255).
    real = result["intensity"]["real"]
    assert real["p50"] == pytest.approx(12 / 255) and real["p99"] == pytest.approx(89 / 255, abs=2 / 255)
    for name in ("intensity", "noise_floor", "speckle", "azimuth_blur", "behind_first_hit"):
        for which in ("real", "rendered"):
            flat = json.dumps(result[name][which])
            assert "NaN" not in flat and "Infinity" not in flat, (name, which)
    assert result["azimuth_blur"]["real"]["peaks"] > 1000 and result["azimuth_blur"]["rendered"]["peaks"] > 300
    # Rendered and real share the scene: their BEVs correlate on every scan.
    per_scan = result["bev_correlation"]["per_scan"]
    assert len(per_scan) == 11 and min(per_scan) > 0.15
    for band in ("low", "map", "high", "dynamic"):
        for which in ("real", "rendered"):
            assert 0.0 <= result["height_band"][band][which]["radar_on_band"] <= 1.0
    # The rendered scan is the simulator's: same layout as the real one, detector levels only.
    ren = pairs[0].rendered
    assert ren.intensities.shape == pairs[0].real.intensities.shape
    assert np.allclose(ren.intensities * 255, np.rint(ren.intensities * 255), atol=1e-3)


def test_calibrated_model_is_at_least_as_close_as_the_reference(measured):
    result, _, _ = measured
    bad = _close_enough(result["gaps"])
    assert not bad, f"the calibrated radar model is further from the real radar than the reference: {bad}"


def test_the_check_rejects_a_model_off_the_real_radar(measured):
    """The reference check can fail: the same scenes rendered with the receiver noise 8 dB up and
    the beam twice as wide miss it."""
    from radar_lidar_loc.sim import realism
    from radar_lidar_loc.sim.radar_model import load_radar_model

    result, pairs, _ = measured
    m = load_radar_model()
    off_model = dataclasses.replace(m, noise_db=m.noise_db + 8.0, beam_azimuth_fwhm_deg=2 * m.beam_azimuth_fwhm_deg)
    off = realism.gaps(realism.compare(realism.render([p.scene for p in pairs], RadarParams(), off_model,
                                                      result["seed"]), None))
    assert _close_enough(off)
    assert off["bev_correlation"] < result["gaps"]["bev_correlation"]
