"""The tracker node in its own process: map on /map/local, bad /initialpose rejected, a good one
accepted, scans from another process tracked, /radar_pose received by a third process."""

from __future__ import annotations

import json
import math

import pytest
from conftest import TOOLS


@pytest.mark.slow
def test_tracker_tracks_drive_and_rejects_bad_initialpose(tmp_path, ros_env, processes):
    tracker = processes.python(["-m", "radar_lidar_loc.ros.tracker_node", "--ros-args",
                                "-p", "localizer.method:=handcrafted", "-p", "localizer.motion_compensation:=false",
                                "-p", "radar.range_bins:=1600", "-p", "radar.range_resolution_m:=0.0864"],
                               ros_env)
    poses_out = tmp_path / "poses.jsonl"
    diag_out = tmp_path / "diag.jsonl"
    n = 14
    rec = processes.python([str(TOOLS / "echo.py"), "/radar_pose", "geometry_msgs/msg/PoseWithCovarianceStamped",
                            str(poses_out), "--count", str(n - 2), "--timeout", "150"], ros_env)
    diag = processes.python([str(TOOLS / "echo.py"), "/diagnostics", "diagnostic_msgs/msg/DiagnosticArray",
                             str(diag_out), "--timeout", "150", "--until-contains",
                             '"key": "initialposes_rejected", "value": "3"'], ros_env)
    sent_out = tmp_path / "sent.json"
    drive = processes.python([str(TOOLS / "tracking_drive.py"), str(sent_out), "--scans", str(n)], ros_env)
    assert drive.wait(timeout=150) == 0, drive.stdout.read()
    assert rec.wait(timeout=60) == 0, "no /radar_pose received"
    diag.wait(timeout=60)
    assert tracker.poll() is None, "tracker died"
    truth = {t["stamp_ns"]: t for t in json.loads(sent_out.read_text())["truth"]}
    errs = []
    for line in poses_out.read_text().splitlines():
        m = json.loads(line)
        assert m["header"]["frame_id"] == "map"
        stamp = m["header"]["stamp"]["sec"] * 10**9 + m["header"]["stamp"]["nanosec"]
        t = truth[stamp]
        p = m["pose"]["pose"]["position"]
        errs.append(math.hypot(p["x"] - t["x"], p["y"] - t["y"]))
        cov = m["pose"]["covariance"]
        assert len(cov) == 36 and all(cov[i * 7] > 0 for i in range(6))
    assert len(errs) >= n - 2
    assert max(errs[3:]) < 0.5, errs
    diag_text = diag_out.read_text()
    assert '"key": "initialposes_rejected", "value": "3"' in diag_text
    tracker.terminate()
    log, _ = tracker.communicate(timeout=20)
    assert "rejected /initialpose" in log and "frame_id is 'odom'" in log and "must be finite" in log
    assert "negative variances" in log
