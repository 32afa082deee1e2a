"""A node process's `main()`: `run_node` (init, spin, clean shutdown, one-line fatal errors)."""

from __future__ import annotations

import sys
from collections.abc import Callable

import rclpy
from rclpy.node import Node

from radar_lidar_loc.errors import RllError
from radar_lidar_loc.heap import keep_freed_memory


def run_node(make_node: Callable[[], Node], argv: list[str] | None = None) -> int:
    """rclpy boilerplate for `main()`: init, build the node, spin, shut down cleanly.

    A configuration or start-up `RllError` is printed as one line and the process exits 1.
    """
    keep_freed_memory()  # before the first scan's buffers (heap.py: why, and the soak's memory)
    rclpy.init(args=argv if argv is not None else sys.argv)
    node = None
    try:
        node = make_node()
        rclpy.spin(node)
    except RllError as exc:
        print(f"[radar_lidar_loc] fatal: {exc}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0
