"""`rll eval tracking --map MAP --query SESSION --json FILE --tum FILE`.

Runs the `Localizer` over every radar frame of the query session and its baselines in the same
pass (`evaluation.tracking.TrackingPipeline`: global localization for the initial pose and for
relocalization, then tracking; `odometry_only` and `handcrafted` beside it). Writes the contract-3
JSON (with the additions `frames_on_map` and per method `on_map` and `motion_priors`), the
estimate as TUM (`--tum`), the ground truth as TUM beside it (`<tum stem>_ground_truth<suffix>`),
each baseline's TUM (`<tum stem>_<method><suffix>`), and `<json stem>_errors.png` (error over
time) and `<json stem>_trajectory.png`; prints one line per method. With `--bag OUT`, also a
result bag of the main method (`evaluation.result_bag`: radar, map, estimate, ground truth,
diagnostics, TF) for Foxglove or RViz, written before the JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from radar_lidar_loc.errors import BadInputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--map", required=True, type=Path, help="map store directory")
    parser.add_argument("--query", required=True, type=Path, help="query session bag directory")
    parser.add_argument("--json", required=True, type=Path, help="metrics JSON to write")
    parser.add_argument("--tum", required=True, type=Path, help="TUM trajectory of the shared-embedding localizer")
    parser.add_argument("--config", type=Path,
                        help="the tracker node's params file (e.g. config/tracker.yaml as it is: its localizer.* "
                             "parameters are used), or a YAML mapping of LocalizerConfig fields")
    parser.add_argument("--weights", type=Path, help="tracking weights (default: the shipped ones)")
    parser.add_argument("--global-weights", type=Path, help="place-recognition weights (default: the shipped ones)")
    parser.add_argument("--initial", choices=["global", "ground_truth"], default="global",
                        help="initial pose from global localization (default) or the first ground-truth pose")
    parser.add_argument("--methods", nargs="+", default=["shared_embedding", "odometry_only", "handcrafted"],
                        help="methods to run (the first is the one written to --tum)")
    parser.add_argument("--max-frames", type=int, default=0, help="stop after this many frames (0 = all)")
    parser.add_argument("--on-map-m", type=float, default=20.0,
                        help="frames within this distance (m) of the map drive's path count as on the map")
    parser.add_argument("--bag", type=Path,
                        help="also write a result bag (rosbag2 directory, mcap) of the main method: radar (polar and "
                             "Cartesian), /map, /map/local, /radar_pose, /radar_odom, /ground_truth/pose, /diagnostics, "
                             "/tf; open it in Foxglove with config/foxglove_results.json, or ros2 bag play it for RViz")
    parser.add_argument("--force", action="store_true", help="overwrite existing outputs")


def run(args: argparse.Namespace) -> int:
    from radar_lidar_loc.config import load_config, section_of_params_file
    from radar_lidar_loc.datasets.session import Session
    from radar_lidar_loc.evaluation.result_bag import Estimate, write_result_bag
    from radar_lidar_loc.evaluation.tracking import TrackingEvalConfig, TrackingPipeline, TrackingResult
    from radar_lidar_loc.mapping.store import MapStore
    from radar_lidar_loc.tracking.localizer import LocalizerConfig

    localizer = (load_config(LocalizerConfig, section_of_params_file(args.config, "localizer")) if args.config
                 else LocalizerConfig())
    if args.weights:
        localizer = dataclasses.replace(localizer, weights=str(args.weights))
    cfg = TrackingEvalConfig(methods=tuple(args.methods), initial=args.initial, max_frames=args.max_frames,
                             on_map_m=args.on_map_m, global_weights=str(args.global_weights or ""),
                             localizer=localizer)
    for p in [*TrackingResult.output_paths(args.json, args.tum), *([args.bag] if args.bag else [])]:
        if p.exists() and not args.force:
            raise BadInputError(f"{p} exists: pass --force to overwrite it")
    store, session = MapStore(args.map), Session(args.query)
    estimates: list[Estimate] = []
    last_frame_ns: list[int] = []

    def keep_main(frame, results) -> None:
        last_frame_ns[:] = [frame.stamp_ns]
        res = results[cfg.methods[0]]
        if res is not None:
            estimates.append(Estimate.from_track_result(res))

    result = TrackingPipeline(store, session, cfg).run(on_frame=keep_main if args.bag else None)
    if args.bag:  # before the JSON, which is written last (docs/contracts.md §3)
        # With --max-frames the bag ends where the run stopped.
        until = last_frame_ns[0] if args.max_frames > 0 and last_frame_ns else None
        counts = write_result_bag(args.bag, session, store, estimates, overwrite=args.force,
                                  diagnostics_name=f"rll eval tracking: {cfg.methods[0]}", until_ns=until)
        print(f"result bag {args.bag}: " + ", ".join(f"{t} {n}" for t, n in counts.items()), file=sys.stderr)
    result.write(args.json, args.tum)
    print(result.table(), file=sys.stderr)
    return 0
