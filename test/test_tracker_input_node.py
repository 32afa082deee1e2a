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


def test_global_pose_is_carried_by_odometry_or_refused_when_too_old():
    """A verified global pose arrives seconds after its scan: odometry carries it to the newer scan;
    without odometry it is too old after `max_age_s`."""
    import math

    import numpy as np

    from radar_lidar_loc.geometry import Pose2
    from radar_lidar_loc.ros.tracker_node import TopicGlobalLocalizer

    def odom_at(stamp_ns):  # driving straight at 10 m/s along odom x
        return Pose2(10.0 * stamp_ns * 1e-9, 0.0, 0.0)

    carried = TopicGlobalLocalizer(2.0, odom_at, 15.0)
    carried.offer(1_000_000_000, Pose2(100.0, 50.0, math.pi / 2), np.eye(3))
    carried.scan_stamp_ns = 5_500_000_000  # 4.5 s later
    gp = carried.localize(None)
    assert gp.confident and abs(gp.pose.x - 100.0) < 1e-9 and abs(gp.pose.y - 95.0) < 1e-9  # 45 m along its heading
    assert carried.localize(None) is None and "used already" in carried.reason  # used once only, never re-checked

    blind = TopicGlobalLocalizer(2.0, lambda _stamp: None, 15.0)
    blind.offer(1_000_000_000, Pose2(100.0, 50.0, 0.0), np.eye(3))
    blind.scan_stamp_ns = 5_500_000_000
    assert blind.localize(None) is None and "odometry does not carry it" in blind.reason
    carried.offer(1_000_000_000, Pose2(100.0, 50.0, 0.0), np.eye(3))
    carried.used_stamp = None
    carried.scan_stamp_ns = 20_000_000_000  # 19 s: beyond max_carry_s
    assert carried.localize(None) is None and "19.0 s from the scan" in carried.reason

    # An answer whose place the map source does not hold yet stays unused and says where the map
    # is wanted; once the map covers it, it is handed out (carried to the newer scan).
    have_map = {"ok": False}
    waiting = TopicGlobalLocalizer(2.0, odom_at, 15.0, covers=lambda _pose: have_map["ok"])
    waiting.offer(1_000_000_000, Pose2(100.0, 50.0, 0.0), np.eye(3))
    waiting.scan_stamp_ns = 2_000_000_000
    assert waiting.localize(None) is None and waiting.wanted is not None and abs(waiting.wanted.x - 110.0) < 1e-9
    assert waiting.has_new and "waiting for the map" in waiting.reason
    have_map["ok"] = True
    waiting.scan_stamp_ns = 3_000_000_000
    gp = waiting.localize(None)
    assert gp.confident and abs(gp.pose.x - 120.0) < 1e-9 and waiting.wanted is None and not waiting.has_new


def test_odometry_velocity_is_the_body_frame_velocity_around_a_stamp():
    """`OdometryHistory.velocity`: base_link's mean velocity in its own frame over a window centred
    on a scan's stamp (what the global localizer de-skews the scan with); None beyond the odometry."""
    import math

    from radar_lidar_loc.geometry import Pose2
    from radar_lidar_loc.ros.common import ODOM_MAX_GAP_NS, OdometryHistory

    v, w, t0 = 8.0, 0.2, 1_700_000_000_000_000_000  # a circle of 40 m radius at 8 m/s
    hist = OdometryHistory(keep_ns=60 * 10**9)
    for k in range(1000):
        t = k * 0.01
        yaw = 1.0 + w * t
        hist.add(t0 + k * 10_000_000, Pose2(40.0 * math.sin(yaw), -40.0 * math.cos(yaw), yaw))
    vx, vy, wz = hist.velocity(t0 + 5_000_000_000, 0.25)
    # The chord of a 0.25 s arc: forward v * sinc, sideways v * w * dt / 2; the turn rate exactly.
    assert abs(vx - v) < 0.01 and abs(vy - v * w * 0.125) < 0.01 and abs(wz - w) < 1e-6
    assert hist.velocity(t0 + 9_990_000_000 + ODOM_MAX_GAP_NS, 0.25) is None
    assert hist.velocity(t0 - ODOM_MAX_GAP_NS, 0.25) is None


def test_odometry_lookup_interpolates_between_the_bracketing_messages():
    """The nodes' odometry lookup (`OdometryHistory`, newest-first bracket search) equals
    interpolation over the whole history, clamps just before it, extrapolates just after it,
    refuses far stamps and forgets the past on a time jump."""
    import numpy as np

    from radar_lidar_loc.geometry import Pose2, interpolate_poses
    from radar_lidar_loc.ros.common import ODOM_MAX_GAP_NS, OdometryHistory

    t0 = 1_700_000_000_000_000_000
    stamps = [t0 + k * 10_000_000 for k in range(2000)]  # 100 Hz for 20 s, a curving drive
    poses = [Pose2(0.1 * k, 0.002 * k * k / 100, (0.004 * k + 3.0) % (2 * np.pi) - np.pi) for k in range(2000)]
    hist = OdometryHistory(keep_ns=60 * 10**9)
    for s, p in zip(stamps, poses, strict=True):
        hist.add(s, p)
    rel = np.array([s - t0 for s in stamps], dtype=np.float64)
    arr = np.array([p.as_array() for p in poses])
    for q in (t0 + 3_333_333, t0 + 5_000_000_000, t0 + 19_985_000_000, stamps[1234]):
        got = hist.at(q)
        want = interpolate_poses(rel, arr, np.array([float(q - t0)]))[0]
        np.testing.assert_allclose(got.as_array(), want, atol=1e-9)
    assert hist.at(t0 - 1000).as_array().tolist() == poses[0].as_array().tolist()
    assert hist.at(stamps[-1] + 5_000_000) is not None  # extrapolated
    assert hist.due(stamps[-1] + 5_000_000) and not hist.due(stamps[-1])
    assert hist.at(stamps[-1] + ODOM_MAX_GAP_NS + 1) is None
    assert hist.at(t0 - ODOM_MAX_GAP_NS - 1) is None
    hist.add(t0, poses[0])  # older than the newest: a replay restarted
    assert len(hist) == 1 and hist.last_stamp == t0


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


def test_tracker_with_map_dir_lives_on_a_garbage_tile_and_names_it(live_drive, tmp_path, ros_env, monkeypatch, capfd):
    """The tracker reading a map store (`map_dir`) whose tile under the drive is garbage: every scan
    is still tracked (the tile is unknown area), the log names the file once, /diagnostics says
    ERROR with the tile; the node's callbacks never raise."""
    import math
    import shutil

    import numpy as np
    import rclpy

    from radar_lidar_loc.datasets.session import Session
    from radar_lidar_loc.mapping.store import MapStore
    from radar_lidar_loc.ros.common import DiagnosticsReporter, ns_to_stamp
    from radar_lidar_loc.ros.tracker_node import TrackerNode

    session_dir, map_src = live_drive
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
