"""What a node tells people: `/diagnostics` (`DiagnosticsReporter`) and throttled log lines
(`ThrottledLog`)."""

from __future__ import annotations

import math
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from radar_lidar_loc.ros.qos import reliable_qos


class ThrottledLog:
    """At most one log line per key per `period_s`; says how many were suppressed meanwhile."""

    def __init__(self, node: Node, period_s: float = 5.0) -> None:
        self._node = node
        self._period = period_s
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def _emit(self, level: str, key: str, message: str) -> str | None:
        """The text to log now, or None while this key is throttled."""
        now = time.monotonic()
        key = f"{level}:{key}"
        if now - self._last.get(key, -math.inf) < self._period:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return None
        n = self._suppressed.pop(key, 0)
        suffix = f" ({n} similar suppressed)" if n else ""
        self._last[key] = now
        return message + suffix

    # One logger call site per level: rclpy refuses to change a call site's severity.
    def info(self, key: str, message: str) -> None:
        if (text := self._emit("info", key, message)) is not None:
            self._node.get_logger().info(text)

    def warn(self, key: str, message: str) -> None:
        if (text := self._emit("warning", key, message)) is not None:
            self._node.get_logger().warning(text)

    def error(self, key: str, message: str) -> None:
        if (text := self._emit("error", key, message)) is not None:
            self._node.get_logger().error(text)


class DiagnosticsReporter:
    """Counters and values of one node, published on `/diagnostics` at `rate_hz`.

    `level` follows diagnostic_msgs: OK, WARN, ERROR; `message` is a plain-language status
    ("waiting for map", "tracking").
    """

    OK = DiagnosticStatus.OK
    WARN = DiagnosticStatus.WARN
    ERROR = DiagnosticStatus.ERROR

    def __init__(self, node: Node, name: str, rate_hz: float = 1.0) -> None:
        self._node = node
        self._name = name
        self._pub = node.create_publisher(DiagnosticArray, "/diagnostics", reliable_qos(10))
        self.counters: dict[str, int] = {}
        self.values: dict[str, Any] = {}
        self.level = DiagnosticStatus.OK
        self.message = "starting"
        self._timer = node.create_timer(1.0 / rate_hz, self.publish)

    def count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def set(self, key: str, value: Any) -> None:
        self.values[key] = value

    def status(self, level: int, message: str) -> None:
        """Set the status; a change is published at once (a loss is seen when it happens, not up to
        a period later)."""
        changed = (level, message) != (self.level, self.message)
        self.level = level
        self.message = message
        if changed:
            self.publish()

    def publish(self) -> None:
        st = DiagnosticStatus()
        st.level = self.level  # diagnostic_msgs levels are single bytes (OK = b"\x00")
        st.name = f"{self._node.get_name()}: {self._name}"
        st.message = self.message
        st.hardware_id = self._node.get_fully_qualified_name()
        items = {**{k: str(v) for k, v in self.counters.items()}, **{k: _fmt(v) for k, v in self.values.items()}}
        st.values = [KeyValue(key=k, value=v) for k, v in sorted(items.items())]
        arr = DiagnosticArray()
        arr.header.stamp = self._node.get_clock().now().to_msg()
        arr.status = [st]
        self._pub.publish(arr)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)
