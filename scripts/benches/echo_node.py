"""A node that answers each radar Image with a pose of the same stamp at once, after decoding it as
the tracker does: what `make bench` (group node_latency) subtracts from the tracker's latency to
see the cost of the transport (DDS, rclpy, decode) apart from localization."""

from __future__ import annotations

import rclpy
from geometry_msgs.msg import PoseWithCovarianceStamped
from sensor_msgs.msg import Image

from radar_lidar_loc.radar import RadarParams
from radar_lidar_loc.ros.conversions import scan_from_image_msg
from radar_lidar_loc.ros.qos import reliable_qos


def main() -> None:
    rclpy.init()
    node = rclpy.create_node("bench_echo")
    pub = node.create_publisher(PoseWithCovarianceStamped, "/radar_pose", reliable_qos(50))

    def on_image(msg: Image) -> None:
        scan_from_image_msg(msg, "oxford", RadarParams())
        out = PoseWithCovarianceStamped()
        out.header.stamp = msg.header.stamp
        pub.publish(out)

    node.create_subscription(Image, "/radar/polar", on_image, reliable_qos(5))
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:  # as ros.node_main.run_node: the DDS participant goes before the interpreter does
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


if __name__ == "__main__":
    main()
