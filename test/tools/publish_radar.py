"""Test tool: publish real Oxford scans on /radar/polar, plus a set of bad messages.

usage: publish_radar.py SCAN_DIR [--bad] [--rate HZ] [--compressed N]

Waits for a subscriber, publishes every PNG in SCAN_DIR (Image, Oxford layout) and, with --bad,
one message of each kind of fault the tracker must reject; the first N scans also go out as
CompressedImage PNG with --compressed. Prints a JSON summary of what it sent.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import rclpy
from sensor_msgs.msg import CompressedImage, Image

from radar_lidar_loc.radar import PolarScan
from radar_lidar_loc.ros.conversions import image_msg_from_scan, ns_to_stamp
from radar_lidar_loc.ros.qos import reliable_qos


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("scan_dir")
    ap.add_argument("--bad", action="store_true")
    ap.add_argument("--rate", type=float, default=4.0)
    ap.add_argument("--compressed", type=int, default=0)
    args = ap.parse_args()
    rclpy.init()
    node = rclpy.create_node("test_radar_publisher")
    pub = node.create_publisher(Image, "/radar/polar", reliable_qos(10))
    cpub = node.create_publisher(CompressedImage, "/radar/polar/compressed", reliable_qos(10))
    deadline = time.monotonic() + 30
    while (pub.get_subscription_count() == 0 or (args.compressed and cpub.get_subscription_count() == 0)) \
            and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.1)
    time.sleep(0.5)
    sent = {"good": 0, "bad": 0, "compressed": 0}
    paths = sorted(Path(args.scan_dir).glob("*.png"))
    last = None
    for i, p in enumerate(paths):
        scan = PolarScan.from_oxford_png(p)
        msg = image_msg_from_scan(scan)
        pub.publish(msg)
        last = msg
        sent["good"] += 1
        if i < args.compressed:
            c = CompressedImage()
            c.header = msg.header
            c.header.stamp = ns_to_stamp(scan.stamp_us * 1000 + 1000)  # just after the Image of the same scan
            c.format = "mono8; png compressed"
            c.data = p.read_bytes()
            cpub.publish(c)
            sent["compressed"] += 1
        time.sleep(1.0 / args.rate)
    if args.bad and last is not None:
        base_ns = (last.header.stamp.sec * 10**9 + last.header.stamp.nanosec)

        def variant(**changes) -> Image:
            m = Image()
            m.header.frame_id = "radar"
            m.header.stamp = ns_to_stamp(changes.pop("stamp_ns", base_ns + 10**9))
            m.height, m.width, m.step, m.encoding = last.height, last.width, last.step, last.encoding
            m.data = bytes(last.data)
            for k, v in changes.items():
                setattr(m, k, v)
            return m

        bad = [
            variant(encoding="rgb8"),                                   # wrong encoding
            variant(width=last.width - 11, step=last.step - 11,
                    data=bytes(last.height * (last.width - 11))),        # width does not fit (encoder garbage)
            variant(data=bytes(last.data)[: len(last.data) // 2]),        # truncated
            variant(height=0, width=0, step=0, data=b""),                 # zero size
            variant(width=5, step=5, data=bytes(5 * last.height)),        # too narrow for Oxford layout
            variant(stamp_ns=base_ns - 200_000_000),                      # stamp backwards by 0.2 s
        ]
        for m in bad:
            pub.publish(m)
            sent["bad"] += 1
            time.sleep(1.0 / args.rate)
    time.sleep(1.0)
    print(json.dumps(sent), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
