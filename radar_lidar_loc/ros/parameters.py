"""Node parameters from config dataclasses: every field declared under its (dotted) name, read
back and validated by the same `load_config` the offline tools use."""

from __future__ import annotations

from typing import Any, TypeVar

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from radar_lidar_loc.config import flatten_fields, load_config

T = TypeVar("T")


def declare_config(node: Node, cls: type[T]) -> T:
    """Declare every field of config dataclass `cls` as a ROS parameter (dotted names for nested
    configs), read them back and validate through `load_config`. Raises `BadInputError` naming the
    parameter on a bad value."""
    nested: dict[str, Any] = {}
    for name, default, _t in flatten_fields(cls):
        value = default if not isinstance(default, tuple) else list(default)
        node.declare_parameter(name, value, ParameterDescriptor(dynamic_typing=True))
        got = node.get_parameter(name).value
        d = nested
        parts = name.split(".")
        for p in parts[:-1]:
            d = d.setdefault(p, {})
        d[parts[-1]] = got
    return load_config(cls, nested)
