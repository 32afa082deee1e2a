"""Records `/radar_pose` from its own process, for the demo and the end-to-end test.

usage: python -m radar_lidar_loc.ros.pose_recorder OUT_PREFIX [--topic /radar_pose] [--bag DIR]

Writes `OUT_PREFIX.csv` (`stamp_ns,x,y,yaw,var_x,var_y,var_yaw`: header stamp, map frame, m, rad,
variances) flushed per message, until interrupted (SIGINT / SIGTERM). `rll demo` turns it into
TUM with `evaluation.tum.write_tum`.

With `--bag DIR` it also records the tracker's live `/radar_pose`, `/radar_odom` and
`/diagnostics` (every node's) as they came, CDR bytes at their header stamps, into the rosbag2
directory DIR (mcap; `evaluation.result_bag.BagWriter`), closed when it stops; `rll demo` puts
them into its result bag (`evaluation.result_bag.read_recording`). Messages stamped 0 (published
before `/clock` ran) are left out.
"""

from __future__ import annotations

import argparse
import signal
import sys

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.serialization import serialize_message

from radar_lidar_loc.evaluation.result_bag import (
    LIVE_TOPICS,
    RESULT_TOPICS,
    TOPIC_DIAGNOSTICS,
    TOPIC_POSE,
    TOPIC_RADAR_ODOM,
    BagWriter,
)
from radar_lidar_loc.ros.conversions import pose_from_msg, stamp_to_ns
from radar_lidar_loc.ros.qos import reliable_qos


class PoseRecorder(Node):
    def __init__(self, prefix: str, topic: str, bag: str | None = None) -> None:
        super().__init__("pose_recorder")
        self._csv = open(f"{prefix}.csv", "w")
        self._csv.write("stamp_ns,x,y,yaw,var_x,var_y,var_yaw\n")
        self.count = 0
        self._bag = BagWriter(bag) if bag else None
        self.create_subscription(PoseWithCovarianceStamped, topic, self._on_pose, reliable_qos(100))
        if self._bag is not None:
            self.create_subscription(Odometry, TOPIC_RADAR_ODOM, self._recorder(TOPIC_RADAR_ODOM), reliable_qos(100))
            self.create_subscription(DiagnosticArray, TOPIC_DIAGNOSTICS, self._recorder(TOPIC_DIAGNOSTICS),
                                     reliable_qos(100))
        also = f" and {', '.join(LIVE_TOPICS)} to {bag}" if bag else ""
        self.get_logger().info(f"recorder ready: recording {topic} to {prefix}.csv{also}")

    def _recorder(self, topic: str):
        def record(msg) -> None:
            self._record(topic, msg)
        return record

    def _record(self, topic: str, msg) -> None:
        ns = stamp_to_ns(msg.header.stamp)
        if self._bag is not None and ns > 0:
            self._bag.write_raw(topic, RESULT_TOPICS[topic], ns, serialize_message(msg))

    def _on_pose(self, msg: PoseWithCovarianceStamped) -> None:
        self._record(TOPIC_POSE, msg)
        pose, cov = pose_from_msg(msg, "map")
        ns = stamp_to_ns(msg.header.stamp)
        self._csv.write(f"{ns},{pose.x:.6f},{pose.y:.6f},{pose.yaw:.9f},{cov[0, 0]:.6g},{cov[1, 1]:.6g},{cov[2, 2]:.6g}\n")
        self._csv.flush()
        self.count += 1

    def close(self) -> None:
        self._csv.close()
        if self._bag is not None:
            self._bag.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("prefix")
    ap.add_argument("--topic", default="/radar_pose")
    ap.add_argument("--bag", help="also record the live /radar_pose, /radar_odom, /diagnostics into this new bag")
    args, ros_args = ap.parse_known_args(argv)
    if args.bag and args.topic != TOPIC_POSE:
        ap.error(f"--bag records the tracker's {TOPIC_POSE}: leave --topic at its default")
    rclpy.init(args=[sys.argv[0], *ros_args])
    node = PoseRecorder(args.prefix, args.topic, args.bag)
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
