"""A node process's `main()`: `run_node` (init, spin, clean shutdown, one-line fatal errors)."""

from __future__ import annotations

import ctypes
import sys
from collections.abc import Callable

import rclpy
from rclpy.node import Node

from radar_lidar_loc.errors import RllError


def return_large_buffers_to_the_os(threshold_bytes: int = 1 << 20) -> None:
    """Keep allocations of `threshold_bytes` and more out of the heap (glibc `mallopt`).

    glibc raises its mmap threshold after large frees (up to 32 MB), so the 1.5-6 MB buffers of
    every radar scan end up on the heap and fragment it: in a 30 minute soak the global
    localizer's resident memory crept up 6.7 %. A fixed threshold keeps them mmapped, returned to
    the system when freed. No-op where glibc is not the C library.
    """
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-3, int(threshold_bytes))  # M_MMAP_THRESHOLD; setting it stops the adjustment
    except (OSError, AttributeError):
        pass


def run_node(make_node: Callable[[], Node], argv: list[str] | None = None) -> int:
    """rclpy boilerplate for `main()`: init, build the node, spin, shut down cleanly.

    A configuration or start-up `RllError` is printed as one line and the process exits 1.
    """
    return_large_buffers_to_the_os()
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
