"""How a map store is served as nav_msgs/OccupancyGrid (docs/contracts.md §4, `map_server`), in one
place for the `map_server` node (rclpy messages) and the result bags (`evaluation.result_bag`,
rosbags messages): the default window sizes, when a new `/map/local` is due, and the message.

The message follows `GridWindow`'s convention: `info.origin` is the map-frame position (m) of the
outer corner of cell (0, 0) with yaw 0, data row-major from there (+x along columns, +y along
rows), values 0..100 occupancy in percent, -1 unknown.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.mapping.store import FULL_MAP_MAX_CELLS, GridWindow

# 300 m: the tracker's matches read 62 m around the radar, plus room to drive before the next
# window. 0.25 m: the map store's own cells, so the tracker sees the same map as from map_dir.
LOCAL_WINDOW_SIZE_M = 300.0
LOCAL_WINDOW_RESOLUTION_M = 0.25
# A new /map/local once the centre moved this far from the last window's centre (m).
LOCAL_UPDATE_DISTANCE_M = 20.0
# /map: the whole map at this resolution (m per cell), coarser where it would have more than
# FULL_MAP_MAX_CELLS (2048) cells a side (`MapStore.full_map`).
FULL_MAP_RESOLUTION_M = 1.0
__all__ = ["FULL_MAP_MAX_CELLS", "FULL_MAP_RESOLUTION_M", "LOCAL_UPDATE_DISTANCE_M", "LOCAL_WINDOW_RESOLUTION_M",
           "LOCAL_WINDOW_SIZE_M", "local_window_due", "occupancy_grid_msg"]


def local_window_due(last_centre: tuple[float, float] | None, x: float, y: float, update_distance_m: float) -> bool:
    """Whether a centre (x, y) (map frame, m) needs a new `/map/local`: there is none yet, or the
    centre moved at least `update_distance_m` from the last published window's centre."""
    return last_centre is None or math.hypot(x - last_centre[0], y - last_centre[1]) >= update_distance_m


def occupancy_grid_msg(grid: GridWindow, frame_id: str, stamp_ns: int, msg_class: Callable[[str], Any],
                       int8_data: Callable[[np.ndarray], Any] = np.ascontiguousarray) -> Any:
    """`grid` as a nav_msgs/msg/OccupancyGrid (header and `info.map_load_time` = `stamp_ns`, ns).

    msg_class: message type name ("nav_msgs/msg/OccupancyGrid", ...) -> its class, whose
      constructor takes the fields as keywords: rclpy's generated classes (the node) or a rosbags
      typestore's (`typestore.types.__getitem__`).
    int8_data: the (H*W,) int8 cell values -> what the class takes for `data` (rosbags: an int8
      array; rclpy: `array.array("b", ...)`).
    """
    stamp_ns = int(stamp_ns)
    if stamp_ns < 0:
        raise BadInputError(f"grid stamp must be non-negative nanoseconds, got {stamp_ns}")
    data = np.asarray(grid.data)
    if data.dtype != np.int8 or data.ndim != 2:
        raise BadInputError(f"grid data must be a 2-D int8 array, got {data.dtype} of shape {data.shape}")

    def time() -> Any:
        return msg_class("builtin_interfaces/msg/Time")(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)

    origin = msg_class("geometry_msgs/msg/Pose")(
        position=msg_class("geometry_msgs/msg/Point")(x=float(grid.origin_x), y=float(grid.origin_y), z=0.0),
        orientation=msg_class("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0))
    info = msg_class("nav_msgs/msg/MapMetaData")(map_load_time=time(), resolution=float(grid.resolution_m),
                                                 width=grid.width, height=grid.height, origin=origin)
    header = msg_class("std_msgs/msg/Header")(stamp=time(), frame_id=frame_id)
    return msg_class("nav_msgs/msg/OccupancyGrid")(header=header, info=info, data=int8_data(data.reshape(-1)))
