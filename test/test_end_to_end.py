"""The demo's path across processes on a short drive, scored against ground truth; evo agrees; its
result bag reads with the mcap reader."""

import json
import math
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import default_sigint
from test_bag_readers import check_result_bag

from radar_lidar_loc.evaluation.tum import read_tum


@pytest.mark.heavy
def test_demo_path_on_a_short_drive(tmp_path, ros_env):
    out, cache = tmp_path / "runs", tmp_path / "cache"
    proc = subprocess.run([sys.executable, "-m", "radar_lidar_loc.cli", "demo", "--out", str(out), "--cache-dir",
                           str(cache), "--length-m", "250", "--seed", "1002", "--no-offline-eval"],
                          env=ros_env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    run_dir = (out / "latest").resolve()
    summary = json.loads((run_dir / "summary.json").read_text())
    live = summary["live"]["shared_embedding"]
    odo = summary["live"]["odometry_only"]
    assert live["frames"] >= 0.8 * summary["live"]["frames_in_session"], summary
    assert live["rmse_translation_m"] < 1.0, summary
    assert live["rmse_rotation_deg"] < 1.5, summary
    assert live["rmse_translation_m"] < odo["rmse_translation_m"], summary
    for name in ("estimate.tum", "ground_truth.tum", "trajectory.png", "errors.png"):
        assert (run_dir / name).is_file(), name
    # The result bag, read with the mcap reader: the session's radar and ground truth, the map, and
    # the live nodes' /radar_pose (one per recorded pose), /radar_odom and /diagnostics.
    counts, first = check_result_bag(run_dir / "result_bag", Path(summary["query"]), Path(summary["map"]))
    assert counts == summary["result_bag"]["messages"]
    assert counts["/radar_pose"] == counts["/tf"] == live["frames"], counts
    assert counts["/radar_odom"] >= 0.9 * live["frames"] and counts["/diagnostics"] > 0, counts
    assert counts["/radar/polar"] == summary["live"]["frames_in_session"]
    names = {st.name.split(":")[0] for st in first["/diagnostics"].status}
    assert names <= {"map_server", "global_localizer", "tracker"}, names
    # Every process the demo started is gone.
    # (every node's command line names a path under tmp_path: the map, the session or the run folder)
    leftover = subprocess.run(["pgrep", "-f", str(tmp_path)], capture_output=True, text=True)
    assert leftover.stdout.strip() == "", leftover.stdout

    # evo scores our TUM files to the same translation RMSE.
    evo = Path(sys.executable).parent / "evo_ape"
    if not evo.exists():
        evo = Path(shutil.which("evo_ape") or "evo_ape")
    res = subprocess.run([str(evo), "tum", str(run_dir / "ground_truth.tum"), str(run_dir / "estimate.tum"),
                          "--save_results", str(tmp_path / "ape.zip"), "--no_warnings"],
                         capture_output=True, text=True, timeout=120, env={**ros_env, "MPLBACKEND": "Agg"})
    assert res.returncode == 0, res.stdout + res.stderr
    line = next(x for x in res.stdout.splitlines() if x.strip().startswith("rmse"))
    evo_rmse = float(line.split()[1])
    assert math.isclose(evo_rmse, live["rmse_translation_m"], rel_tol=1e-3, abs_tol=1e-3)
    t_est, _ = read_tum(run_dir / "estimate.tum")
    t_gt, _ = read_tum(run_dir / "ground_truth.tum")
    assert np.array_equal(t_est, t_gt)

    # Ctrl-C in the middle of a second run (cached data): the demo stops every node it started.
    demo = subprocess.Popen([sys.executable, "-m", "radar_lidar_loc.cli", "demo", "--out", str(out), "--cache-dir",
                             str(cache), "--length-m", "250", "--seed", "1002", "--no-offline-eval"],
                            env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=default_sigint)
    seen = ""
    deadline = time.monotonic() + 300
    while "replaying" not in seen and time.monotonic() < deadline and demo.poll() is None:
        seen += demo.stdout.readline()
    assert "replaying" in seen, seen
    second = (out / "latest").resolve()
    assert second != run_dir
    time.sleep(3)
    demo.send_signal(signal.SIGINT)
    demo.communicate(timeout=60)
    assert demo.returncode != 0
    leftover = subprocess.run(["pgrep", "-f", str(tmp_path)], capture_output=True, text=True)
    assert leftover.stdout.strip() == "", leftover.stdout
