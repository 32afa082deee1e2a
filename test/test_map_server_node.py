"""map_server in its own process; this test process subscribes to /map, /map/local, /diagnostics."""

from __future__ import annotations

import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_map_store import field_value, write_field_map

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def env(ros_env, monkeypatch):
    """The server's environment; the test process's own client joins the same loopback domain."""
    ros_env["ROS_DOMAIN_ID"] = str(random.randint(120, 129))  # this part's own range
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE"):
        monkeypatch.setenv(key, ros_env[key])
    return ros_env


class Client:
    """A subscriber node in the test process (its own rclpy context)."""

    def __init__(self) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PointStamped
        from nav_msgs.msg import OccupancyGrid
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        self.rclpy = rclpy
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node("map_test_client", context=self.ctx)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.maps, self.locals, self.diags = [], [], []
        self.node.create_subscription(OccupancyGrid, "/map", self.maps.append, latched)
        self.node.create_subscription(OccupancyGrid, "/map/local", self.locals.append, latched)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._diag, 10)
        self.req = self.node.create_publisher(PointStamped, "/map/request", 10)
        self.PointStamped = PointStamped

    def _diag(self, msg) -> None:
        for st in msg.status:
            if st.name.startswith("map_server"):
                self.diags.append({**{kv.key: kv.value for kv in st.values}, "_level": st.level,
                                   "_message": st.message})

    def spin_until(self, cond, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.05)
            if cond():
                return True
        return False

    def request(self, x: float, y: float, frame: str = "map") -> None:
        msg = self.PointStamped()
        msg.header.frame_id = frame
        msg.point.x, msg.point.y = float(x), float(y)
        self.req.publish(msg)

    def close(self) -> None:
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.ctx)


def _grid(msg) -> np.ndarray:
    return np.frombuffer(bytes(np.asarray(msg.data, dtype=np.int8).tobytes()), np.int8).reshape(msg.info.height,
                                                                                                msg.info.width)


def _start(processes, env, map_dir: Path, **params):
    args = ["-m", "radar_lidar_loc.ros.map_server_node", "--ros-args", "--params-file",
            str(REPO / "config" / "map_server.yaml"), "-p", f"map_dir:={map_dir}"]
    for k, v in params.items():
        args += ["-p", f"{k}:={v}"]
    return processes.python(args, env)


def test_map_server_serves_map_and_local_windows_and_evicts(tmp_path, env, processes):
    m = write_field_map(tmp_path / "map")  # 12 x 10 tiles of 10 m, x -50..70, y -40..60
    server = _start(processes, env, m, window_size_m=15.0, window_resolution_m=0.5, update_distance_m=5.0,
                    cache_tiles=6, full_map_resolution_m=1.0)
    c = Client()
    try:
        assert c.spin_until(lambda: c.maps, 30), "no /map"
        full = c.maps[-1]
        assert (full.info.width, full.info.height, full.info.resolution) == (120, 100, 1.0)
        assert (full.info.origin.position.x, full.info.origin.position.y) == (-50.0, -40.0)
        g = _grid(full)
        i, j = np.mgrid[0:100, 0:120]
        want = field_value(-50.0 + (j + 0.5), -40.0 + (i + 0.5)) * 100
        assert np.abs(g - want).max() <= 6  # 4 x 4 max-pooled 0.25 m field at 1 m
        assert c.spin_until(lambda: (m / "full_map_1m_2048.npz").is_file(), 5)  # cached for the next start

        # Keep requesting until the server's subscription has matched and answered.
        assert c.spin_until(lambda: (c.request(0.0, 0.0), c.locals)[1], 20), "no /map/local"
        loc = c.locals[-1]
        assert (loc.info.width, loc.info.height, loc.info.resolution) == (30, 30, 0.5)
        ox, oy = loc.info.origin.position.x, loc.info.origin.position.y
        assert (ox, oy) == (-7.5, -7.5)
        lg = _grid(loc)
        i, j = np.mgrid[0:30, 0:30]
        assert np.abs(lg - field_value(ox + (j + 0.5) * 0.5, oy + (i + 0.5) * 0.5) * 100).max() <= 4
        assert c.spin_until(lambda: c.diags and int(c.diags[-1].get("local_windows_published", 0)) == 1, 5)
        first = c.diags[-1]
        first_tiles = set(first["resident_tile_ids"].split(","))
        assert {"x0_y0", "x-1_y-1"} <= first_tiles and int(first["tiles_resident"]) <= 6

        # Moving less than update_distance_m: no new window.
        n = len(c.locals)
        c.request(2.0, 1.0)
        c.spin_until(lambda: len(c.locals) > n, 1.5)
        assert len(c.locals) == n
        # A request in another frame is rejected and counted.
        c.request(40.0, 40.0, frame="odom")
        assert c.spin_until(lambda: c.diags and c.diags[-1].get("requests_rejected") == "1", 5)
        assert len(c.locals) == n

        # Far away: new tiles loaded, the old ones evicted, residency never above the cap.
        for k, (x, y) in enumerate([(40.0, 30.0), (60.0, 50.0), (-40.0, 50.0)]):
            c.request(x, y)
            assert c.spin_until(lambda k=k: len(c.locals) == n + k + 1, 5)
        loc = c.locals[-1]
        assert (loc.info.origin.position.x, loc.info.origin.position.y) == (-47.5, 42.5)
        assert c.spin_until(lambda: int(c.diags[-1].get("local_windows_published", 0)) == 4, 5)
        last = c.diags[-1]
        last_tiles = set(last["resident_tile_ids"].split(","))
        assert "x-5_y4" in last_tiles and not (first_tiles & last_tiles)
        assert int(last["cache_evictions"]) > 0 and int(last["tiles_resident"]) <= 6
        assert int(last["cache_misses"]) > len(first_tiles)
        assert server.poll() is None
    finally:
        c.close()


def test_corrupt_tile_while_running_is_unknown_and_named(tmp_path, env, processes):
    m = write_field_map(tmp_path / "map", ni=4, nj=4, i0=0, j0=0)  # x, y 0..40
    server = _start(processes, env, m, window_size_m=10.0, window_resolution_m=0.5, update_distance_m=1.0,
                    cache_tiles=4)
    c = Client()
    try:
        assert c.spin_until(lambda: c.maps, 30)
        p = m / "tiles" / "x2_y2.png"  # not loaded yet (only /map read it, outside the cache)
        p.write_bytes(p.read_bytes()[:100])
        assert c.spin_until(lambda: (c.request(25.0, 25.0), c.locals)[1], 20)
        g = _grid(c.locals[-1])
        assert (g == -1).all()  # the window lies inside the corrupt tile
        c.request(5.0, 5.0)  # elsewhere it keeps serving
        assert c.spin_until(lambda: len(c.locals) == 2, 5)
        assert (_grid(c.locals[-1]) >= 0).all()
        assert c.spin_until(lambda: c.diags and c.diags[-1].get("bad_tiles") == "x2_y2", 5)
        assert c.diags[-1]["_level"] in (b"\x02", 2)
        assert server.poll() is None
    finally:
        c.close()
    server.terminate()
    out, _ = server.communicate(timeout=20)
    assert "map tile 'x2_y2'" in out and "truncated" in out


def test_map_is_bounded_and_read_from_its_cache_at_the_next_start(tmp_path, env, processes):
    """/map keeps within full_map_max_cells (120 m at 1 m asked, 40 cells allowed: 5 m cells), is
    built between requests at the first start and read from the store's cache at the next."""
    m = write_field_map(tmp_path / "map")  # 12 x 10 tiles of 10 m

    def start_and_check(how: str) -> None:
        server = _start(processes, env, m, full_map_max_cells=40, window_size_m=15.0, window_resolution_m=0.5)
        c = Client()
        try:
            assert c.spin_until(lambda: c.maps, 30), "no /map"
            full = c.maps[-1]
            assert (full.info.width, full.info.height, full.info.resolution) == (24, 20, 5.0)
            assert (_grid(full) >= 0).all() and (m / "full_map_1m_40.npz").is_file()
            assert c.spin_until(lambda: (c.request(0.0, 0.0), c.locals)[1], 20), "no /map/local"
            assert c.spin_until(lambda: c.diags and c.diags[-1].get("full_map", "").startswith(how), 5)
        finally:
            c.close()
        server.send_signal(signal.SIGINT)
        server.wait(timeout=20)

    start_and_check("built from 120 tiles")
    start_and_check("cache")


@pytest.mark.parametrize("map_dir, needle", [("does/not/exist", "does not exist"), ("", "map_dir")])
def test_bad_map_dir_fails_at_start(tmp_path, env, map_dir, needle):
    arg = str(tmp_path / map_dir) if map_dir else '""'
    p = subprocess.run([sys.executable, "-m", "radar_lidar_loc.ros.map_server_node", "--ros-args", "-p",
                        f"map_dir:={arg}"], env=env, capture_output=True, text=True, timeout=60)
    assert p.returncode != 0
    assert needle in p.stderr + p.stdout
