"""`make bench` group "real_oxford": the whole method on real Oxford radar and a real lidar map.

`radar_lidar_loc.evaluation.real_data`: the co-registered sample converted three times (no
odometry, wheel-like odometry simulated from the ground truth, perfect odometry), one map from its
lidar, `rll eval tracking` from the global and from a given initial pose, the shared embedding,
the handcrafted matcher and odometry alone in the same run. Accuracy, not only time: RMSE (m, deg)
and lost frames per setting; the per-scan median time of each method rides along.
"""

from __future__ import annotations


def register(bench, timeit) -> None:
    @bench("real_oxford")
    def bench_real_oxford() -> dict:
        import tempfile
        from pathlib import Path

        from radar_lidar_loc.evaluation.real_data import format_table, run_real_oxford

        with tempfile.TemporaryDirectory(prefix="rll-real-oxford-") as tmp:
            result = run_real_oxford(work=Path(tmp))
        print(format_table(result))
        return {f"{key}: {m}": {k: v for k, v in r.items() if k != "motion_priors"}
                for key, methods in result["runs"].items() for m, r in methods.items()}
