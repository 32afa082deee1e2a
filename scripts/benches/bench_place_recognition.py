"""Place-recognition query time: the network on a real radar scan, and the descriptor search, exact
and approximate (FAISS), against synthetic keyframe databases of 1, 10, 100 and 1000 km (one
keyframe every 2 m; `place_recognition.scaling`). The 1000 km database takes ~2 GB of memory."""

from __future__ import annotations

KMS = (1, 10, 100, 1000)


def register(bench, timeit) -> None:
    @bench("place_recognition")
    def bench_place_recognition() -> dict:

        import numpy as np

        from radar_lidar_loc.place_recognition.approximate import faiss_available
        from radar_lidar_loc.place_recognition.localizer import EmbeddingModel
        from radar_lidar_loc.place_recognition.scaling import benchmark_search
        from radar_lidar_loc.radar import PolarScan
        from radar_lidar_loc.sample_data import OXFORD_SAMPLE

        oxford = OXFORD_SAMPLE / "radar"
        scan = PolarScan.from_oxford_png(sorted(oxford.glob("*.png"))[0])
        model = EmbeddingModel()
        img = scan.to_ring_sector()
        out = {
            "radar ring x sector image": timeit(lambda: scan.to_ring_sector()),
            "shared U-Net + |FFT| descriptor (1 scan)": timeit(lambda: model.describe(img[None].astype(np.float32))),
        }
        ann = faiss_available()
        for km in KMS:
            n = km * 500
            r = benchmark_search(n, approximate=ann)
            e = r["exact"]
            out[f"search exact, {km} km ({n} keyframes)"] = {
                "median_ms": e["median_ms"], "p95_ms": e["p95_ms"], "n": 50,
                "bytes_per_keyframe": round(e["bytes_per_keyframe"])}
            if ann:
                a = r["approximate"]
                out[f"search approximate, {km} km ({n} keyframes)"] = {
                    "median_ms": a["median_ms"], "p95_ms": a["p95_ms"], "n": 50,
                    "top1_as_exact_pct": round(a["top1_agree_pct"], 1),
                    "top10_as_exact_pct": round(a["top10_recall_pct"], 1),
                    "bytes_per_keyframe": round(a["bytes_per_keyframe"]), "build_s": round(a["build_s"], 1)}
        if not ann:
            out["search approximate"] = "skipped: FAISS is not installed (pip install faiss-cpu)"
        return out
