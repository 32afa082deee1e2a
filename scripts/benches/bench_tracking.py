"""`make bench` group "tracking": the core localizer's per-scan path on the real Oxford scans.

Per scan the localizer runs: motion-compensated radar BEV (256 px at 0.5 m), the shared U-Net on
it, the FFT search over 25 x 25 x 9 candidates against an already embedded map window, and the
EKF update. A new map window (384 px) is embedded only every ~16 m / 20 deg; it is timed apart.
The previous scan's BEV stands in for the map window (no lidar in the sample), as in
`rll eval radar-odometry`.
"""

from __future__ import annotations

import numpy as np


def register(bench, timeit) -> None:
    @bench("tracking")
    def bench_tracking() -> dict:

        from radar_lidar_loc.geometry import Pose2
        from radar_lidar_loc.nn.weights import set_threads
        from radar_lidar_loc.radar import PolarScan
        from radar_lidar_loc.tracking.bev import radar_bev
        from radar_lidar_loc.tracking.filter import PoseEKF
        from radar_lidar_loc.tracking.localizer import LocalizerConfig
        from radar_lidar_loc.tracking.matcher import Matcher, RawEmbedder
        from radar_lidar_loc.tracking.scan_matching import make_embedder

        set_threads()
        from radar_lidar_loc.sample_data import OXFORD_SAMPLE

        oxford = OXFORD_SAMPLE / "radar"
        scans = [PolarScan.from_oxford_png(p) for p in sorted(oxford.glob("*.png"))[:4]]
        cfg = LocalizerConfig()
        out = {}
        for name, emb in (("shared_embedding", make_embedder(cfg)), ("handcrafted", RawEmbedder())):
            m = Matcher(emb, cfg.matcher)
            window = radar_bev(scans[0], 0.5, cfg.matcher.anchor_px, (8.0, 0.0, 0.02))
            m.set_map(window, Pose2())
            ekf = PoseEKF(cfg.filter)
            ekf.initialize(Pose2(), np.diag([1.0, 1.0, 0.01]))
            it = iter(range(10**9))

            def per_scan(m=m, ekf=ekf, it=it):
                s = scans[1 + next(it) % 3]
                bev = radar_bev(s, 0.5, cfg.matcher.radar_px, (8.0, 0.0, 0.02))
                r = m.match(bev, Pose2(2.0, 0.0, 0.0))
                ekf.predict((2.0, 0.0, 0.0))
                ekf.update(r.pose, r.covariance, gate=False)

            out[f"{name}: per scan (BEV + embed + search + EKF)"] = timeit(per_scan, repeat=20)
            # The stages of one scan, timed apart (search = match minus the radar embedding).
            s1 = scans[1]
            bev1 = radar_bev(s1, 0.5, cfg.matcher.radar_px, (8.0, 0.0, 0.02))
            out[f"{name}: stage radar BEV (motion-compensated)"] = timeit(
                lambda s1=s1: radar_bev(s1, 0.5, cfg.matcher.radar_px, (8.0, 0.0, 0.02)), repeat=20)
            out[f"{name}: stage radar embedding"] = timeit(lambda emb=emb, b=bev1: emb.embed(b, "radar"), repeat=20)
            out[f"{name}: stage embedding + candidate search"] = timeit(
                lambda m=m, b=bev1: m.match(b, Pose2(2.0, 0.0, 0.0)), repeat=20)
            r1 = m.match(bev1, Pose2(2.0, 0.0, 0.0))

            def filter_step(ekf=ekf, r1=r1):
                ekf.predict((2.0, 0.0, 0.0))
                ekf.update(r1.pose, r1.covariance, gate=False)

            out[f"{name}: stage EKF predict + update"] = timeit(filter_step, repeat=50)
            out[f"{name}: embed a 384 px map window"] = timeit(lambda m=m, w=window: m.set_map(w, Pose2()), repeat=5)
        return out
