"""`make bench` group "tracking": the per-scan path of the core localizer, stage by stage, on the
real Oxford scans, on one torch thread (a node's; docs/performance.md holds the profile).

Per scan the localizer runs: motion-compensated radar BEV (256 px at 0.5 m), the shared U-Net on
it, the FFT search over 25 x 25 x 9 candidates against an already embedded map window (its radar
side: the rotated embeddings and their spectra; its map side: the window crop's spectra, the
products and the inverse transforms), the posterior with its peak and covariance, and the EKF
update. A new map window (fetch from the map store, 384 px, and its embedding) is needed every
~16 m / 20 deg; it is timed apart. The previous scan's BEV stands in for the map window in the
search (no lidar map in the sample), as in `rll eval radar-odometry`; the window fetch reads the
bench drive's map store (`drive_data`). The message stages are those of a radar scan between the
driver and the tracker: building the Image, serializing it (publisher), deserializing it and
decoding it (subscriber).
"""

from __future__ import annotations

import numpy as np


def register(bench, timeit) -> None:
    @bench("tracking")
    def bench_tracking() -> dict:
        from rclpy.serialization import deserialize_message, serialize_message
        from sensor_msgs.msg import Image

        from benches.drive_data import bench_drive
        from radar_lidar_loc.geometry import Pose2
        from radar_lidar_loc.mapping.store import MapStore
        from radar_lidar_loc.nn.weights import set_threads
        from radar_lidar_loc.radar import PolarScan, RadarParams
        from radar_lidar_loc.ros.conversions import image_msg_from_scan, scan_from_image_msg
        from radar_lidar_loc.sample_data import OXFORD_SAMPLE
        from radar_lidar_loc.tracking.bev import radar_bev
        from radar_lidar_loc.tracking.filter import PoseEKF
        from radar_lidar_loc.tracking.localizer import LocalizerConfig
        from radar_lidar_loc.tracking.map_window import MapView
        from radar_lidar_loc.tracking.matcher import Matcher, RawEmbedder, map_distances, posterior, refined_peak
        from radar_lidar_loc.tracking.scan_matching import make_embedder

        set_threads(1)
        scans = [PolarScan.from_oxford_png(p) for p in sorted((OXFORD_SAMPLE / "radar").glob("*.png"))[:4]]
        cfg = LocalizerConfig()
        mc = cfg.matcher
        vel = (8.0, 0.0, 0.02)
        out = {}
        msg = image_msg_from_scan(scans[1], stamp_ns=1)
        wire = serialize_message(msg)
        got = deserialize_message(wire, Image)
        out["message: build the Image (publisher)"] = timeit(lambda: image_msg_from_scan(scans[1], stamp_ns=1))
        out["message: serialize (publisher)"] = timeit(lambda: serialize_message(msg))
        out["message: deserialize (tracker)"] = timeit(lambda: deserialize_message(wire, Image))
        out["message: decode Image -> PolarScan (tracker)"] = timeit(
            lambda: scan_from_image_msg(got, "oxford", RadarParams()))
        _, map_dir = bench_drive()
        store = MapStore(map_dir)
        view = MapView(store, cfg.map_window)
        centre = Pose2.from_array(store.keyframes()[1][0])  # on the mapped street
        out["map window fetch, 384 px (map store, binarised)"] = timeit(
            lambda: view.window(centre, mc.anchor_px, mc.resolution_m), repeat=10)
        for name, emb in (("shared_embedding", make_embedder(cfg)), ("handcrafted", RawEmbedder())):
            m = Matcher(emb, mc)
            window = radar_bev(scans[0], 0.5, mc.anchor_px, vel)
            m.set_map(window, Pose2())
            ekf = PoseEKF(cfg.filter)
            ekf.initialize(Pose2(), np.diag([1.0, 1.0, 0.01]))
            it = iter(range(10**9))
            pred = Pose2(2.0, 0.0, 0.0)

            def per_scan(m=m, ekf=ekf, it=it, pred=pred):
                s = scans[1 + next(it) % 3]
                bev = radar_bev(s, 0.5, mc.radar_px, vel)
                r = m.match(bev, pred)
                ekf.predict((2.0, 0.0, 0.0))
                ekf.update(r.pose, r.covariance, gate=False)

            out[f"{name}: per scan (BEV + embed + search + EKF)"] = timeit(per_scan, repeat=20)
            s1 = scans[1]
            bev1 = radar_bev(s1, 0.5, mc.radar_px, vel)
            out[f"{name}: stage radar BEV (motion-compensated)"] = timeit(
                lambda s1=s1: radar_bev(s1, 0.5, mc.radar_px, vel), repeat=20)
            out[f"{name}: stage radar embedding"] = timeit(lambda m=m, b=bev1: m.embed_scan(b), repeat=20)
            scan_e = m.embed_scan(bev1)
            g = m.anchor.inverse() @ pred
            res = mc.resolution_m
            i_r, i_c = int(round(-g.x / res)), int(round(-g.y / res))
            placement = (g.yaw, (g.x + i_r * res, g.y + i_c * res))

            def radar_side_fresh(b=scan_e, placement=placement):
                b._sides.clear()
                b.side(*placement)

            out[f"{name}: stage search, radar side (rotations, spectra)"] = timeit(radar_side_fresh, repeat=20)
            side = scan_e.side(*placement)
            n = mc.fft_px
            lo_r, lo_c = (mc.anchor_px - n) // 2 + i_r, (mc.anchor_px - n) // 2 + i_c
            crop = m._map_side.crop(lo_r, lo_c, n)
            out[f"{name}: stage search, map side (crop spectra, products, inverse)"] = timeit(
                lambda side=side, crop=crop: map_distances(side, crop, mc), repeat=20)
            d = map_distances(side, crop, mc)
            temp = emb.temperature or 0.05

            def peak(d=d, temp=temp, phi=g.yaw):
                post = posterior(d, temp, phi, mc)
                refined_peak(d, post.offsets, mc)

            out[f"{name}: stage posterior, peak and covariance"] = timeit(peak, repeat=20)
            r1 = m.match(bev1, pred)

            def filter_step(ekf=ekf, r1=r1):
                ekf.predict((2.0, 0.0, 0.0))
                ekf.update(r1.pose, r1.covariance, gate=False)

            out[f"{name}: stage EKF predict + update"] = timeit(filter_step, repeat=50)
            out[f"{name}: embed a 384 px map window"] = timeit(lambda m=m, w=window: m.set_map(w, Pose2()), repeat=5)
        set_threads()
        return out
