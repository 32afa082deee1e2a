"""End-to-end node latency: a radar message published -> the tracker's `/radar_pose` for it
received, across processes (the tracker in its own process, publisher and receiver in this one).

Uses the demo's cached urban drive when present (`rll demo` makes it), else simulates a short one.
The tracker gets its map from `map_dir` and its initial pose on `/initialpose` (the ground truth
at the first scan), so the numbers are tracking latency, not global localization.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _data(tmp: Path) -> tuple[Path, Path]:
    from radar_lidar_loc.cli import main as rll

    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "radar_lidar_loc" / "demo"
    for d in sorted(cache.glob("urban-*")):
        if (d / "map" / "map.yaml").is_file() and (d / "sim" / "query_session" / "session.yaml").is_file():
            return d / "sim" / "query_session", d / "map"
    rll(["simulate", "--world", "urban", "--seed", "1004", "--length-m", "120", "--out", str(tmp / "sim")])
    rll(["build-map", str(tmp / "sim" / "map_session"), "--out", str(tmp / "map")])
    return tmp / "sim" / "query_session", tmp / "map"


def _measure(frames: list) -> tuple[dict[int, float], dict[int, float]]:
    """Publish the scans at 4 Hz after an initial pose: (publish times, /radar_pose arrival times)."""
    import numpy as np
    import rclpy
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from sensor_msgs.msg import Image

    from radar_lidar_loc.geometry import Pose2
    from radar_lidar_loc.ros.conversions import image_msg_from_scan, ns_to_stamp, pose_to_msg, stamp_to_ns
    from radar_lidar_loc.ros.qos import reliable_qos

    rclpy.init()
    node = rclpy.create_node("bench_node_latency")
    radar_pub = node.create_publisher(Image, "/radar/polar", reliable_qos(5))
    init_pub = node.create_publisher(PoseWithCovarianceStamped, "/initialpose", reliable_qos(5))
    sent: dict[int, float] = {}
    got: dict[int, float] = {}
    node.create_subscription(PoseWithCovarianceStamped, "/radar_pose",
                             lambda m: got.setdefault(stamp_to_ns(m.header.stamp), time.perf_counter()),
                             reliable_qos(50))

    def spin_for(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.02)

    try:
        deadline = time.monotonic() + 90
        while (radar_pub.get_subscription_count() == 0 or init_pub.get_subscription_count() == 0) \
                and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
        spin_for(1.0)
        first = frames[0]
        init_pub.publish(pose_to_msg(first.gt or Pose2(), np.diag([0.25, 0.25, 0.001]), ns_to_stamp(first.stamp_ns)))
        spin_for(1.0)
        for f in frames:
            msg = image_msg_from_scan(f.scan, stamp_ns=f.stamp_ns)
            sent[f.stamp_ns] = time.perf_counter()
            radar_pub.publish(msg)
            spin_for(0.25)  # the radar's 4 Hz
        end = time.monotonic() + 3.0
        while time.monotonic() < end and len(got) < len(sent):
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        node.destroy_node()
        rclpy.shutdown()
    return sent, got


def register(bench, timeit) -> None:
    @bench("node_latency")
    def bench_node_latency() -> dict:
        import numpy as np

        from radar_lidar_loc.datasets.session import Session
        from radar_lidar_loc.ros.launching import ros_environment, ros_variables

        with tempfile.TemporaryDirectory() as tmpd:
            query, map_dir = _data(Path(tmpd))
            session = Session(query)
            ext = session.info.base_to_radar
            frames = [f for _, f in zip(range(60), session.radar_frames(), strict=False)]
            env = ros_environment()
            proc = subprocess.Popen([sys.executable, "-m", "radar_lidar_loc.ros.tracker_node", "--ros-args",
                                     "-p", f"map_dir:={map_dir}", "-p", f"base_to_radar_x:={ext.x}",
                                     "-p", f"base_to_radar_y:={ext.y}", "-p", f"base_to_radar_yaw:={ext.yaw}"],
                                    env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            try:
                with ros_variables(env):
                    sent, got = _measure(frames)
            finally:
                proc.terminate()
                proc.wait(timeout=20)
        lat = [(got[s] - sent[s]) * 1e3 for s in sent if s in got]
        if not lat:
            return {"radar message -> /radar_pose": {"error": "no /radar_pose received"}}
        return {"radar message -> /radar_pose (across processes)": {
            "median_ms": float(np.median(lat)), "p95_ms": float(np.percentile(lat, 95)), "n": len(lat)},
            "scans answered": f"{len(lat)} of {len(sent)}"}
