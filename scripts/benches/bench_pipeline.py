"""`make bench` group "pipeline": the core localizer per scan and the verification of a global
answer, on one thread (a node's), through the public API only, so that `--baseline REV`
runs the same measurement on an earlier implementation (scripts/bench.py).

Per scan: `Localizer.process` over the first 200 scans of the bench drive (`drive_data`), from
the true first pose, once with the drive's wheel odometry and once without (radar odometry);
`prepare_next` (the next scan's map window, between scans, where the implementation has it) is
timed apart. The scans are read from the session bag one at a time as they are processed and
dropped after, as the tracker node receives and frees each message: holding all 200 decoded
scans (6 MB each) in a list, as this bench did until 2026-12-24, fragments the heap so that the
matcher's per-scan buffers land on fresh pages (~970 page faults a scan), which cost 9 ms of the
median and 17 ms of the p95 (docs/performance.md). Verification: 12 scans spread over the drive,
the place-recognition answer (top 15 places) checked by the tracker's verifier, its precomputed
map windows set up first as the nodes do at start-up (`HypothesisVerifier.prepare`, timed apart:
the embedding of every window the first time, reading the map store's cache after), and once
more with every place's window fetched and embedded (`precomputed_px` 0: what the tracker fed by
`map_server` runs, its `/map/local` having no keyframes).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

SCANS = 200
QUERIES = 12


def _stats(ms: list[float], **extra) -> dict:
    return {"median_ms": float(np.median(ms)), "p95_ms": float(np.percentile(ms, 95)), "n": len(ms), **extra}


def register(bench, timeit) -> None:
    @bench("pipeline")
    def bench_pipeline() -> dict:
        from benches.drive_data import bench_drive
        from radar_lidar_loc import Localizer, MapStore, Session
        from radar_lidar_loc.nn.weights import set_threads
        from radar_lidar_loc.place_recognition.localizer import GlobalLocalizer
        from radar_lidar_loc.tracking.localizer import LocalizerConfig, make_verifier

        set_threads(1)
        query, map_dir = bench_drive()
        session = Session(query)
        ext = session.info.base_to_radar
        store = MapStore(map_dir)
        out: dict = {"drive": {"query": str(query), "map": str(map_dir), "scans": 0}}
        for mode in ("with wheel odometry", "without odometry (radar odometry)"):
            loc = Localizer(store, global_localizer=None, base_to_radar=ext)
            loc.warm_up()
            prepare = getattr(loc, "prepare_next", None)
            ms, prep_ms, err = [], [], []
            scans = 0
            for _, f in zip(range(SCANS), session.radar_frames(), strict=False):
                if f.gt is None:
                    continue
                if not scans:
                    loc.set_initial_pose(f.gt)
                scans += 1
                frame = f if mode.startswith("with ") else dataclasses.replace(f, odom=None)
                t0 = time.perf_counter()
                res = loc.process(frame)
                t1 = time.perf_counter()
                if prepare is not None:
                    prepare()
                    prep_ms.append((time.perf_counter() - t1) * 1e3)
                ms.append((t1 - t0) * 1e3)
                err.append(res.pose.distance(f.gt))
                del f, frame  # the scan is freed before the next is read, as in the node
            rmse = float(np.sqrt(np.mean(np.square(err))))
            out[f"Localizer.process per scan, {mode}"] = _stats(ms[5:], rmse_m=round(rmse, 3))
            if prep_ms:
                out[f"prepare_next between scans, {mode}"] = _stats(prep_ms[5:])
        out["drive"]["scans"] = scans
        loc = None
        cfg = LocalizerConfig()
        verifier = make_verifier(store, cfg, ext)
        prepare = getattr(verifier, "prepare", None)  # as the nodes do at start-up, where the code has it
        if prepare is not None:
            t0 = time.perf_counter()
            prepare(embed=True)
            windows = getattr(verifier, "windows", None)
            out["verification set-up at start-up (the map's precomputed windows)"] = {
                "median_ms": (time.perf_counter() - t0) * 1e3, "p95_ms": (time.perf_counter() - t0) * 1e3, "n": 1,
                "anchors": len(windows) if windows is not None else 0,
                "embedded_now": windows.embedded if windows is not None else 0}
        gl = GlobalLocalizer(store)
        step = max(1, scans // QUERIES)
        with_gt = (f for _, f in zip(range(SCANS), session.radar_frames(), strict=False) if f.gt is not None)
        queries = [f for k, f in enumerate(with_gt) if k % step == 0][:QUERIES]
        ms, verified, right = [], 0, 0
        answers = [gl.localize(f.scan, ext) for f in queries]  # the descriptor's, for both verifiers below
        for f, gp in zip(queries, answers, strict=True):
            t0 = time.perf_counter()
            v = verifier.verify(f.scan, gp)
            ms.append((time.perf_counter() - t0) * 1e3)
            verified += int(v.accepted)
            right += int(v.accepted and v.pose.distance(f.gt) < 3.0)
        places = len(verifier.hypotheses(gp))
        out[f"verification of a global answer ({places} places)"] = _stats(
            ms, verified=f"{verified} of {len(ms)}", right_within_3m=right)
        if any(f.name == "precomputed_px" for f in dataclasses.fields(cfg.verification)):
            # The tracker fed by map_server verifies on `/map/local`, which has no keyframes: every
            # place's window is fetched and embedded (the precomputed windows need the map store).
            # Measured here on the map store with them turned off: the same fetch-and-embed path,
            # the window read from the store instead of from the `/map/local` grid.
            fetched = make_verifier(store, dataclasses.replace(
                cfg, verification=dataclasses.replace(cfg.verification, precomputed_px=0)), ext)
            ms, verified = [], 0
            for f, gp in zip(queries, answers, strict=True):
                t0 = time.perf_counter()
                verified += int(fetched.verify(f.scan, gp).accepted)
                ms.append((time.perf_counter() - t0) * 1e3)
            out[f"verification of a global answer ({places} places), windows fetched (the tracker as shipped)"] = \
                _stats(ms, verified=f"{verified} of {len(ms)}")
        set_threads()
        return out
