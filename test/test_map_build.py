"""rll build-map on a session bag written with SessionWriter (synthetic street), read back via MapStore."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pytest

from radar_lidar_loc.commands import build_map as build_map_cmd
from radar_lidar_loc.datasets.session import SessionInfo, SessionWriter
from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.lidar import ring_sector_occupancy, voxel_downsample
from radar_lidar_loc.mapping import MapStore
from radar_lidar_loc.mapping.build import LidarSweep, MapBuildConfig, build_map_from_frames
from radar_lidar_loc.mapping.submaps import SubmapConfig, keyframe_submaps
from radar_lidar_loc.radar import PolarScan

LIDAR_H = 1.9  # lidar origin above the ground (m)
EXT = Pose2(0.4, 0.1, 0.02)  # base_link -> lidar
WALL_Y = (12.0, -9.0)  # building fronts along the street (m)
POLES_X = np.arange(5.0, 200.0, 15.0)  # poles at y = 6 m


def street_points() -> np.ndarray:
    """Map-frame (N, 3) points of a straight street: two walls, poles, ground, a high roof line."""
    xs = np.arange(-60.0, 260.0, 0.2)
    walls = [np.c_[np.repeat(xs, 12), np.full(len(xs) * 12, yw), np.tile(np.arange(0.1, 3.7, 0.3), len(xs))]
             for yw in WALL_Y]
    a = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    poles = [np.c_[px + 0.2 * np.repeat(np.cos(a), 10), 6.0 + 0.2 * np.repeat(np.sin(a), 10),
                   np.tile(np.linspace(0.0, 4.0, 10), 16)] for px in POLES_X]
    rng = np.random.default_rng(0)
    ground = np.c_[rng.uniform(-60, 260, 40000), rng.uniform(-9, 12, 40000), rng.normal(0, 0.02, 40000)]
    roof = np.c_[xs, np.full(len(xs), 12.0), np.full(len(xs), 15.0)]  # above the band: must not be mapped
    return np.concatenate([*walls, *poles, ground, roof]).astype(np.float32)


def drive(n: int, speed: float = 10.0, rate: float = 10.0):
    """(stamp_ns, base_link pose) along the street, weaving slightly."""
    for k in range(n):
        t = k / rate
        x = speed * t
        yield int(1e9 + t * 1e9), Pose2(x, 0.8 * math.sin(x / 40.0), math.atan(0.02 * math.cos(x / 40.0)))


def lidar_sweep(world: np.ndarray, pose: Pose2) -> np.ndarray:
    lp = pose @ EXT
    near = world[np.hypot(world[:, 0] - lp.x, world[:, 1] - lp.y) < 90.0]
    local = np.empty((len(near), 4), np.float32)
    local[:, :2] = lp.inverse().transform_points(near[:, :2])
    local[:, 2] = near[:, 2] - LIDAR_H
    local[:, 3] = 0.5
    return local


def radar_scan(pose: Pose2, stamp_ns: int) -> PolarScan:
    """A radar scan with one return per azimuth at the nearest wall (enough to be non-trivial)."""
    a, b, res = 400, 1000, 0.1
    enc = np.round(np.arange(a) * 5600 / a).astype(np.uint16)
    az = -(enc * 2 * np.pi / 5600) + pose.yaw  # REP-103 map-frame bearing
    inten = np.zeros((a, b), np.float32)
    for row, th in enumerate(az):
        s = math.sin(th)
        if abs(s) > 1e-3:
            d = (WALL_Y[0] - pose.y) / s if s > 0 else (WALL_Y[1] - pose.y) / s
            if 0 < d < b * res:
                inten[row, int(d / res)] = 1.0
    stamps = stamp_ns // 1000 + (np.arange(a) - a // 2) * 625
    return PolarScan(inten, stamps, enc, res)


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("build") / "session"
    info = SessionInfo(base_to_lidar=EXT, lidar={"mount_z_m": LIDAR_H, "rate_hz": 10},
                       provenance={"source": "test_map_build"})
    world = street_points()
    with SessionWriter(path, info) as w:
        for k, (stamp, pose) in enumerate(drive(120)):  # 120 scans, ~119 m
            w.write_ground_truth(stamp, pose)
            w.write_lidar(stamp, lidar_sweep(world, pose))
            if k % 2 == 0:
                w.write_radar(radar_scan(pose, stamp))
    return path


def _cli(session: Path, out: Path, *extra: str) -> int:
    p = argparse.ArgumentParser()
    build_map_cmd.add_arguments(p)
    return build_map_cmd.run(p.parse_args([str(session), "--out", str(out), "--no-progress", *extra]))


def test_build_map_from_session_bag(session, tmp_path, capsys):
    out = tmp_path / "map"
    assert _cli(session, out) == 0
    assert "120 scans" in capsys.readouterr().out
    store = MapStore(out, cache_tiles=4)
    assert store.meta["height_band"]["lidar_height_m"] == LIDAR_H
    assert store.meta["source_session"]["provenance"] == {"source": "test_map_build"}
    assert store.bounds() == (-100.0, -100.0, 300.0, 100.0)
    assert not list(tmp_path.glob(".map*"))  # no temp dir left behind

    # The walls and the poles are where the world has them (map frame, occupancy ~1) ...
    g = store.occupancy_grid_window(80.0, 0.0, 40.0, 0.25)
    rows = {int((yw - g.origin_y) / 0.25) for yw in WALL_Y}
    col_of = lambda x: int((x - g.origin_x) / 0.25)  # noqa: E731
    for r in rows:
        assert (g.data[r, col_of(65):col_of(95)] >= 75).mean() > 0.95
    pole = g.data[int((6.0 - g.origin_y) / 0.25) - 2:int((6.0 - g.origin_y) / 0.25) + 3, col_of(80) - 2:col_of(80) + 3]
    assert pole.max() == 100
    # ... the street between them is empty (ground and the 15 m roof line are outside the band).
    street = g.data[min(rows) + 4:max(rows) - 4]
    street = np.delete(street, range(int((6.0 - g.origin_y) / 0.25) - min(rows) - 6,
                                     int((6.0 - g.origin_y) / 0.25) - min(rows) + 2), axis=0)
    assert (street == 0).mean() > 0.99

    # window() in the vehicle frame: at the pose (80, y, yaw) the left wall is 12 - y m to the left.
    _, pose = list(drive(120))[80]
    win = store.window(pose.x, pose.y, pose.yaw, 256, 0.5)
    c0 = 127.5
    col_wall = c0 - (WALL_Y[0] - pose.y) / 0.5
    assert win[100:150, int(round(col_wall)) - 1:int(round(col_wall)) + 2].max(axis=1).min() > 0.4

    # Keyframes every 2 m, with lidar occupancy, max height and the radar image.
    kd = store.keyframe_data()
    assert 58 <= len(kd.ids) <= 61 and np.array_equal(kd.ids, np.arange(len(kd.ids)))
    steps = np.hypot(*np.diff(kd.poses[:, :2], axis=0).T)
    assert np.all(steps > 1.9) and np.all(steps < 2.3)
    k = len(kd.ids) // 2
    occ = kd.occupancy[k]
    assert occ.shape == (40, 120) and set(np.unique(occ)) <= {0.0, 1.0} and not occ[:2].any()
    # The left wall (REP-103 +90 deg = clockwise 270 deg) is sector 90, ring of its distance.
    d_left = WALL_Y[0] - kd.poses[k, 1]
    assert occ[int(d_left / 2), 89:92].any()
    assert kd.max_height[k].max() == pytest.approx(15.0, abs=0.3)  # the roof line counts for Scan Context
    assert kd.radar[k].max() > 0 and kd.radar.shape == kd.occupancy.shape


def test_existing_output_needs_force_and_is_replaced_whole(session, tmp_path):
    out = tmp_path / "map"
    out.mkdir()
    (out / "map.yaml").write_text("old")
    with pytest.raises(BadInputError, match="--force"):
        _cli(session, out)
    assert (out / "map.yaml").read_text() == "old"
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text("resolution_m: 0.5\nband: {z_min_m: -1.5, z_max_m: 0.0}\nkeyframe_spacing_m: 5.0\n")
    assert _cli(session, out, "--force", "--config", str(cfg)) == 0
    store = MapStore(out)
    assert store.grid.resolution_m == 0.5 and store.meta["height_band"]["z_max_m"] == 0.0
    assert 23 <= len(store.keyframes()[0]) <= 25
    cfg.write_text("resolution: 0.5\n")
    with pytest.raises(BadInputError, match="unknown parameter 'resolution'"):
        _cli(session, tmp_path / "other", "--config", str(cfg))
    with pytest.raises(BadInputError, match="does not exist"):
        _cli(tmp_path / "nosession", tmp_path / "other")
    assert not (tmp_path / "other").exists()


def test_failed_build_leaves_nothing(tmp_path):
    def frames():
        yield LidarSweep(0, np.zeros((10, 4), np.float32), Pose2())
        raise BadInputError("lidar message at 1 ns: corrupt")

    with pytest.raises(BadInputError, match="corrupt"):
        build_map_from_frames(frames(), tmp_path / "map", Pose2(), 1.8, 1.8, progress=False)
    assert list(tmp_path.iterdir()) == []


def test_memory_bounded_on_a_long_drive_that_returns(tmp_path):
    """A 2 km out-and-back: tiles far behind leave memory and are merged back when revisited."""
    world_pts = np.c_[np.arange(1.0, 999.0, 0.25), np.full(3992, 8.0), np.full(3992, 2.0)].astype(np.float32)

    def frames():
        for k in range(400):  # 5 m steps out to 1000 m and back
            x = 5.0 * k if k < 200 else 5.0 * (399 - k)
            pose = Pose2(x, 0.0, 0.0 if k < 200 else math.pi)
            near = world_pts[np.abs(world_pts[:, 0] - x) < 60]
            local = near.copy()
            local[:, :2] = pose.inverse().transform_points(near[:, :2])
            local[:, 2] -= 1.8
            yield LidarSweep(k * 100_000_000, local, pose)

    cfg = MapBuildConfig(flush_after_scans=20, submap=SubmapConfig(radius_m=40.0, max_range_m=40.0))
    rep = build_map_from_frames(frames(), tmp_path / "map", Pose2(), 1.8, 1.8, cfg, progress=False)
    assert rep.tiles == 10 and rep.peak_resident_tiles <= 5 and rep.tile_reloads >= 5
    store = MapStore(tmp_path / "map")
    g = store.occupancy_grid_window(500.0, 8.0, 20.0, 0.25)
    assert (g.data[g.height // 2, 5:-5] == 100).all()  # hits from both passes merged, saturated


def test_keyframe_submaps_respect_heading_change():
    """Scans after a 180-degree turn are not part of the submaps before it (REFERENCE.md: < 90 deg)."""
    def scans():
        for k in range(60):
            x = float(k) if k < 30 else float(59 - k)
            pose = Pose2(x, 0.0, 0.0 if k < 30 else math.pi)
            # Outbound scans see a wall at y = +10; inbound ones a wall at y = -10 (seen on their right).
            ys = 10.0 if k < 30 else -10.0
            pts = np.c_[np.arange(-30.0, 60.0, 0.25), np.full(360, ys), np.full(360, 2.0)].astype(np.float32)
            yield k, pose, pts, pts

    kfs = list(keyframe_submaps(scans(), 5.0, SubmapConfig(radius_m=40.0, chunk_length_m=2.0)))
    first = kfs[1]  # outbound at x = 5: only the +10 m wall, on its left (sector ~ 270 deg / 3)
    assert first.pose.yaw == 0.0
    left = first.occupancy[:, 60:].sum()
    right = first.occupancy[:, :60].sum()
    assert left > 0 and right == 0
    # Exactly the outbound wall's voxels seen from (5, 0): the inbound scans add nothing.
    vox = voxel_downsample(np.c_[np.arange(-30.0, 60.0, 0.25), np.full(360, 10.0), np.full(360, 2.0)], 0.5)
    ref = ring_sector_occupancy(vox[:, :2] - [5.0, 0.0])
    assert np.array_equal(first.occupancy, ref)


def test_keyframes_follow_the_trajectory_when_lidar_is_sparse(tmp_path):
    """Lidar at 2 Hz (5 m apart) with 20 Hz ground truth: keyframes are still every 2 m."""
    world = street_points()
    gt = list(drive(400, rate=20.0))  # 20 Hz, 10 m/s, ~200 m
    stamps = np.array([s for s, _ in gt])
    poses = np.array([p.as_array() for _, p in gt])
    sweeps = (LidarSweep(s, lidar_sweep(world, p), p) for s, p in gt[::10])
    rep = build_map_from_frames(sweeps, tmp_path / "map", EXT, LIDAR_H, LIDAR_H, progress=False,
                                trajectory=(stamps, poses))
    kd = MapStore(tmp_path / "map").keyframe_data()
    assert rep.frames == 40 and 98 <= rep.keyframes <= 101
    steps = np.hypot(*np.diff(kd.poses[:, :2], axis=0).T)
    assert np.allclose(steps, 2.0, atol=0.05)
    # A keyframe between two sweeps still sees the left wall in its submap.
    k = 51
    assert kd.occupancy[k][int((WALL_Y[0] - kd.poses[k, 1]) / 2), 88:93].any()


def test_radar_frames_argument_fills_keyframes_with_nearest_scan(tmp_path):
    """build_map_from_frames(radar_frames=...) (scans with stamp_ns) gives each keyframe the nearest scan."""
    world = street_points()
    gt = list(drive(60))
    sweeps = [LidarSweep(s, lidar_sweep(world, p), p) for s, p in gt]

    class Frame:
        def __init__(self, stamp_ns, scan):
            self.stamp_ns, self.scan = stamp_ns, scan

    radar = [Frame(s, radar_scan(p, s)) for s, p in gt[::4]]
    build_map_from_frames(iter(sweeps), tmp_path / "map", EXT, LIDAR_H, LIDAR_H, progress=False,
                          radar_frames=iter(radar))
    kd = MapStore(tmp_path / "map").keyframe_data()
    stamps = np.array([s for s, _ in gt])
    for k in (0, len(kd.ids) // 2, len(kd.ids) - 1):
        # Keyframes sit at sweep poses here; find that sweep, then the radar scan nearest to it.
        i = int(np.argmin(np.hypot(*(np.array([p.as_array()[:2] for _, p in gt]) - kd.poses[k, :2]).T)))
        j = int(np.argmin(np.abs(np.array([f.stamp_ns for f in radar]) - stamps[i])))
        assert np.array_equal(kd.radar[k], radar[j].scan.to_ring_sector(40, 120, 80.0))


def test_rll_build_map_bad_input_is_one_line_and_nonzero(session, tmp_path):
    import subprocess
    import sys

    out = tmp_path / "map"
    out.mkdir()
    (out / "map.yaml").write_text("existing")
    for args, needle in [([str(tmp_path / "nope"), "--out", str(tmp_path / "m2")], "does not exist"),
                         ([str(session), "--out", str(out)], "--force")]:
        p = subprocess.run([sys.executable, "-m", "radar_lidar_loc.cli", "build-map", *args],
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 2
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("rll: error:") and needle in lines[0]
    assert not (tmp_path / "m2").exists() and (out / "map.yaml").read_text() == "existing"
