"""Simulator throughput: radar and lidar scans per second in the urban world."""

from __future__ import annotations


def register(bench, timeit) -> None:
    @bench("simulator")
    def bench_simulator() -> dict:
        import numpy as np

        from radar_lidar_loc.sim.samples import SampleGenerator

        gen = SampleGenerator("urban", 1001)
        rng = np.random.default_rng(0)
        poses = [gen.random_road_pose(rng) for _ in range(8)]
        it = iter(range(10**9))
        radar = timeit(lambda: gen.radar_scan(poses[next(it) % 8], velocity=(8.0, 0.0, 0.05)), repeat=6, warmup=1)
        lidar = timeit(lambda: gen.lidar_scan(poses[next(it) % 8]), repeat=6, warmup=1)
        return {
            "radar scan 400 x 3768": radar,
            "lidar scan 32 beams": lidar,
            "radar scans per second": round(1000.0 / radar["median_ms"], 2),
            "lidar scans per second": round(1000.0 / lidar["median_ms"], 2),
        }
