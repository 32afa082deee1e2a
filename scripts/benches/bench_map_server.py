"""map_server resident memory on a large generated map vs a small one (bounded by the tile cache)."""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _write_map(path: Path, n: int, seed: int = 0) -> Path:
    """n x n tiles of 100 m (0.25 m px) with sparse random occupancy."""
    from radar_lidar_loc.mapping.metadata import map_metadata, write_map_yaml
    from radar_lidar_loc.mapping.tiles import TileGrid, tile_id, write_png

    grid = TileGrid(0.25, 100.0)
    rng = np.random.default_rng(seed)
    (path / "tiles").mkdir(parents=True)
    (path / "keyframes").mkdir()
    tiles = []
    for i in range(n):
        for j in range(n):
            img = np.where(rng.random((grid.tile_px, grid.tile_px)) < 0.02, 255, 0).astype(np.uint8)
            write_png(path / "tiles" / f"{tile_id(i, j)}.png", img)
            tiles.append((i, j))
    write_map_yaml(path, map_metadata(grid, tiles, 4, {"z_min_m": -1.6, "z_max_m": 1.1}, {"bench": True},
                                      {"spacing_m": 2.0}))
    return path


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def _serve_and_measure(map_dir: Path, centres: list[tuple[float, float]], cache_tiles: int) -> dict:
    from radar_lidar_loc.ros.launching import ros_environment, ros_variables

    env = ros_environment()
    proc = subprocess.Popen([sys.executable, "-m", "radar_lidar_loc.ros.map_server_node", "--ros-args",
                             "-p", f"map_dir:={map_dir}", "-p", f"cache_tiles:={cache_tiles}",
                             "-p", "full_map_resolution_m:=5.0", "-p", "update_distance_m:=1.0"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    with ros_variables(env):
        return _measure(proc, centres)


def _measure(proc: subprocess.Popen, centres: list[tuple[float, float]]) -> dict:
    import rclpy
    from geometry_msgs.msg import PointStamped

    rclpy.init()
    node = rclpy.create_node("bench_map_request")
    pub = node.create_publisher(PointStamped, "/map/request", 10)
    try:
        deadline = time.monotonic() + 60
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
        time.sleep(1.0)
        rss = [_rss_mb(proc.pid)]
        for x, y in centres:
            msg = PointStamped()
            msg.header.frame_id = "map"
            msg.point.x, msg.point.y = float(x), float(y)
            pub.publish(msg)
            time.sleep(0.4)
            rss.append(_rss_mb(proc.pid))
        return {"rss_start_mb": round(rss[0], 1), "rss_max_mb": round(max(rss), 1), "rss_end_mb": round(rss[-1], 1)}
    finally:
        node.destroy_node()
        rclpy.shutdown()
        proc.terminate()
        proc.wait(timeout=20)


def register(bench, timeit) -> None:
    @bench("map_server")
    def bench_map_server() -> dict:
        with tempfile.TemporaryDirectory() as tmp:
            small = _write_map(Path(tmp) / "small", 2)
            large = _write_map(Path(tmp) / "large", 30)  # 3 km x 3 km, 900 tiles, 144 MB raw pixels
            walk = [(150.0 + 100.0 * k, 150.0 + 90.0 * k) for k in range(25)]
            s = _serve_and_measure(small, [(100.0, 100.0)] * 5, 16)
            big = _serve_and_measure(large, walk, 16)
            return {
                "small map (4 tiles)": s,
                "large map (900 tiles, cache 16, 25 windows across it)": big,
            }
