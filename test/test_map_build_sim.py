"""build-map on simulated urban lidar: the built map agrees with the simulator's ground-truth map."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from radar_lidar_loc.datasets.session import SessionInfo, SessionWriter
from radar_lidar_loc.mapping import MapStore, build_map


@pytest.mark.slow
def test_built_map_matches_simulator_ground_truth(tmp_path):
    from radar_lidar_loc.sim.samples import SampleGenerator

    gen = SampleGenerator("urban", 3)
    start = gen.random_road_pose(np.random.default_rng(4))
    poses = gen.road_poses_near(start, 60.0, 2.0, np.pi / 2)  # ~120 m of street, 2 m apart
    info = SessionInfo(radar=gen.radar_params, base_to_radar=gen.base_to_radar, base_to_lidar=gen.base_to_lidar,
                       lidar={"mount_z_m": gen.lidar_params.mount_height_m},
                       provenance={"radar_mount_z_m": gen.radar_model.mount_height_m})
    cars = gen.cars(0, t_s=0.0, near=start)  # the mapping day's parked cars, no random traffic
    session = tmp_path / "session"
    with SessionWriter(session, info) as w:
        for k, p in enumerate(poses):
            stamp = 10**9 + k * 200_000_000
            w.write_ground_truth(stamp, p)
            w.write_lidar(stamp, gen.lidar_scan(p, cars=cars, rng=np.random.default_rng(k)))
    rep = build_map(session, tmp_path / "map", progress=False)
    assert rep.frames == len(poses) and rep.keyframes >= len(poses) - 2
    store = MapStore(tmp_path / "map")
    assert store.meta["height_band"]["radar_height_m"] == gen.radar_model.mount_height_m

    # Compare on the built map's extent, 0.25 m cells (the world raster's resolution).
    res = gen.world.resolution_m
    assert res == store.grid.resolution_m
    xs = np.array([p.x for p in poses])
    ys = np.array([p.y for p in poses])
    cx, cy = float(xs.mean()), float(ys.mean())
    g = store.occupancy_grid_window(cx, cy, 160.0, res)
    built = g.data >= 50
    truth = gen.map_raster()
    i0, j0 = int(round(g.origin_y / res)), int(round(g.origin_x / res))
    gt = truth[i0:i0 + g.height, j0:j0 + g.width].astype(np.uint8)  # row i = y, column j = x
    assert gt.shape == built.shape and gt.any()
    # Precision: built cells with a ground-truth cell within 0.5 m (lidar noise, 0.25 m quantisation).
    near_gt = cv2.dilate(gt, np.ones((5, 5), np.uint8)) > 0
    precision = (built & near_gt).sum() / max(1, built.sum())
    # Recall over ground-truth cells within 30 m of the drive (occlusion hides some of the rest).
    drive_px = np.zeros_like(gt)
    for x, y in zip(xs, ys, strict=True):
        cv2.circle(drive_px, (int((x - g.origin_x) / res), int((y - g.origin_y) / res)), int(30 / res), 1, -1)
    near_built = cv2.dilate(built.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    target = (gt > 0) & (drive_px > 0)
    recall = (target & near_built).sum() / max(1, target.sum())
    print(f"built map vs ground truth: precision {precision:.3f}, recall within 30 m {recall:.3f}")
    assert precision > 0.9
    assert recall > 0.6
