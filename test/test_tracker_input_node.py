"""The tracker node in its own process: real scans counted, bad messages rejected, node alive."""

import json
import sys
import time

from conftest import OXFORD_DIR, TOOLS


def _last_tracker_status(path):
    status = None
    for line in path.read_text().splitlines():
        for st in json.loads(line)["status"]:
            if st["name"].startswith("tracker"):
                status = {kv["key"]: kv["value"] for kv in st["values"]}
                status["_message"] = st["message"]
    return status


def test_tracker_counts_good_and_rejects_bad_scans(tmp_path, ros_env, processes):
    # Every message sent must be counted. Radar odometry (the motion prior of scans without /odom;
    # none is sent here) matches each scan with the one before, so on a loaded machine the one-deep
    # radar queue would supersede some scans before they are counted: it is off here (its tests:
    # test_radar_odometry.py and the live real-data test).
    tracker = processes.python(["-m", "radar_lidar_loc.ros.tracker_node", "--ros-args",
                                "-p", "localizer.radar_odometry.enabled:=false"], ros_env)
    diag_out = tmp_path / "diag.jsonl"
    # Stop listening once the tracker has counted all 6 bad messages.
    listener = processes.python([str(TOOLS / "echo.py"), "/diagnostics", "diagnostic_msgs/msg/DiagnosticArray",
                                 str(diag_out), "--timeout", "90", "--until-contains",
                                 '"key": "scans_rejected", "value": "6"'], ros_env)
    pub = processes.python([str(TOOLS / "publish_radar.py"), str(OXFORD_DIR / "radar"), "--bad", "--rate", "6",
                            "--compressed", "2"], ros_env)
    out, _ = pub.communicate(timeout=90)
    sent = json.loads(out.strip().splitlines()[-1])
    assert sent == {"good": 11, "bad": 6, "compressed": 2}
    listener.wait(timeout=90)
    time.sleep(0.2)
    status = _last_tracker_status(diag_out)
    assert status is not None, "no diagnostics from the tracker"
    assert status["scans_received"] == "13", status  # 11 Image + 2 CompressedImage
    assert status["scans_rejected"] == "6", status
    assert tracker.poll() is None, "tracker died"
    tracker.terminate()
    log, _ = tracker.communicate(timeout=20)
    for needle in ("encoding 'rgb8'", "went backwards", "zero size", "truncated"):
        assert needle in log, f"no log line naming '{needle}':\n{log}"


def test_tracker_refuses_bad_parameter_at_start(ros_env, processes):
    p = processes.python(["-m", "radar_lidar_loc.ros.tracker_node", "--ros-args", "-p", "radar.layout:=velodyne"],
                         ros_env)
    out, _ = p.communicate(timeout=60)
    assert p.returncode == 1
    assert "radar layout 'velodyne' is unknown" in out
    assert sys.executable


def test_map_requests_ask_ahead_retry_and_stop_once_covered():
    """The tracker's /map/request points: none while the window holds the match's disc plus the
    margin; ahead of the vehicle along its velocity when it does not; repeated only after retry_s;
    `waiting_s` counts from when the map stopped covering the disc itself."""
    import math

    import numpy as np

    from radar_lidar_loc.geometry import Pose2
    from radar_lidar_loc.tracking.map_requests import MapRequestConfig, MapRequester
    from radar_lidar_loc.tracking.occupancy_window import OccupancyGridMap

    grid = OccupancyGridMap(np.zeros((1200, 1200), np.int8), 0.0, 0.0, 0.25)  # 300 m square from (0, 0)
    assert grid.covers(150.0, 150.0, 150.0) and not grid.covers(150.0, 150.0, 150.1)
    assert not grid.covers(20.0, 150.0, 62.0)
    req = MapRequester(MapRequestConfig(margin_m=30.0, lookahead_s=3.0, retry_s=1.0), need_radius_m=62.0)
    assert req.request(0.0, None, None) is None  # nowhere needed yet
    assert req.request(0.0, grid, Pose2(150.0, 150.0, 0.0), (10.0, 0.0, 0.0)) is None  # covered with margin
    # 70 m from the centre, heading +y at 10 m/s: outside the margin but the disc is still there.
    centre = req.request(10.0, grid, Pose2(150.0, 220.0, math.pi / 2), (10.0, 0.0, 0.0))
    assert centre == (150.0 + 30.0 * math.cos(math.pi / 2), 220.0 + 30.0)  # 30 m ahead (look-ahead capped)
    assert req.waiting_s(10.0) == 0.0 and req.requests == 1
    assert req.request(10.5, grid, Pose2(150.0, 225.0, math.pi / 2), (10.0, 0.0, 0.0)) is None  # retry_s
    # No map at all (a map server that is down): asked again after retry_s, and the wait is counted.
    assert req.request(11.0, None, Pose2(150.0, 240.0, math.pi / 2)) == (150.0, 240.0)
    assert req.request(11.5, None, Pose2(150.0, 245.0, math.pi / 2)) is None
    assert req.request(12.1, None, Pose2(150.0, 250.0, math.pi / 2)) == (150.0, 250.0)
    assert abs(req.waiting_s(12.1) - 1.1) < 1e-9 and req.requests == 3
    new = OccupancyGridMap(np.zeros((1200, 1200), np.int8), 0.0, 100.0, 0.25)
    assert req.request(12.5, new, Pose2(150.0, 250.0, math.pi / 2)) is None and req.waiting_s(12.5) == 0.0


def test_tracker_with_map_dir_lives_on_a_garbage_tile_and_names_it(sim_drive, tmp_path, ros_env, monkeypatch, capfd):
    """The tracker reading a map store (`map_dir`) whose tile under the drive is garbage: every scan
    is still tracked (the tile is unknown area), the log names the file once, /diagnostics says
    ERROR with the tile; the node's callbacks never raise."""
    import math
    import shutil

    import numpy as np
    import rclpy

    from radar_lidar_loc.datasets.session import Session
    from radar_lidar_loc.mapping.store import MapStore
    from radar_lidar_loc.ros.conversions import ns_to_stamp
    from radar_lidar_loc.ros.diagnostics import DiagnosticsReporter
    from radar_lidar_loc.ros.tracker_node import TrackerNode

    session_dir, map_src = sim_drive
    mdir = tmp_path / "map"
    shutil.copytree(map_src, mdir)
    with Session(session_dir) as session:
        frames = [session[i] for i in range(6)]
    store = MapStore(mdir)
    start = frames[0].gt
    tile = store.tile_path(next(t for t in store.tile_ids if _tile_holds(store, t, start.x, start.y)))
    tile.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "RLL_TORCH_THREADS"):
        monkeypatch.setenv(key, ros_env[key])
    ext = session.info.base_to_radar
    rclpy.init(args=["--ros-args", "-p", f"map_dir:={mdir}", "-p", f"base_to_radar_x:={ext.x}",
                     "-p", f"base_to_radar_y:={ext.y}", "-p", f"base_to_radar_yaw:={ext.yaw}"])
    tn = None
    try:
        tn = TrackerNode()
        tn.localizer.set_initial_pose(start, np.diag([0.25, 0.25, math.radians(1.0) ** 2]))
        capfd.readouterr()
        for f in frames:
            tn._track(f.stamp_ns, f.scan, ns_to_stamp(f.stamp_ns))
        assert tn.diag.counters["scans_tracked"] == len(frames)
        assert tn.diag.counters.get("scans_failed", 0) == 0
        assert tn.diag.level == DiagnosticsReporter.ERROR and "unreadable map tile" in tn.diag.message
        assert tn.diag.values["bad_tiles"] == tile.stem
        err = capfd.readouterr().err
        assert err.count(str(tile)) == 1, err  # named once, with what to do
        assert "rebuild the map" in err and "unknown area" in err
    finally:
        if tn is not None:
            tn.node.destroy_node()
        rclpy.shutdown()


def _tile_holds(store, tid: str, x: float, y: float) -> bool:
    i, j = (int(v) for v in tid[1:].split("_y"))
    size = store.grid.tile_size_m
    return i * size <= x < (i + 1) * size and j * size <= y < (j + 1) * size
