"""Simulator: worlds, sample API, and `rll simulate` bags read back with plain rosbags."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from radar_lidar_loc.cli import main as rll
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.radar import PolarScan
from radar_lidar_loc.sim.samples import SampleGenerator
from radar_lidar_loc.sim.world import World


@pytest.fixture(scope="module")
def gen() -> SampleGenerator:
    return SampleGenerator("urban", 3)


def test_different_seed_different_world_same_seed_same_world():
    a, b, c = World.generate("riverside", 1), World.generate("riverside", 1), World.generate("riverside", 2)
    assert np.array_equal(a.z_hi, b.z_hi) and np.array_equal(a.material, b.material)
    assert not np.array_equal(a.z_hi, c.z_hi)


def test_sample_api_shapes_and_frames(gen):
    rng = np.random.default_rng(0)
    pose = gen.random_road_pose(rng)
    scan = gen.radar_scan(pose, (8.0, 0.0, 0.1), stamp_us=1_000_000)
    assert isinstance(scan, PolarScan) and scan.intensities.shape == (400, 3768)
    assert scan.stamp_us == 1_000_000 and np.all(np.diff(scan.timestamps_us) > 0)
    pts = gen.lidar_scan(pose)
    assert pts.dtype == np.float32 and pts.shape[1] == 4 and len(pts) > 5000
    # Ground returns lie about one mount height below the lidar.
    assert abs(np.median(pts[:, 2][np.hypot(pts[:, 0], pts[:, 1]) < 8]) + gen.lidar_params.mount_height_m) < 0.3
    win = gen.map_window(pose, 128, 0.5)
    assert win.shape == (128, 128) and 0.0 < win.mean() < 0.5
    # The map window rotates with the pose: turning the vehicle left by 90 deg turns the image
    # clockwise (what was to the left is now ahead, at the top); rot90(turned, 1) undoes it.
    turned = gen.map_window(Pose2(pose.x, pose.y, pose.yaw + np.pi / 2), 128, 0.5)

    def iou(a, b):
        return np.logical_and(a > 0, b > 0).sum() / max(np.logical_or(a > 0, b > 0).sum(), 1)

    assert iou(np.rot90(turned, 1), win) > 0.97
    assert iou(np.rot90(turned, -1), win) < 0.5  # the other way round does not match


def test_radar_differs_from_lidar_and_sees_structure(gen):
    rng = np.random.default_rng(1)
    pose = gen.random_road_pose(rng)
    scan = gen.radar_scan(pose)
    cart = scan.to_cartesian(0.5, 256)
    win = gen.map_window(pose, 256, 0.5)
    occ = win > 0
    # Radar is brighter on map structure than off it, but far from a copy of the map.
    assert cart[occ].mean() > 1.3 * cart[~occ].mean()
    assert np.corrcoef(cart.ravel(), win.ravel())[0, 1] < 0.8


def _digest(d: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(p for p in d.rglob("*") if p.is_file()):
        h.update(f.relative_to(d).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()


@pytest.mark.slow
def test_simulate_bags_contract_and_determinism(tmp_path):
    from rosbags.highlevel import AnyReader

    args = ["simulate", "--world", "urban", "--seed", "5", "--length-m", "25"]
    assert rll(args + ["--out", str(tmp_path / "a")]) == 0
    assert rll(args + ["--out", str(tmp_path / "b")]) == 0
    assert _digest(tmp_path / "a") == _digest(tmp_path / "b")
    types = {"/radar/polar": "sensor_msgs/msg/Image", "/lidar/points": "sensor_msgs/msg/PointCloud2",
             "/odom": "nav_msgs/msg/Odometry", "/ground_truth/pose": "geometry_msgs/msg/PoseStamped"}
    for role in ("map_session", "query_session"):
        d = tmp_path / "a" / role
        assert (d / "session.yaml").is_file() and (d / "metadata.yaml").is_file()
        with AnyReader([d]) as reader:
            assert {c.topic: c.msgtype for c in reader.connections} == types
            seen = set()
            for conn, _, raw in reader.messages():
                if conn.topic in seen:
                    continue
                seen.add(conn.topic)
                msg = reader.deserialize(raw, conn.msgtype)
                if conn.topic == "/radar/polar":
                    assert msg.encoding == "mono8" and msg.header.frame_id == "radar"
                    raw_img = np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.width)
                    assert PolarScan.from_oxford_array(raw_img).intensities.shape == (400, 3768)
                elif conn.topic == "/lidar/points":
                    assert [f.name for f in msg.fields] == ["x", "y", "z", "intensity"]
                    assert all(f.datatype == 7 for f in msg.fields) and msg.header.frame_id == "lidar"
                elif conn.topic == "/odom":
                    assert msg.header.frame_id == "odom" and msg.child_frame_id == "base_link"
                    assert min(msg.pose.covariance[i * 7] for i in range(6)) > 0
                else:
                    assert msg.header.frame_id == "map"
            assert seen == set(types)


@pytest.mark.parametrize("argv, needle", [
    (["--world", "mars"], "unknown world"),
    (["--world", "urban", "--length-m", "-5"], "length"),
])
def test_simulate_bad_input(tmp_path, capsys, argv, needle):
    out = tmp_path / "o"
    assert rll(["simulate", *argv, "--out", str(out)]) == 2
    assert needle in capsys.readouterr().err
    assert not out.exists()


def test_simulate_refuses_non_empty_output(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "x").write_text("keep")
    assert rll(["simulate", "--world", "urban", "--length-m", "10", "--out", str(out)]) == 2
    assert "not empty" in capsys.readouterr().err and (out / "x").read_text() == "keep"


def test_query_route_revisits_the_map_route_with_bounded_detours():
    from scipy.spatial import cKDTree

    from radar_lidar_loc.sim.drives import drive_rngs, map_route, query_route, route_polyline

    def unseen_share_and_longest_m(preset: str, seed: int) -> tuple[float, float]:
        world = World.generate(preset, seed)
        rng = drive_rngs(world, seed, 100)
        route = map_route(world, 1000.0, rng)
        q_route = query_route(world, route, rng, max_detour_m=300.0)
        assert q_route[0] == route[0]
        # As driven: the map drive stops after 1000 m, the query after 1250 m (points 0.5 m apart).
        driven = route_polyline(world, route)[:2000]
        unseen = cKDTree(driven).query(route_polyline(world, q_route)[:2500])[0] > 20.0
        run = longest = 0
        for u in unseen:
            run = run + 1 if u else 0
            longest = max(longest, run)
        return float(unseen.mean()), 0.5 * longest

    # Campus seed 1001 took a 500 m detour (40 % of the query unmapped) before the bound.
    share, longest = unseen_share_and_longest_m("campus", 1001)
    assert longest <= 300.0 and share < 0.25
    # Urban seed 1000 still passes streets the map drive never took.
    share, longest = unseen_share_and_longest_m("urban", 1000)
    assert 0.02 < share < 0.25 and 30.0 < longest <= 300.0
