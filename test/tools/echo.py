"""Test tool: subscribe to one topic in its own process and write each message as a JSON line.

usage: echo.py TOPIC TYPE OUT.jsonl [--count N] [--timeout S] [--qos sensor|reliable|latched]
       [--until-key KEY --until-value V]

TYPE like `diagnostic_msgs/msg/DiagnosticArray`. Messages are converted with
`rosidl_runtime_py.message_to_ordereddict` when available, else a small recursive converter.
Exits 0 when --count messages arrived (or the --until condition held), 3 on timeout.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time

import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data


def to_plain(msg):
    if hasattr(msg, "get_fields_and_field_types"):
        return {k: to_plain(getattr(msg, k)) for k in msg.get_fields_and_field_types()}
    if isinstance(msg, (list, tuple)):
        return [to_plain(v) for v in msg]
    if isinstance(msg, (bytes, bytearray)):
        return list(msg)
    if hasattr(msg, "tolist"):
        return msg.tolist()
    if hasattr(msg, "typecode"):  # array.array
        return list(msg)
    return msg


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("topic")
    ap.add_argument("type")
    ap.add_argument("out")
    ap.add_argument("--count", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=30.0)
    ap.add_argument("--qos", default="reliable", choices=["sensor", "reliable", "latched"])
    ap.add_argument("--until-contains", default=None, help="stop when the JSON of a message contains this text")
    args = ap.parse_args()
    pkg, _, name = args.type.split("/")
    cls = getattr(importlib.import_module(f"{pkg}.msg"), name)
    if args.qos == "sensor":
        qos = qos_profile_sensor_data
    else:
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if args.qos == "latched" else DurabilityPolicy.VOLATILE)
    rclpy.init()
    node = rclpy.create_node("test_echo")
    got = []
    done = {"flag": False}
    with open(args.out, "w") as fh:
        def cb(msg):
            line = json.dumps(to_plain(msg))
            fh.write(line + "\n")
            fh.flush()
            got.append(1)
            if args.until_contains is not None:
                if args.until_contains in line:
                    done["flag"] = True
            elif len(got) >= args.count:
                done["flag"] = True

        node.create_subscription(cls, args.topic, cb, qos)
        deadline = time.monotonic() + args.timeout
        while rclpy.ok() and not done["flag"] and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
    node.destroy_node()
    rclpy.shutdown()
    return 0 if done["flag"] else 3


if __name__ == "__main__":
    sys.exit(main())
