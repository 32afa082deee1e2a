"""Datasets: the session bag format (reader/writer) and converters from real datasets.

`Session` reads any session bag (simulated or converted) as time-ordered frames; `SessionWriter`
writes one. Converters turn a dataset's own folder layout into a session bag; they are found by
name through `CONVERTERS` / `get_converter` (one small module per dataset).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from radar_lidar_loc.datasets.session import (
    SESSION_YAML,
    TOPIC_GT,
    TOPIC_LIDAR,
    TOPIC_ODOM,
    TOPIC_RADAR,
    TOPIC_TYPES,
    LidarFrame,
    RadarFrame,
    Session,
    SessionInfo,
    SessionWriter,
    pointcloud2_to_array,
)
from radar_lidar_loc.errors import BadInputError

# dataset name -> module under radar_lidar_loc.datasets exposing `convert(src, out, **options)`
CONVERTERS: dict[str, str] = {
    "oxford": "oxford",
    "mulran": "mulran",
}


def get_converter(name: str) -> Callable[..., dict]:
    """The `convert(src, out, storage=..., overwrite=...) -> summary dict` function of dataset `name`."""
    if name not in CONVERTERS:
        raise BadInputError(f"dataset '{name}' is unknown: use one of {', '.join(CONVERTERS)}")
    module = importlib.import_module(f"radar_lidar_loc.datasets.{CONVERTERS[name]}")
    return module.convert


__all__ = [
    "CONVERTERS",
    "SESSION_YAML",
    "TOPIC_GT",
    "TOPIC_LIDAR",
    "TOPIC_ODOM",
    "TOPIC_RADAR",
    "TOPIC_TYPES",
    "LidarFrame",
    "RadarFrame",
    "Session",
    "SessionInfo",
    "SessionWriter",
    "get_converter",
    "pointcloud2_to_array",
]
