"""`map_server` node (docs/contracts.md §4): serves a map store as nav_msgs/OccupancyGrid.

Publishes (reliable + transient_local, so late subscribers get the last message):
- `/map`: the whole map, max-pooled to `full_map_resolution_m` (coarser where it would exceed
  `full_map_max_cells` a side), once: from the store's cache of it at once, else built between
  the requests it serves (`FullMapJob` steps of at most 50 ms), then cached in the store. Neither
  the start nor `/map/local` waits for it, so both cost the same on a map of any size.
- `/map/local`: an axis-aligned square of `window_size_m` at `window_resolution_m` around the
  latest centre, re-published only once the centre has moved `update_distance_m` from the centre
  of the last published window.

The centre comes from `/map/request` (PointStamped, frame `map`; other frames are rejected and
counted: the tracker asks for the window it needs, around its initial or global pose and ahead of
the vehicle) or `/radar_pose` (PoseWithCovarianceStamped, frame `map`, for clients that only
publish a pose). A request holds the centre for `request_hold_s` (wall time): a lost tracker's
dead-reckoned `/radar_pose` does not take the window away from the place it asked for. Both grids follow the
OccupancyGrid convention: row-major from the origin corner (cell (0, 0) at `info.origin`, yaw 0),
+x along columns, values 0..100, -1 unknown (outside the map or an unreadable tile).

A missing or invalid map store stops the node at start with one line naming the problem (exit 1).
A tile that turns out corrupt while running is published as -1, logged with its id, counted in
`/diagnostics`, and the node keeps serving.
"""

from __future__ import annotations

import array
import math
import sys
import time
from dataclasses import dataclass

from geometry_msgs.msg import PointStamped, PoseWithCovarianceStamped
from nav_msgs.msg import OccupancyGrid
from rclpy.node import Node

from radar_lidar_loc.errors import BadInputError, RllError
from radar_lidar_loc.mapping.occupancy_grid import (
    FULL_MAP_MAX_CELLS,
    FULL_MAP_RESOLUTION_M,
    LOCAL_UPDATE_DISTANCE_M,
    LOCAL_WINDOW_RESOLUTION_M,
    LOCAL_WINDOW_SIZE_M,
    local_window_due,
    occupancy_grid_msg,
)
from radar_lidar_loc.mapping.store import FullMapJob, GridWindow, MapStore
from radar_lidar_loc.ros.conversions import message_class, pose_from_msg, stamp_to_ns
from radar_lidar_loc.ros.diagnostics import DiagnosticsReporter, ThrottledLog
from radar_lidar_loc.ros.node_main import run_node
from radar_lidar_loc.ros.parameters import declare_config
from radar_lidar_loc.ros.qos import latched_qos, reliable_qos


@dataclass
class MapServerConfig:
    """Parameters of `map_server` (config/map_server.yaml). Metres unless stated."""

    map_dir: str = ""
    # The serving defaults (why these sizes: mapping/occupancy_grid.py), shared with result bags.
    window_size_m: float = LOCAL_WINDOW_SIZE_M
    window_resolution_m: float = LOCAL_WINDOW_RESOLUTION_M
    update_distance_m: float = LOCAL_UPDATE_DISTANCE_M
    request_hold_s: float = 10.0
    full_map_resolution_m: float = FULL_MAP_RESOLUTION_M
    full_map_max_cells: int = FULL_MAP_MAX_CELLS
    cache_tiles: int = 64
    frame_id: str = "map"

    def __post_init__(self) -> None:
        if not self.map_dir:
            raise BadInputError("parameter 'map_dir' is empty: set it to a map store built by rll build-map")
        for name in ("window_size_m", "window_resolution_m", "full_map_resolution_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise BadInputError(f"parameter '{name}' must be a positive number, got {v}")
        if not (math.isfinite(self.update_distance_m) and self.update_distance_m >= 0):
            raise BadInputError(f"parameter 'update_distance_m' must be >= 0, got {self.update_distance_m}")
        if not (math.isfinite(self.request_hold_s) and self.request_hold_s >= 0):
            raise BadInputError(f"parameter 'request_hold_s' must be >= 0, got {self.request_hold_s}")
        if self.cache_tiles < 1:
            raise BadInputError(f"parameter 'cache_tiles' must be >= 1, got {self.cache_tiles}")
        if not 1 <= self.full_map_max_cells <= 8192:
            raise BadInputError(f"parameter 'full_map_max_cells' must be within 1..8192, got {self.full_map_max_cells}")
        if self.window_size_m / self.window_resolution_m > 8192:
            raise BadInputError(f"window_size_m / window_resolution_m = "
                                f"{self.window_size_m / self.window_resolution_m:.0f} cells per side is too large")


def full_map_for(store: MapStore, cfg: MapServerConfig) -> GridWindow:
    """The node's `/map` of `store` at once (from the store's cache, else built and cached)."""
    return store.full_map(cfg.full_map_resolution_m, cfg.full_map_max_cells, cache=True)


def grid_to_msg(grid: GridWindow, frame_id: str, stamp) -> OccupancyGrid:
    """GridWindow -> nav_msgs/OccupancyGrid (origin = outer corner of cell (0, 0), yaw 0), built by
    the core's `occupancy_grid_msg` (the same message a result bag holds)."""
    return occupancy_grid_msg(grid, frame_id, stamp_to_ns(stamp), message_class,
                              lambda cells: array.array("b", cells.tobytes()))


class MapServerNode(Node):
    def __init__(self) -> None:
        super().__init__("map_server")
        self.cfg = declare_config(self, MapServerConfig)
        self._log = ThrottledLog(self, 5.0)
        t0 = time.perf_counter()
        # "unknown": a bad tile found while serving becomes -1 instead of stopping the node.
        self.store = MapStore(self.cfg.map_dir, cache_tiles=self.cfg.cache_tiles, bad_tiles="unknown")
        self.diag = DiagnosticsReporter(self, "map")
        self.map_pub = self.create_publisher(OccupancyGrid, "/map", latched_qos())
        self.local_pub = self.create_publisher(OccupancyGrid, "/map/local", latched_qos())
        self.diag.set("map_tiles", len(self.store))
        self.diag.set("map_dir", str(self.store.path))
        self._last_centre: tuple[float, float] | None = None
        self._last_request_s = -math.inf  # monotonic s of the last /map/request
        self.create_subscription(PoseWithCovarianceStamped, "/radar_pose", self._on_pose, reliable_qos(5))
        self.create_subscription(PointStamped, "/map/request", self._on_request, reliable_qos(5))
        self._t_start = t0
        self._full_job: FullMapJob | None = None
        self._full_timer = None
        cached = self.store.load_full_map_cache(self.cfg.full_map_resolution_m, self.cfg.full_map_max_cells)
        if cached is not None:
            self._publish_full(cached, "cache")
        else:
            self._full_job = FullMapJob(self.store, self.cfg.full_map_resolution_m, self.cfg.full_map_max_cells)
            self.diag.set("full_map", f"building: 0 of {len(self.store)} tiles")
            self._full_timer = self.create_timer(0.005, self._full_map_step)
        self._update_diag()
        self.diag.status(DiagnosticsReporter.OK, "serving; waiting for /radar_pose or /map/request")
        self.get_logger().info(f"map {self.store.path}: {len(self.store)} tiles, serving /map/local after "
                               f"{time.perf_counter() - t0:.2f} s")

    # ------------------------------------------------------------------ /map
    def _full_map_step(self) -> None:
        """One step (<= 50 ms) of building /map between the requests the executor serves."""
        job = self._full_job
        if job is None:
            return
        if not job.step(0.05):
            self.diag.set("full_map", f"building: {job.tiles_done} of {len(self.store)} tiles")
            return
        if self._full_timer is not None:
            self._full_timer.cancel()
            self.destroy_timer(self._full_timer)
            self._full_timer = None
        self._full_job = None
        grid = job.result()
        self.store.save_full_map_cache(grid, self.cfg.full_map_resolution_m, self.cfg.full_map_max_cells)
        self._publish_full(grid, f"built from {len(self.store)} tiles in {job.seconds:.2f} s of steps")

    def _publish_full(self, full: GridWindow, how: str) -> None:
        self.map_pub.publish(grid_to_msg(full, self.cfg.frame_id, self.get_clock().now().to_msg()))
        load_s = time.perf_counter() - self._t_start
        self._report_bad_tiles(full.bad_tiles, "/map")
        self.diag.set("full_map_load_s", load_s)
        self.diag.set("full_map_size", f"{full.width}x{full.height} @ {full.resolution_m:g} m")
        self.diag.set("full_map", how)
        self.get_logger().info(f"/map {full.width}x{full.height} at {full.resolution_m:g} m ({how}), "
                               f"{load_s:.2f} s after start")

    # ------------------------------------------------------------------ inputs
    def _on_pose(self, msg: PoseWithCovarianceStamped) -> None:
        try:
            pose, _ = pose_from_msg(msg, self.cfg.frame_id)
        except BadInputError as exc:
            self.diag.count("poses_rejected")
            self._log.warn("pose", f"/radar_pose rejected: {exc}")
            return
        if time.monotonic() - self._last_request_s < self.cfg.request_hold_s:
            return  # a client asked for a window on /map/request: that one stands for now
        self._centre(pose.x, pose.y, msg.header.stamp, "radar_pose")

    def _on_request(self, msg: PointStamped) -> None:
        if msg.header.frame_id != self.cfg.frame_id:
            self.diag.count("requests_rejected")
            self._log.warn("request", f"/map/request rejected: header.frame_id is '{msg.header.frame_id}', "
                                      f"expected '{self.cfg.frame_id}'")
            return
        x, y = float(msg.point.x), float(msg.point.y)
        if not (math.isfinite(x) and math.isfinite(y)):
            self.diag.count("requests_rejected")
            self._log.warn("request", f"/map/request rejected: point ({x}, {y}) is not finite")
            return
        self._last_request_s = time.monotonic()
        self._centre(x, y, msg.header.stamp, "map/request")

    # ------------------------------------------------------------------ serving
    def _centre(self, x: float, y: float, stamp, source: str) -> None:
        self.diag.count("centres_received")
        if not local_window_due(self._last_centre, x, y, self.cfg.update_distance_m):
            return
        t0 = time.perf_counter()
        try:
            grid = self.store.occupancy_grid_window(x, y, self.cfg.window_size_m, self.cfg.window_resolution_m)
        except RllError as exc:  # the store is "unknown"-tolerant; anything else is logged, not fatal
            self.diag.count("window_errors")
            self._log.error("window", f"/map/local around ({x:.1f}, {y:.1f}) failed: {exc}")
            return
        self.local_pub.publish(grid_to_msg(grid, self.cfg.frame_id, stamp))
        dt = time.perf_counter() - t0
        self._last_centre = (x, y)
        self.diag.count("local_windows_published")
        self.diag.set("last_window_ms", dt * 1e3)
        self.diag.set("last_update", f"({x:.1f}, {y:.1f}) from {source} at "
                                     f"{stamp.sec}.{stamp.nanosec:09d}")
        self._update_diag()  # before the status: a status change is published at once
        if not self.store.bad_tiles:
            self.diag.status(DiagnosticsReporter.OK, f"serving /map/local around ({x:.0f}, {y:.0f})")
        self._report_bad_tiles(grid.bad_tiles, "/map/local")

    def _report_bad_tiles(self, bad: list[str], where: str) -> None:
        if not bad:
            return
        self.diag.count("bad_tile_windows")
        self.diag.set("bad_tiles", ",".join(sorted(self.store.bad_tiles)))
        self.diag.status(DiagnosticsReporter.ERROR, f"{len(self.store.bad_tiles)} unreadable tile(s), "
                                                    "published as unknown")
        for tid in bad:
            self._log.error(f"tile:{tid}", f"{where}: {self.store.bad_tiles.get(tid, tid)} (published as unknown)")

    def _update_diag(self) -> None:
        st = self.store.stats
        self.diag.set("tiles_resident", self.store.resident_tiles)
        self.diag.set("cache_tiles", self.store.cache_tiles)
        self.diag.set("cache_hits", st.hits)
        self.diag.set("cache_misses", st.misses)
        self.diag.set("cache_evictions", st.evictions)
        self.diag.set("tile_load_time_s", st.load_time_s)
        self.diag.set("resident_tile_ids", ",".join(self.store.resident_tile_ids))


def main(argv: list[str] | None = None) -> int:
    return run_node(MapServerNode, argv)


if __name__ == "__main__":
    sys.exit(main())
