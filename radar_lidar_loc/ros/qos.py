"""The QoS profiles of the nodes' topics (one definition each, so publishers and subscribers match)."""

from __future__ import annotations

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)


def sensor_qos() -> QoSProfile:
    """Sensor data: best effort, keep last 5 (also matches reliable publishers)."""
    return qos_profile_sensor_data


def latest_sensor_qos() -> QoSProfile:
    """Sensor data where only the newest message matters: best effort, keep last 1 (a slow
    subscriber gets the newest scan, never a queue of old ones)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


def reliable_qos(depth: int = 10) -> QoSProfile:
    """Reliable, volatile, keep last `depth`."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def latched_qos() -> QoSProfile:
    """Reliable + transient_local, depth 1: late subscribers get the last message (maps, poses)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


# Deep best-effort queue (matches reliable and best-effort publishers): ~5 s of 20 Hz odometry, so
# no message is dropped while a scan is being processed.
ODOM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
