"""Node parameters from config dataclasses: every field declared under its (dotted) name, read
back and validated by the same `load_config` the offline tools use."""

from __future__ import annotations

import dataclasses
import typing
from typing import Any, TypeVar

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from radar_lidar_loc.config import load_config

T = TypeVar("T")


def _flatten_fields(cls: type, prefix: str = "") -> list[tuple[str, Any, Any]]:
    """(dotted name, default, type) of every leaf field of a (nested) config dataclass."""
    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        t = hints[f.name]
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        if dataclasses.is_dataclass(t):
            out.extend(_flatten_fields(t, f"{prefix}{f.name}."))
        else:
            out.append((f"{prefix}{f.name}", default, t))
    return out


def declare_config(node: Node, cls: type[T]) -> T:
    """Declare every field of config dataclass `cls` as a ROS parameter (dotted names for nested
    configs), read them back and validate through `load_config`. Raises `BadInputError` naming the
    parameter on a bad value."""
    nested: dict[str, Any] = {}
    for name, default, _t in _flatten_fields(cls):
        value = default if not isinstance(default, tuple) else list(default)
        node.declare_parameter(name, value, ParameterDescriptor(dynamic_typing=True))
        got = node.get_parameter(name).value
        d = nested
        parts = name.split(".")
        for p in parts[:-1]:
            d = d.setdefault(p, {})
        d[parts[-1]] = got
    return load_config(cls, nested)
