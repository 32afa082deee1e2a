"""The fault suite: the nodes as separate processes, as a user starts them (shipped parameters, the
tracker's map from map_server), a replay of a simulated drive with faults injected, and the
answers on /radar_pose scored against the drive's ground truth (`evaluation.live_faults`).

Each test prints its figures (pytest -s shows them); the targets are the issue's: no confident
wrong pose (error > 3 m while claiming a position std < 1 m) in any scenario."""

from __future__ import annotations

import json
import random

import pytest

from radar_lidar_loc.evaluation.live_faults import LiveRunConfig, run_live


def _run(sim_drive, tmp_path, **kw) -> dict:
    session, map_dir = sim_drive
    figures = run_live(session, map_dir, tmp_path / "run", LiveRunConfig(domain_id=random.randint(101, 200), **kw))
    print(json.dumps({k: v for k, v in figures.items() if k != "rss_mb"}, indent=1))
    assert all(figures["alive_at_end"].values()), figures["alive_at_end"]
    assert figures["confident_wrong_poses"] == 0, figures
    return figures


@pytest.mark.slow
@pytest.mark.live_load
def test_kidnap_is_declared_at_once_and_recovered_through_the_global_localizer(sim_drive, tmp_path):
    # 24 s ahead along the drive: > 100 m away at once (106 m on this drive since drives follow a
    # bicycle model), with the odometry going on without a jump.
    f = _run(sim_drive, tmp_path, kidnap=(8.0, 24.0))
    k = f["kidnap"]
    assert k["jump_m"] >= 100.0, k
    assert k["first_pose_after_jump_error_m"] >= 100.0, k  # the jump reached the tracker
    assert k["loss_declared_after_scans"] is not None and k["loss_declared_after_scans"] <= 3, k
    assert k["back_within_2m_after_scans"] is not None and k["back_within_2m_after_scans"] <= 40, k
    assert k["rmse_before_m"] < 0.5, k
    assert f["longest_gap_s"] <= 10.0, f


@pytest.mark.slow
def test_map_server_killed_and_restarted_costs_only_the_scans_in_between(sim_drive, tmp_path):
    # SIGKILL 8 s into the replay, back 25 s later: the tracker dead-reckons on what it has, asks the
    # new server again, and tracks on.
    f = _run(sim_drive, tmp_path, kill_map_server_at_s=8.0, map_server_down_s=25.0)
    assert f["events"] and "restarted" in f["events"][-1], f["events"]
    assert f["longest_gap_s"] <= 1.0, f  # a pose for every scan the tracker got, outage or not
    rec = json.loads((tmp_path / "run" / "replay.json").read_text())
    tail = [p["error_m"] for p in rec["poses"] if p.get("gt")][-40:]
    assert max(tail) < 0.5, tail  # tracking again on the new server's map
    log = (tmp_path / "run" / "logs" / "tracker.log").read_text()
    assert "asked the map server on /map/request" in log


@pytest.mark.slow
@pytest.mark.live_load
def test_two_cpu_bound_processes_beside_the_nodes(sim_drive, tmp_path):
    f = _run(sim_drive, tmp_path, cpu_hogs=2)
    assert f["rmse_translation_m"] <= 0.5, f
    assert f["longest_gap_s"] <= 10.0, f
    assert f["answered"] >= 0.6 * f["sent_scans"], f


def test_fault_timeline_jumps_the_radar_and_keeps_the_odometry_continuous(sim_drive):
    """The kidnap timeline: no scan of the skipped stretch is sent, later scans keep their place in
    time (stamp = recorded - skip) but show the place SKIP_S further on, and the odometry goes on
    from where it was without a jump."""
    from radar_lidar_loc.datasets.session import Session
    from radar_lidar_loc.ros.fault_replay import build_timeline

    session, _ = sim_drive
    with Session(session) as s:
        plain = build_timeline(s, None)
        kid = build_timeline(s, (8.0, 22.0))
    t0 = plain[0].stamp_ns
    cut, skip = t0 + 8_000_000_000, 22_000_000_000
    assert all(e.stamp_ns == e.src_ns for e in plain)
    assert [e.stamp_ns for e in kid] == sorted(e.stamp_ns for e in kid)
    radar = [e for e in kid if e.kind == "radar"]
    assert not any(cut <= e.src_ns < cut + skip for e in radar)
    after = [e for e in radar if e.src_ns >= cut + skip]
    assert after and all(e.stamp_ns == e.src_ns - skip for e in after)
    assert len(radar) == len([e for e in plain if e.kind == "radar"]) - sum(
        cut <= e.src_ns < cut + skip for e in plain if e.kind == "radar")

    def rates(events):
        odom = [e for e in events if e.kind == "odom"]
        steps = [(a.payload.inverse() @ b.payload, (b.stamp_ns - a.stamp_ns) * 1e-9) for a, b in zip(odom, odom[1:])]
        return (max(abs(u.x) / dt for u, dt in steps if dt > 0), max(abs(u.yaw) / dt for u, dt in steps if dt > 0))

    # No jump at the cut: the odometry moves no faster, and turns no faster, than the recorded drive.
    (v_kid, w_kid), (v_plain, w_plain) = rates(kid), rates(plain)
    assert v_kid <= v_plain + 1e-6 and w_kid <= w_plain + 1e-6, (v_kid, v_plain, w_kid, w_plain)
