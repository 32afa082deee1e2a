"""`rll eval tracking --map MAP --query SESSION --json FILE --tum FILE`.

Runs the `Localizer` over every radar frame of the query session (global localization for the
initial pose and for relocalization, then tracking), and in the same pass its baselines:
`odometry_only` (dead reckoning from the same initial pose) and `handcrafted` (the same search on
the raw radar BEV against the occupancy map, no learning). Writes the contract-3 JSON, the
estimate as TUM (`--tum`), the ground truth as TUM beside it (`<tum stem>_ground_truth<suffix>`),
each baseline's TUM (`<tum stem>_<method><suffix>`), and `<json stem>_errors.png` (error over
time) and `<json stem>_trajectory.png`. Frames without an estimate (before initialisation)
count as lost frames; RMSEs are over the frames with an estimate.

Query drives may leave the mapped streets (the simulator's query drive passes places the map
drive never saw). Besides the whole-drive numbers, each method's `on_map` entry (an addition to
contract 3) gives the RMSEs over the frames whose true position lies within `--on-map-m` (20 m)
of the map drive's path (its keyframes), and the top-level `frames_on_map` counts them.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

from radar_lidar_loc.errors import BadInputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--map", required=True, type=Path, help="map store directory")
    parser.add_argument("--query", required=True, type=Path, help="query session bag directory")
    parser.add_argument("--json", required=True, type=Path, help="metrics JSON to write")
    parser.add_argument("--tum", required=True, type=Path, help="TUM trajectory of the shared-embedding localizer")
    parser.add_argument("--config", type=Path, help="YAML with LocalizerConfig fields (e.g. config/tracker.yaml's "
                                                    "tracker.ros__parameters.localizer section as a plain mapping)")
    parser.add_argument("--weights", type=Path, help="tracking weights (default: the shipped ones)")
    parser.add_argument("--global-weights", type=Path, help="place-recognition weights (default: the shipped ones)")
    parser.add_argument("--initial", choices=["global", "ground_truth"], default="global",
                        help="initial pose from global localization (default) or the first ground-truth pose")
    parser.add_argument("--methods", nargs="+", default=["shared_embedding", "odometry_only", "handcrafted"],
                        help="methods to run (the first is the one written to --tum)")
    parser.add_argument("--max-frames", type=int, default=0, help="stop after this many frames (0 = all)")
    parser.add_argument("--on-map-m", type=float, default=20.0,
                        help="frames within this distance (m) of the map drive's path count as on the map")
    parser.add_argument("--force", action="store_true", help="overwrite existing outputs")


def run(args: argparse.Namespace) -> int:
    import dataclasses

    import numpy as np
    from tqdm import tqdm

    from radar_lidar_loc.config import load_config
    from radar_lidar_loc.datasets.session import Session
    from radar_lidar_loc.evaluation.metrics import path_length, pose_errors, rmse, runtime_summary
    from radar_lidar_loc.evaluation.plots import plot_errors_over_time, plot_trajectories
    from radar_lidar_loc.evaluation.tum import write_tum
    from radar_lidar_loc.mapping.store import MapStore
    from radar_lidar_loc.nn.weights import set_threads
    from radar_lidar_loc.tracking.localizer import METHODS, Localizer, LocalizerConfig

    for m in args.methods:
        if m not in METHODS:
            raise BadInputError(f"unknown method '{m}': use {', '.join(METHODS)}")
    tum: Path = args.tum
    gt_tum = tum.with_name(tum.stem + "_ground_truth" + tum.suffix)
    outputs = [args.json, tum, gt_tum]
    for p in outputs:
        if p.exists() and not args.force:
            raise BadInputError(f"{p} exists: pass --force to overwrite it")
    set_threads()
    store = MapStore(args.map)
    session = Session(args.query)
    base_cfg = load_config(LocalizerConfig, args.config) if args.config else LocalizerConfig()
    if args.weights:
        base_cfg = dataclasses.replace(base_cfg, weights=str(args.weights))
    gl = None
    if args.initial == "global":
        from radar_lidar_loc.place_recognition.localizer import GlobalLocalizer

        gl = GlobalLocalizer(store, weights=args.global_weights)
    e = session.info.base_to_radar
    locs = {}
    for i, m in enumerate(args.methods):
        cfg = dataclasses.replace(base_cfg, method=m)
        locs[m] = Localizer(store, cfg, gl if i == 0 else None, base_to_radar=e)
    main = args.methods[0]
    # Baselines start when the main method starts, from its initial pose; then they relocalize
    # through the same global localizer as the main method.
    records = {m: {"stamp": [], "pose": [], "gt": [], "ms": [], "lost": 0, "priors": {}} for m in args.methods}
    gt_stamps, gt_poses = [], []
    n_frames = 0
    total = len(session) if args.max_frames <= 0 else min(len(session), args.max_frames)
    for frame in tqdm(session.radar_frames(), total=total, desc="tracking", unit="scan"):
        if args.max_frames > 0 and n_frames >= args.max_frames:
            break
        n_frames += 1
        if frame.gt is None:
            continue
        gt_stamps.append(frame.stamp_ns)
        gt_poses.append(frame.gt.as_array())
        if args.initial == "ground_truth" and not locs[main].initialized:
            for loc in locs.values():
                loc.set_initial_pose(frame.gt, np.diag([0.25, 0.25, math.radians(1.0) ** 2]))
        for m, loc in locs.items():
            was = loc.initialized
            res = loc.process(frame.stamp_ns, frame.scan, frame.odom)
            rec = records[m]
            if res is None:
                rec["lost"] += 1
                continue
            if m == main and not was and gl is not None:
                for other in args.methods[1:]:
                    locs[other].global_localizer = gl if other != "odometry_only" else None
                    locs[other].set_initial_pose(res.pose, res.covariance)
            rec["stamp"].append(frame.stamp_ns)
            rec["pose"].append(res.pose.as_array())
            rec["gt"].append(frame.gt.as_array())
            rec["ms"].append(res.runtime_ms)
            rec["lost"] += int(res.status == "lost")
            if res.motion_prior:
                rec["priors"][res.motion_prior] = rec["priors"].get(res.motion_prior, 0) + 1
    if not gt_poses:
        raise BadInputError(f"{args.query} has no radar frames with ground truth: cannot evaluate")
    gt_arr = np.asarray(gt_poses)
    prov = getattr(session.info, "provenance", None) or {}
    name = Path(args.query).resolve().name
    if "world" in prov and "seed" in prov:  # simulated: say which world and drive
        name = f"{prov['world']}-seed{prov['seed']}-{prov.get('role', name)}"
    from scipy.spatial import cKDTree

    tree = cKDTree(store.keyframe_data().poses[:, :2])
    on_map_stamps = {int(t) for t, d in zip(gt_stamps, tree.query(gt_arr[:, :2])[0], strict=True)
                     if d <= args.on_map_m}
    result = {"sequence": name,
              "frames": len(gt_poses), "distance_m": round(path_length(gt_arr), 2),
              "frames_on_map": len(on_map_stamps), "methods": {}}
    series, trajs = {}, {}
    t0 = gt_stamps[0]
    for m in args.methods:
        rec, loc = records[m], locs[m]
        est = np.asarray(rec["pose"]).reshape(-1, 3)
        gt = np.asarray(rec["gt"]).reshape(-1, 3)
        et, er = pose_errors(est, gt) if len(est) else (np.zeros(0), np.zeros(0))
        result["methods"][m] = {
            "rmse_translation_m": round(rmse(et), 4), "rmse_rotation_deg": round(rmse(er), 4),
            "max_translation_error_m": round(float(et.max()), 4) if len(et) else float("nan"),
            "lost_frames": int(rec["lost"]), "relocalizations": int(loc.relocalizations),
            "runtime_ms": runtime_summary(rec["ms"]),
            "motion_priors": dict(sorted(rec["priors"].items())),  # what predicted the scans (frames)
        }
        on = np.array([int(t) in on_map_stamps for t in rec["stamp"]], dtype=bool)
        result["methods"][m]["on_map"] = {"frames": int(on.sum()), "rmse_translation_m": round(rmse(et[on]), 4),
                                          "rmse_rotation_deg": round(rmse(er[on]), 4)}
        series[m] = ((np.asarray(rec["stamp"]) - t0) * 1e-9, et, er)
        trajs[m] = est
    args.json.parent.mkdir(parents=True, exist_ok=True)
    tum.parent.mkdir(parents=True, exist_ok=True)
    for m in args.methods:
        path = tum if m == main else tum.with_name(f"{tum.stem}_{m}{tum.suffix}")
        write_tum(path, np.asarray(records[m]["stamp"], dtype=np.int64), np.asarray(records[m]["pose"]).reshape(-1, 3))
    write_tum(gt_tum, np.asarray(gt_stamps, dtype=np.int64), gt_arr)
    stem = args.json.with_suffix("")
    plot_errors_over_time(f"{stem}_errors.png", series, f"{result['sequence']}: error over time")
    plot_trajectories(f"{stem}_trajectory.png", gt_arr, trajs, result["sequence"])
    tmp = args.json.with_name(args.json.name + ".tmp")
    tmp.write_text(json.dumps(result, indent=2))
    os.replace(tmp, args.json)
    print(f"{'method':<18} {'RMSE m':>8} {'RMSE deg':>9} {'max m':>8} {'lost':>6} {'reloc':>6} {'ms med':>7}"
          f"   on the map ({result['frames_on_map']} of {result['frames']} frames): RMSE m / deg", file=sys.stderr)
    for m, r in result["methods"].items():
        print(f"{m:<18} {r['rmse_translation_m']:>8.3f} {r['rmse_rotation_deg']:>9.3f} "
              f"{r['max_translation_error_m']:>8.2f} {r['lost_frames']:>6} {r['relocalizations']:>6} "
              f"{r['runtime_ms']['median']:>7.1f}   {r['on_map']['rmse_translation_m']:.3f} / "
              f"{r['on_map']['rmse_rotation_deg']:.3f}", file=sys.stderr)
    return 0
