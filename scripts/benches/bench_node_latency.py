"""`make bench` group "node_latency": a radar message published -> the tracker's `/radar_pose` for
it received, across processes (the tracker in its own process on one torch thread, as
`ros.launching` starts every node; publisher and receiver in this one), and the resident memory
of the tracker and the global localizer processes.

First the transport alone: a node that only decodes each scan and answers (`echo_node.py`).
Then the bench drive (`drive_data`) is published at the radar's 4 Hz after an initial pose on
`/initialpose` (the ground truth at the first scan), so the numbers are tracking latency, not
global localization: once with `/odom` (the drive's wheel odometry, stamped as the scan, sent just
before it) and once without (the tracker predicts with radar odometry). Memory: VmRSS at the end
of each run and the peak (VmHWM). The global localizer is then started on the same map and sent
scans until it answers; its memory is read after the answer.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

SCANS = 60


def _stop(proc: subprocess.Popen) -> None:
    """SIGTERM a node process; SIGKILL it when it has not exited 20 s later (a node that hangs in
    its DDS teardown must not fail the whole bench)."""
    proc.terminate()
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=20)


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


def _global_localizer_memory(frames: list, map_dir, env) -> dict:
    """Start the global localizer on `map_dir`, send scans until it answers -> its memory."""
    import rclpy
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from sensor_msgs.msg import Image

    from benches.drive_data import resident_mb
    from radar_lidar_loc.ros.conversions import image_msg_from_scan
    from radar_lidar_loc.ros.qos import reliable_qos

    proc = subprocess.Popen([sys.executable, "-m", "radar_lidar_loc.ros.global_localizer_node", "--ros-args",
                             "-p", f"map_dir:={map_dir}"], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    answered = False
    try:
        rclpy.init()
        node = rclpy.create_node("bench_global_memory")
        pub = node.create_publisher(Image, "/radar/polar", reliable_qos(5))
        got = []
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
        answered = bool(got)
        rss, peak = resident_mb(proc.pid)
        node.destroy_node()
        rclpy.shutdown()
    finally:
        _stop(proc)
    return {"resident_mb": round(rss), "peak_mb": round(peak), "answered": answered}


def register(bench, timeit) -> None:
    @bench("node_latency")
    def bench_node_latency() -> dict:
        import numpy as np

        from benches.drive_data import bench_drive, resident_mb
        from radar_lidar_loc.datasets.session import Session
        from radar_lidar_loc.ros.launching import ros_environment, ros_variables

        query, map_dir = bench_drive()
        session = Session(query)
        ext = session.info.base_to_radar
        frames = [f for _, f in zip(range(SCANS), session.radar_frames(), strict=False)]
        env = ros_environment()
        out: dict = {}
        # The transport alone: a node that decodes each scan and answers at once (echo_node.py).
        echo = subprocess.Popen([sys.executable, str(Path(__file__).with_name("echo_node.py"))], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            with ros_variables(env):
                sent, got = _measure(frames[:20], with_odom=False, initial_pose=False)
        finally:
            _stop(echo)
        lat = [(got[s] - sent[s]) * 1e3 for s in sent if s in got]
        if lat:
            out["radar message -> answer of a decode-only node (transport)"] = {
                "median_ms": float(np.median(lat)), "p95_ms": float(np.percentile(lat, 95)), "n": len(lat),
                "answered": f"{len(lat)} of {len(sent)}"}
        for with_odom in (True, False):
            label = "with /odom" if with_odom else "without /odom"
            proc = subprocess.Popen([sys.executable, "-m", "radar_lidar_loc.ros.tracker_node", "--ros-args",
                                     "-p", f"map_dir:={map_dir}", "-p", f"base_to_radar_x:={ext.x}",
                                     "-p", f"base_to_radar_y:={ext.y}", "-p", f"base_to_radar_yaw:={ext.yaw}"],
                                    env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            try:
                with ros_variables(env):
                    sent, got = _measure(frames, with_odom)
                rss, peak = resident_mb(proc.pid)
            finally:
                _stop(proc)
            lat = [(got[s] - sent[s]) * 1e3 for s in sent if s in got]
            if not lat:
                out[f"radar message -> /radar_pose, {label}"] = {"error": "no /radar_pose received"}
                continue
            out[f"radar message -> /radar_pose, {label}"] = {
                "median_ms": float(np.median(lat)), "p95_ms": float(np.percentile(lat, 95)), "n": len(lat),
                "answered": f"{len(lat)} of {len(sent)}"}
            out[f"tracker resident memory, {label}"] = {"resident_mb": round(rss), "peak_mb": round(peak)}
        with ros_variables(env):
            out["global_localizer resident memory"] = _global_localizer_memory(frames, map_dir, env)
        return out
