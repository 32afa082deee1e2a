"""`make bench` group "node_latency": a radar message published -> the tracker's `/radar_pose` for
it received, across processes (the tracker in its own process on one torch thread, as
`ros.launching` starts every node; publisher and receiver in this one), and the resident memory
of the tracker and the global localizer processes.

First the transport alone: a node that only decodes each scan and answers (`echo_node.py`).
Then the bench drive (`drive_data`) is published at the radar's 4 Hz after an initial pose on
`/initialpose` (the ground truth at the first scan), so the numbers are tracking latency, not
global localization: with the tracker reading the map store itself (`map_dir`), once with `/odom`
(the drive's wheel odometry, stamped as the scan, sent just before it) and once without (the
tracker predicts with radar odometry); then as the shipped configuration runs it, its map windows
from a `map_server` process on `/map/local`, with `/odom`, on a quiet CPU and beside one CPU-bound
process (as a robot's other work). Memory: VmRSS at the end of each quiet run and the peak
(VmHWM). The global localizer is then started on the same map and sent scans until it answers;
its memory is read after the answer. Every process is started and stopped through
`ros.launching.ProcessGroup` (logs in a temporary directory).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

SCANS = 60


def _measure(frames: list, with_odom: bool, initial_pose: bool = True) -> tuple[dict[int, float], dict[int, float]]:
    """Publish the scans at 4 Hz after an initial pose (when `initial_pose`): (publish times,
    /radar_pose arrival times)."""
    import numpy as np
    import rclpy
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import Image

    from radar_lidar_loc.geometry import Pose2
    from radar_lidar_loc.ros.conversions import image_msg_from_scan, ns_to_stamp, pose_to_msg, stamp_to_ns
    from radar_lidar_loc.ros.qos import reliable_qos

    rclpy.init()
    node = rclpy.create_node("bench_node_latency")
    radar_pub = node.create_publisher(Image, "/radar/polar", reliable_qos(5))
    odom_pub = node.create_publisher(Odometry, "/odom", reliable_qos(50))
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

    def odom_msg(f) -> Odometry:
        m = Odometry()
        m.header.stamp = ns_to_stamp(f.stamp_ns)
        m.header.frame_id, m.child_frame_id = "odom", "base_link"
        p = m.pose.pose
        p.position.x, p.position.y = f.odom.x, f.odom.y
        p.orientation.z, p.orientation.w = float(np.sin(f.odom.yaw / 2)), float(np.cos(f.odom.yaw / 2))
        return m

    try:
        deadline = time.monotonic() + 90
        while (radar_pub.get_subscription_count() == 0
               or (initial_pose and init_pub.get_subscription_count() == 0)
               or (with_odom and odom_pub.get_subscription_count() == 0)) and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
        spin_for(1.0)
        if initial_pose:
            first = frames[0]
            init_pub.publish(pose_to_msg(first.gt or Pose2(), np.diag([0.25, 0.25, 0.001]),
                                         ns_to_stamp(first.stamp_ns)))
            spin_for(1.0)
        for f in frames:
            msg = image_msg_from_scan(f.scan, stamp_ns=f.stamp_ns)
            if with_odom:
                odom_pub.publish(odom_msg(f))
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


def _global_localizer_memory(group, frames: list, map_dir) -> dict:
    """Start the global localizer on `map_dir` in `group`, send scans until it answers -> its memory."""
    import rclpy
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from sensor_msgs.msg import Image

    from benches.drive_data import resident_mb
    from radar_lidar_loc.ros.conversions import image_msg_from_scan
    from radar_lidar_loc.ros.qos import reliable_qos

    proc = group.start_module("global_localizer", "radar_lidar_loc.ros.global_localizer_node",
                              ["--ros-args", "-p", f"map_dir:={map_dir}"])
    rclpy.init()
    node = rclpy.create_node("bench_global_memory")
    try:
        pub = node.create_publisher(Image, "/radar/polar", reliable_qos(5))
        got: list = []
        node.create_subscription(PoseWithCovarianceStamped, "/global_localization/pose", got.append, reliable_qos(5))
        deadline = time.monotonic() + 120
        k = 0
        while not got and time.monotonic() < deadline:
            if pub.get_subscription_count() > 0:
                pub.publish(image_msg_from_scan(frames[k % len(frames)].scan, stamp_ns=frames[k % len(frames)].stamp_ns))
                k += 1
            end = time.monotonic() + 0.5
            while time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.05)
        rss, peak = resident_mb(proc.pid)
    finally:
        node.destroy_node()
        rclpy.shutdown()
        group.interrupt("global_localizer", timeout_s=20)
    return {"resident_mb": round(rss), "peak_mb": round(peak), "answered": bool(got)}


def _latency(sent: dict[int, float], got: dict[int, float]) -> dict | None:
    import numpy as np

    lat = [(got[s] - sent[s]) * 1e3 for s in sent if s in got]
    if not lat:
        return None
    return {"median_ms": float(np.median(lat)), "p95_ms": float(np.percentile(lat, 95)), "n": len(lat),
            "answered": f"{len(lat)} of {len(sent)}"}


def register(bench, timeit) -> None:
    @bench("node_latency")
    def bench_node_latency() -> dict:
        from benches.drive_data import bench_drive, resident_mb
        from radar_lidar_loc.datasets.session import Session
        from radar_lidar_loc.ros.launching import READY_LOGS, ProcessGroup, ros_environment, ros_variables

        query, map_dir = bench_drive()
        session = Session(query)
        ext = session.info.base_to_radar
        frames = [f for _, f in zip(range(SCANS), session.radar_frames(), strict=False)]
        env = ros_environment()
        tracker_args = ["--ros-args", "-p", f"base_to_radar_x:={ext.x}", "-p", f"base_to_radar_y:={ext.y}",
                        "-p", f"base_to_radar_yaw:={ext.yaw}"]
        out: dict = {}
        with tempfile.TemporaryDirectory(prefix="rll-bench-nodes-") as logs:
            group = ProcessGroup(Path(logs), env)
            # The transport alone: a node that decodes each scan and answers at once (echo_node.py).
            group.start("echo", [sys.executable, str(Path(__file__).with_name("echo_node.py"))])
            try:
                with ros_variables(env):
                    sent, got = _measure(frames[:20], with_odom=False, initial_pose=False)
            finally:
                group.interrupt("echo", timeout_s=20)
            if (r := _latency(sent, got)) is not None:
                out["radar message -> answer of a decode-only node (transport)"] = r
            # The tracker reading the map store itself (map_dir), then as the shipped configuration
            # runs it: windows from map_server on /map/local, on a quiet CPU and beside a busy one.
            cases = [("with /odom", True, False, 0), ("without /odom", False, False, 0),
                     ("with /odom, map from map_server (the default)", True, True, 0),
                     ("with /odom, map from map_server, beside one CPU-bound process", True, True, 1)]
            for label, with_odom, from_server, hogs in cases:
                args = list(tracker_args)
                if from_server:
                    group.start_module("map_server", "radar_lidar_loc.ros.map_server_node",
                                       ["--ros-args", "-p", f"map_dir:={map_dir}"])
                    group.wait_for_log("map_server", READY_LOGS["map_server"], 60)
                else:
                    args += ["-p", f"map_dir:={map_dir}"]
                for k in range(hogs):
                    group.start(f"cpu_hog{k}", [sys.executable, "-c", "while True: pass"])
                proc = group.start_module("tracker", "radar_lidar_loc.ros.tracker_node", args)
                try:
                    with ros_variables(env):
                        sent, got = _measure(frames, with_odom)
                    rss, peak = resident_mb(proc.pid)
                finally:
                    for name in ["tracker", *(f"cpu_hog{k}" for k in range(hogs))] + (["map_server"] if from_server else []):
                        group.interrupt(name, timeout_s=20)
                r = _latency(sent, got)
                out[f"radar message -> /radar_pose, {label}"] = r if r is not None else {"error": "no /radar_pose received"}
                if r is not None and not hogs:
                    out[f"tracker resident memory, {label}"] = {"resident_mb": round(rss), "peak_mb": round(peak)}
            with ros_variables(env):
                out["global_localizer resident memory"] = _global_localizer_memory(group, frames, map_dir)
            group.stop()
        return out
