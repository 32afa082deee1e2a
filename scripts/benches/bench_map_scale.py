"""The map server at 10 / 100 / 1000 km of road: tile lookup, `/map/local` and memory vs map size.

Synthetic map stores in the store's own format (docs/contracts.md §2), written quickly: a square
Manhattan grid of roads 1 km apart (side S km: 2 (S + 1) S km of road; S = 2, 7, 22 give 12, 112
and 1012 km), each road with the strip of 100 m tiles a lidar sees from it (the road's tile and
one on each side: ~27 tiles per road km once crossings share theirs). Tile images are drawn from
64 pre-encoded street-like patterns (walls with gaps, cars, poles, at the encoding's levels),
each file written whole, so the store reads and decodes like a built one. 1000 km is ~26 000
tiles, ~0.4 GB (the bench prints it); every store is deleted after its measurement.

Per size, in a fresh child process (`python bench_map_scale.py probe MAP`): opening the store;
`MapStore.window` 256 x 256 at 0.5 m and the map server's `/map/local` (its
`occupancy_grid_window` 300 m at 0.25 m plus `grid_to_msg`, the node's own code) every 20 m along
4 km of road in the middle of the map, median / p95 over the walk (cold tiles included: a drive
loads them as it goes); `/map` (the node's `full_map` with its parameters' defaults) built and
read back from its cache; the process's resident memory after each step and its peak. Then the
`map_server` node itself, started twice (first with no `/map` cache in the store, then with the
one it wrote): the time until `/map/local` answers a `/map/request` and until `/map` arrives, and
its memory.
"""

from __future__ import annotations

import json
import math
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SIZES_KM = {10: 2, 100: 7, 1000: 22}  # nominal km -> grid side S (km)
ROAD_SPACING_M = 1000.0
WALK_M, WALK_STEP_M = 4000.0, 20.0
PATTERNS = 64


def _patterns(tile_px: int, saturation: int, seed: int = 0) -> list[bytes]:
    """PNG bytes of street-like tiles: two walls (with gaps) along a road through the tile, parked
    cars, poles and clutter; horizontal and vertical roads, some tiles only clutter (strip sides)."""
    import cv2

    rng = np.random.default_rng(seed)
    levels = np.rint(np.arange(1, saturation + 1) * 255.0 / saturation).astype(np.uint8)
    out = []
    for k in range(PATTERNS):
        img = np.zeros((tile_px, tile_px), np.uint8)
        if k % 4 != 3:  # a road with walls; else a strip-side tile with clutter only
            c = tile_px // 2 + int(rng.integers(-20, 20))
            for side in (-1, 1):
                r = c + side * int(rng.integers(36, 60))
                x = 0
                while x < tile_px:
                    run = int(rng.integers(20, 120))
                    img[r - 1:r + 1, x:x + run] = rng.choice(levels[-2:])
                    x += run + int(rng.integers(4, 40))
            for _ in range(int(rng.integers(4, 12))):  # parked cars
                r0 = c + int(rng.choice([-1, 1])) * int(rng.integers(20, 30))
                x0 = int(rng.integers(0, tile_px - 20))
                cv2.rectangle(img, (x0, r0 - 4), (x0 + 18, r0 + 4), int(rng.choice(levels)), 1)
        for _ in range(int(rng.integers(10, 30))):  # facades and fences off the road
            p0 = tuple(int(v) for v in rng.integers(0, tile_px, 2))
            p1 = tuple(int(v) for v in np.clip(np.array(p0) + rng.integers(-80, 80, 2), 0, tile_px - 1))
            cv2.line(img, p0, p1, int(rng.choice(levels)), int(rng.integers(1, 3)))
        for _ in range(int(rng.integers(150, 400))):  # poles, trunks, vegetation, clutter
            r0, c0 = (int(v) for v in rng.integers(0, tile_px, 2))
            w = int(rng.integers(1, 5))
            img[r0:r0 + w, c0:c0 + w] = rng.choice(levels)
        if k % 2:
            img = np.ascontiguousarray(img.T)
        ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 3])
        assert ok
        out.append(buf.tobytes())
    return out


def road_grid_tiles(side_km: int, tile_size_m: float) -> list[tuple[int, int]]:
    """Tile indices of the road grid: roads at x, y = k * 1 km + half a tile, k = 0..side_km,
    spanning 0..side_km km, each with the tiles beside its own."""
    per = int(round(ROAD_SPACING_M / tile_size_m))
    n = side_km * per + 1
    tiles = set()
    for k in range(side_km + 1):
        for t in range(n):
            for d in (-1, 0, 1):
                tiles.add((k * per + d, t))
                tiles.add((t, k * per + d))
    return sorted(tiles)


def write_store(path: Path, side_km: int) -> dict:
    """A synthetic map store of the road grid; returns its size (tiles, bytes, road km)."""
    from radar_lidar_loc.mapping.metadata import map_metadata, write_map_yaml
    from radar_lidar_loc.mapping.tiles import TileGrid, tile_id

    t0 = time.perf_counter()
    grid = TileGrid(0.25, 100.0)
    pngs = _patterns(grid.tile_px, 4)
    tiles = road_grid_tiles(side_km, grid.tile_size_m)
    (path / "tiles").mkdir(parents=True)
    (path / "keyframes").mkdir()
    size = 0
    for i, j in tiles:
        data = pngs[(i * 7919 + j * 104729) % PATTERNS]
        (path / "tiles" / f"{tile_id(i, j)}.png").write_bytes(data)
        size += len(data)
    write_map_yaml(path, map_metadata(grid, tiles, 4, {"z_min_m": -1.6, "z_max_m": 1.1}, {"bench": "map_scale"},
                                      {"spacing_m": 2.0}))
    size += (path / "map.yaml").stat().st_size
    return {"road_km": 2 * (side_km + 1) * side_km, "tiles": len(tiles), "disk_mb": round(size / 1e6, 1),
            "write_s": round(time.perf_counter() - t0, 1)}


def walk(side_km: int) -> list[tuple[float, float]]:
    """Window centres every 20 m along 4 km of the east-west road nearest the map's middle."""
    y = (side_km // 2) * ROAD_SPACING_M + 50.0
    x0 = max(0.0, side_km * ROAD_SPACING_M / 2 - WALK_M / 2)
    return [(x0 + d, y) for d in np.arange(0.0, WALK_M, WALK_STEP_M)]


def _rss_mb(pid: str = "self") -> dict:
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(("VmRSS:", "VmHWM:")):
            out[line.split(":")[0]] = round(int(line.split()[1]) / 1024.0, 1)
    return out


def _stats(ms: list[float]) -> dict:
    return {"median_ms": round(statistics.median(ms), 3), "p95_ms": round(float(np.percentile(ms, 95)), 3),
            "n": len(ms)}


def probe(map_dir: str, side_km: int) -> dict:
    """The measurements of one store, in this (fresh) process."""
    from radar_lidar_loc.mapping.store import MapStore
    from radar_lidar_loc.ros.map_server_node import MapServerConfig, full_map_for, grid_to_msg

    cfg = MapServerConfig(map_dir=map_dir)
    out: dict = {"rss_before_mb": _rss_mb()["VmRSS"]}
    t0 = time.perf_counter()
    store = MapStore(map_dir, cache_tiles=cfg.cache_tiles)
    out["open_ms"] = round((time.perf_counter() - t0) * 1e3, 1)
    out["rss_open_mb"] = _rss_mb()["VmRSS"]
    centres = walk(side_km)
    times = []
    for x, y in centres:
        t0 = time.perf_counter()
        store.window(x, y, 0.3, 256, 0.5)
        times.append((time.perf_counter() - t0) * 1e3)
    out["window 256 px @ 0.5 m"] = _stats(times)
    store = MapStore(map_dir, cache_tiles=cfg.cache_tiles)  # a cold cache again for /map/local
    times = []
    for x, y in centres:
        t0 = time.perf_counter()
        grid = store.occupancy_grid_window(x, y, cfg.window_size_m, cfg.window_resolution_m)
        grid_to_msg(grid, "map", _Stamp())
        times.append((time.perf_counter() - t0) * 1e3)
    out["/map/local 300 m @ 0.25 m"] = _stats(times)
    out["rss_windows_mb"] = _rss_mb()["VmRSS"]
    for label in ("/map built", "/map from its cache"):
        t0 = time.perf_counter()
        full = full_map_for(store, cfg)
        out[f"{label} s"] = round(time.perf_counter() - t0, 2)
    out["/map cells"] = f"{full.width}x{full.height} @ {full.resolution_m:g} m"
    out.update({"rss_end_mb": _rss_mb()["VmRSS"], "rss_peak_mb": _rss_mb()["VmHWM"]})
    return out


class _Stamp:
    sec = 0
    nanosec = 0


def _node(map_dir: Path, side_km: int) -> dict:
    """The map_server node on the store: seconds from its process's start (Python and rclpy start-up
    included) to the first /map/local answering a /map/request (retried every 0.2 s), and to /map;
    its resident memory after 25 windows along the walk."""
    import rclpy
    from geometry_msgs.msg import PointStamped
    from nav_msgs.msg import OccupancyGrid

    from radar_lidar_loc.ros.launching import ros_environment, ros_variables
    from radar_lidar_loc.ros.qos import latched_qos

    env = ros_environment()
    t_start = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "radar_lidar_loc.ros.map_server_node", "--ros-args",
                             "-p", f"map_dir:={map_dir}", "-p", "update_distance_m:=1.0", "-p", "request_hold_s:=0.0"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    got: dict[str, float] = {}
    try:
        with ros_variables(env):
            rclpy.init()
            node = rclpy.create_node("bench_map_scale")
            try:
                pub = node.create_publisher(PointStamped, "/map/request", 10)
                node.create_subscription(OccupancyGrid, "/map/local", lambda m: got.setdefault(
                    "local", time.monotonic() - t_start), latched_qos())
                node.create_subscription(OccupancyGrid, "/map", lambda m: got.setdefault(
                    "map", time.monotonic() - t_start), latched_qos())
                centres = walk(side_km)
                deadline = time.monotonic() + 300
                last = 0.0
                while ("local" not in got or "map" not in got) and time.monotonic() < deadline:
                    if "local" not in got and time.monotonic() - last > 0.2:
                        msg = PointStamped()
                        msg.header.frame_id = "map"
                        msg.point.x, msg.point.y = centres[0]
                        pub.publish(msg)
                        last = time.monotonic()
                    rclpy.spin_once(node, timeout_sec=0.05)
                for x, y in centres[:: max(1, len(centres) // 25)]:
                    msg = PointStamped()
                    msg.header.frame_id = "map"
                    msg.point.x, msg.point.y = x, y
                    pub.publish(msg)
                    end = time.monotonic() + 0.3
                    while time.monotonic() < end:
                        rclpy.spin_once(node, timeout_sec=0.05)
                mem = _rss_mb(str(proc.pid))
            finally:
                node.destroy_node()
                rclpy.shutdown()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    return {"start to first /map/local s": round(got.get("local", math.nan), 2),
            "start to /map s": round(got.get("map", math.nan), 2),
            "rss_mb": mem.get("VmRSS"), "rss_peak_mb": mem.get("VmHWM")}


def measure(km: int, node: bool = True) -> dict:
    side = SIZES_KM[km]
    with tempfile.TemporaryDirectory(prefix=f"map_scale_{km}km_") as tmp:
        store = Path(tmp) / "map"
        row = write_store(store, side)
        done = subprocess.run([sys.executable, __file__, "probe", str(store), str(side)], capture_output=True,
                              text=True, timeout=1800)
        if done.returncode != 0:
            raise RuntimeError(f"probe of the {km} km store failed: {done.stderr[-2000:]}")
        row.update(json.loads(done.stdout.strip().splitlines()[-1]))
        if node:
            for cache in store.glob("full_map_*.npz"):  # the probe's: the node's first start builds its own
                cache.unlink()
            row["map_server node, first start"] = _node(store, side)
            row["map_server node, next start"] = _node(store, side)  # /map from the cache the first wrote
        shutil.rmtree(store)
    return row


def register(bench, timeit) -> None:
    @bench("map_scale")
    def bench_map_scale() -> dict:
        out: dict = {}
        for km in SIZES_KM:  # the timings as rows of the table, the rest of each size after them
            row = measure(km)
            for stage in ("window 256 px @ 0.5 m", "/map/local 300 m @ 0.25 m"):
                out[f"{km} km {stage}"] = row.pop(stage)
            out[f"{km} km"] = row
        return out


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "probe":
        print(json.dumps(probe(sys.argv[2], int(sys.argv[3]))))
    else:
        for km in [int(a) for a in sys.argv[1:] if a.isdigit()] or list(SIZES_KM):
            print(km, json.dumps(measure(km, node="--no-node" not in sys.argv)), flush=True)
