"""Records `/radar_pose` from its own process, for the demo and the end-to-end test.

usage: python -m radar_lidar_loc.ros.pose_recorder OUT_PREFIX [--topic /radar_pose]

Writes `OUT_PREFIX.csv` (`stamp_ns,x,y,yaw,var_x,var_y,var_yaw`: header stamp, map frame, m, rad,
variances) flushed per message, until interrupted (SIGINT / SIGTERM). `rll demo` turns it into
TUM with `evaluation.tum.write_tum`.
"""

from __future__ import annotations

import argparse
import signal
import sys

import rclpy
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.node import Node

from radar_lidar_loc.ros.conversions import pose_from_msg, stamp_to_ns
from radar_lidar_loc.ros.qos import reliable_qos


class PoseRecorder(Node):
    def __init__(self, prefix: str, topic: str) -> None:
        super().__init__("pose_recorder")
        self._csv = open(f"{prefix}.csv", "w")
        self._csv.write("stamp_ns,x,y,yaw,var_x,var_y,var_yaw\n")
        self.count = 0
        self.create_subscription(PoseWithCovarianceStamped, topic, self._on_pose, reliable_qos(100))
        self.get_logger().info(f"recorder ready: recording {topic} to {prefix}.csv")

    def _on_pose(self, msg: PoseWithCovarianceStamped) -> None:
        pose, cov = pose_from_msg(msg, "map")
        ns = stamp_to_ns(msg.header.stamp)
        self._csv.write(f"{ns},{pose.x:.6f},{pose.y:.6f},{pose.yaw:.9f},{cov[0, 0]:.6g},{cov[1, 1]:.6g},{cov[2, 2]:.6g}\n")
        self._csv.flush()
        self.count += 1

    def close(self) -> None:
        self._csv.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("prefix")
    ap.add_argument("--topic", default="/radar_pose")
    args, ros_args = ap.parse_known_args(argv)
    rclpy.init(args=[sys.argv[0], *ros_args])
    node = PoseRecorder(args.prefix, args.topic)
    stop = {"flag": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__("flag", True))
    try:
        while rclpy.ok() and not stop["flag"]:
            rclpy.spin_once(node, timeout_sec=0.1)
    except KeyboardInterrupt:
        pass
    finally:
        node.get_logger().info(f"recorded {node.count} poses to {args.prefix}.csv")
        node.close()
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
