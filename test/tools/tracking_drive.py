"""Test tool: drive a synthetic world through the tracker node from its own process.

usage: tracking_drive.py OUT.json [--scans N] [--world-seed S] [--timeout S]

Publishes `/map/local` (an OccupancyGrid of the synthetic world of test/tracking_fixtures.py),
three bad `/initialpose` messages (wrong frame, NaN, negative variance), then a good one near the
truth, then radar scans (`/radar/polar`, Oxford layout) and `/odom` of a straight drive, one scan
every 0.3 s. Writes what it sent (truth per stamp) to OUT.json; the test receives `/radar_pose`
in a third process and compares.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import OccupancyGrid, Odometry

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tracking_fixtures import RES, make_world, radar_scan  # noqa: E402

from radar_lidar_loc.geometry import Pose2, yaw_to_quaternion  # noqa: E402
from radar_lidar_loc.ros.conversions import image_msg_from_scan, ns_to_stamp, pose_to_msg  # noqa: E402
from radar_lidar_loc.ros.qos import latched_qos, reliable_qos  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--scans", type=int, default=16)
    ap.add_argument("--world-seed", type=int, default=5)
    args = ap.parse_args()
    rclpy.init()
    node = rclpy.create_node("tracking_drive")
    world = make_world(args.world_seed)
    map_pub = node.create_publisher(OccupancyGrid, "/map/local", latched_qos())
    init_pub = node.create_publisher(PoseWithCovarianceStamped, "/initialpose", reliable_qos(5))
    from sensor_msgs.msg import Image

    radar_pub = node.create_publisher(Image, "/radar/polar", reliable_qos(5))
    odom_pub = node.create_publisher(Odometry, "/odom", reliable_qos(20))
    # The world raster is world[ix, iy] at (ix * RES, iy * RES): an OccupancyGrid has +x along
    # columns, so its data is the transpose; cell centres at origin + (j + 0.5) res.
    grid = OccupancyGrid()
    grid.header.frame_id = "map"
    grid.info.resolution = RES
    grid.info.width = world.shape[0]
    grid.info.height = world.shape[1]
    grid.info.origin.position.x = -0.5 * RES
    grid.info.origin.position.y = -0.5 * RES
    grid.info.origin.orientation.w = 1.0
    grid.data = (np.clip(world.T, 0, 1) * 100).astype(np.int8).reshape(-1).tolist()
    t_end = time.time() + 60
    while (map_pub.get_subscription_count() == 0 or radar_pub.get_subscription_count() == 0
           or init_pub.get_subscription_count() == 0) and time.time() < t_end:
        rclpy.spin_once(node, timeout_sec=0.1)
    map_pub.publish(grid)
    start = Pose2(200.0, 300.0, 0.0)
    t0_ns = 1_700_000_000 * 10**9
    stamp = ns_to_stamp(t0_ns)
    bad = []
    m = pose_to_msg(start, np.diag([1.0, 1.0, 0.01]), stamp, "odom")  # wrong frame
    bad.append(m)
    m = pose_to_msg(start, np.diag([1.0, 1.0, 0.01]), stamp, "map")
    m.pose.pose.position.x = float("nan")
    bad.append(m)
    m = pose_to_msg(start, np.diag([1.0, -1.0, 0.01]), stamp, "map")  # negative variance
    bad.append(m)
    for m in bad:
        init_pub.publish(m)
        time.sleep(0.2)
    init_pub.publish(pose_to_msg(start @ Pose2(0.8, -0.6, math.radians(1.0)), np.diag([1.0, 1.0, 0.001]), stamp, "map"))
    time.sleep(1.0)
    rng = np.random.default_rng(0)
    truth = []
    pose = start
    for i in range(args.scans):
        t_ns = t0_ns + i * 250_000_000
        scan = radar_scan(world, pose, t_ns // 1000, rng)
        o = Odometry()
        o.header.frame_id = "odom"
        o.child_frame_id = "base_link"
        o.header.stamp = ns_to_stamp(t_ns)
        odo = Pose2(pose.x - start.x, pose.y - start.y, pose.yaw)  # odometry = truth, origin at the start
        o.pose.pose.position.x, o.pose.pose.position.y = odo.x * 1.02, odo.y
        q = yaw_to_quaternion(odo.yaw)
        o.pose.pose.orientation.x, o.pose.pose.orientation.y, o.pose.pose.orientation.z, o.pose.pose.orientation.w = q
        odom_pub.publish(o)
        time.sleep(0.05)
        radar_pub.publish(image_msg_from_scan(scan, "radar", t_ns))
        truth.append({"stamp_ns": t_ns, "x": pose.x, "y": pose.y, "yaw": pose.yaw})
        pose = pose @ Pose2(2.0, 0.0, 0.003)
        time.sleep(0.3)
    Path(args.out).write_text(json.dumps({"truth": truth, "bad_initialposes": len(bad)}))
    time.sleep(1.0)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
