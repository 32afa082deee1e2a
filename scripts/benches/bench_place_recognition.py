"""Place-recognition query time: the network on a real radar scan, and the descriptor search
against synthetic databases of 1, 10 and 100 km of keyframes (one every 2 m)."""

from __future__ import annotations


def register(bench, timeit) -> None:
    @bench("place_recognition")
    def bench_place_recognition() -> dict:

        import numpy as np
        import torch

        from radar_lidar_loc.place_recognition.index import benchmark_search
        from radar_lidar_loc.place_recognition.localizer import EmbeddingModel
        from radar_lidar_loc.radar import PolarScan
        from radar_lidar_loc.sample_data import OXFORD_SAMPLE

        oxford = OXFORD_SAMPLE / "radar"
        scan = PolarScan.from_oxford_png(sorted(oxford.glob("*.png"))[0])
        model = EmbeddingModel()
        img = scan.to_ring_sector()
        with torch.no_grad():
            out = {
                "radar ring x sector image": timeit(lambda: scan.to_ring_sector()),
                "shared U-Net + |FFT| descriptor (1 scan)": timeit(lambda: model.describe(img[None].astype(np.float32))),
            }
        for km in (1, 10, 100):
            r = benchmark_search(km * 500)
            out[f"descriptor search, {km} km database ({km * 500} keyframes)"] = {
                "median_ms": r["median_ms"], "p95_ms": r["p95_ms"], "n": 50}
        return out
