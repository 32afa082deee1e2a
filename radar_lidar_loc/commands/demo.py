"""`rll demo [--out DIR]`: the main job end to end on the built-in simulated town.

1. simulate the town's map drive and query drive (reused from the cache when present),
2. build the lidar map store from the map drive (cached too),
3. start `map_server`, `global_localizer` and `tracker` as separate processes with
   `use_sim_time` (the tracker gets its map from map_server, as by default), and a recorder of
   `/radar_pose` as a fourth,
4. replay the query drive's radar and odometry with `/clock`,
5. score the recorded `/radar_pose` against ground truth beside the odometry-only baseline
   (`evaluation.tracking.score_recorded`), and the same data offline through the pipeline of
   `rll eval tracking` (`evaluation.tracking.TrackingPipeline`, the same `Localizer`),
6. write TUM files, a trajectory + error plot, a result bag (`result_bag/`: the live nodes'
   `/radar_pose`, `/radar_odom` and `/diagnostics` as the recorder got them, with the session's
   radar and ground truth and the map; `evaluation.result_bag`) and `summary.json` into a
   timestamped run folder (`DIR/latest` points at it), and stop every process it started (also on
   Ctrl-C or failure).
"""

from __future__ import annotations

import argparse
import datetime
import os
import signal
import time
from pathlib import Path

from radar_lidar_loc.errors import BadInputError, RllError

DEFAULT_CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "radar_lidar_loc"
LIVE_TOPICS_DIR = "live_topics"  # the recorder's bag of the live /radar_pose, /radar_odom, /diagnostics
RESULT_BAG_DIR = "result_bag"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("runs/demo"), help="folder for the run folders")
    parser.add_argument("--world", default="urban", help="simulated world preset")
    parser.add_argument("--seed", type=int, default=1001, help="world seed (1000+ are never used in training)")
    parser.add_argument("--length-m", type=float, default=500.0, help="length of each simulated drive (m)")
    parser.add_argument("--rate", type=float, default=1.0, help="replay speed factor")
    parser.add_argument("--cache-dir", type=Path, default=DEFAULT_CACHE, help="where simulated data and maps are kept")
    parser.add_argument("--no-offline-eval", action="store_true", help="skip `rll eval tracking` on the same data")


def _cached_data(args: argparse.Namespace) -> tuple[Path, Path, Path]:
    """Simulated sessions and the map store, made once per (world, seed, length, drive and radar
    models) and reused."""
    from radar_lidar_loc.cli import main as rll
    from radar_lidar_loc.sim.drives import DRIVE_MODEL
    from radar_lidar_loc.sim.radar_model import radar_model_fingerprint

    # Keyed by the drive and radar models too: drives simulated before a change are not reused.
    key = f"{args.world}-seed{args.seed}-{int(args.length_m)}m-{DRIVE_MODEL}-radar{radar_model_fingerprint()}"
    root = args.cache_dir / "demo" / key
    sim_dir, map_dir = root / "sim", root / "map"
    if not (sim_dir / "query_session" / "session.yaml").is_file():
        print(f"[demo] simulating the '{args.world}' town (seed {args.seed}, {args.length_m:.0f} m per drive) -> {sim_dir}")
        code = rll(["simulate", "--world", args.world, "--seed", str(args.seed), "--length-m", str(args.length_m),
                    "--out", str(sim_dir), "--force"])
        if code:
            raise RllError("simulation failed")
    else:
        print(f"[demo] reusing simulated drives in {sim_dir}")
    if not (map_dir / "map.yaml").is_file():
        print(f"[demo] building the lidar map -> {map_dir}")
        code = rll(["build-map", str(sim_dir / "map_session"), "--out", str(map_dir), "--force"])
        if code:
            raise RllError("map building failed")
    else:
        print(f"[demo] reusing the map store {map_dir}")
    return sim_dir / "map_session", sim_dir / "query_session", map_dir


def _run_folder(out: Path) -> Path:
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    run_dir = out / stamp
    run_dir.mkdir(parents=True, exist_ok=False)
    latest = out / "latest"
    if latest.is_symlink() or latest.exists():
        latest.unlink()
    latest.symlink_to(stamp)
    return run_dir


def _live_run(query: Path, map_dir: Path, run_dir: Path, rate: float) -> tuple[Path, float]:
    """Nodes as separate processes, the player, the recorder; returns the recorder's CSV path and
    the run's duration (s). The recorder also records the live topics into `run_dir/live_topics`."""
    from radar_lidar_loc.datasets.session import Session
    from radar_lidar_loc.ros.launching import READY_LOGS, ProcessGroup, ros_environment

    info = Session(query).info
    ext = info.base_to_radar
    sim_time = ["-p", "use_sim_time:=true"]
    extrinsic = ["-p", f"base_to_radar_x:={ext.x}", "-p", f"base_to_radar_y:={ext.y}",
                 "-p", f"base_to_radar_yaw:={ext.yaw}"]
    prefix = run_dir / "radar_pose"
    env = ros_environment()
    print(f"[demo] starting nodes (ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, logs in {run_dir / 'logs'})")
    t0 = time.monotonic()
    with ProcessGroup(run_dir / "logs", env) as group:
        group.start_module("map_server", "radar_lidar_loc.ros.map_server_node",
                           ["--ros-args", *sim_time, "-p", f"map_dir:={map_dir}"])
        group.start_module("global_localizer", "radar_lidar_loc.ros.global_localizer_node",
                           ["--ros-args", *sim_time, "-p", f"map_dir:={map_dir}", *extrinsic])
        # The tracker as a user starts it: its map comes from map_server (the shipped default).
        group.start_module("tracker", "radar_lidar_loc.ros.tracker_node",
                           ["--ros-args", *sim_time, *extrinsic])
        group.start_module("recorder", "radar_lidar_loc.ros.pose_recorder",
                           [str(prefix), "--bag", str(run_dir / LIVE_TOPICS_DIR), "--ros-args", *sim_time])
        # Each node's start-up line once it has loaded what it needs.
        ready = {**READY_LOGS, "recorder": "recorder ready"}
        for name, needle in ready.items():
            group.wait_for_log(name, needle, timeout_s=180)
        print(f"[demo] nodes ready after {time.monotonic() - t0:.1f} s; replaying {query.name} at {rate}x with /clock")
        player = group.start_module("player", "radar_lidar_loc.ros.player_node",
                                    [str(query), "--clock", "--rate", str(rate), "--topics", "/radar/polar", "/odom",
                                     "--wait-for-subscribers", "60", "--delay", "1", "--quiet"])
        duration_s = (info_duration_s(query) / rate) + 120
        deadline = time.monotonic() + duration_s
        while player.poll() is None:
            group.check_alive()
            if time.monotonic() > deadline:
                raise RllError(f"replay did not finish within {duration_s:.0f} s")
            time.sleep(0.5)
        if player.returncode != 0:
            raise RllError(f"player failed with code {player.returncode}; see {run_dir / 'logs' / 'player.log'}")
        time.sleep(2.0)  # the last scans are still being processed
        group.interrupt("recorder")
        live_s = time.monotonic() - t0
    return prefix.with_suffix(".csv"), live_s


def info_duration_s(session_dir: Path) -> float:
    from radar_lidar_loc.datasets.session import Session

    stamps = Session(session_dir).radar_stamps()
    return float((stamps[-1] - stamps[0]) * 1e-9) if len(stamps) > 1 else 0.0


def _score_live(csv_path: Path, query: Path, run_dir: Path, title: str) -> dict:
    """Score the recorded /radar_pose (`evaluation.tracking.score_recorded`); write its TUM files
    (estimate, ground truth and odometry only at the recorded stamps) and plots into `run_dir`."""
    import numpy as np

    from radar_lidar_loc.datasets.session import Session
    from radar_lidar_loc.evaluation.plots import plot_errors_over_time, plot_trajectories
    from radar_lidar_loc.evaluation.tracking import score_recorded
    from radar_lidar_loc.evaluation.tum import write_tum

    rows = np.loadtxt(csv_path, delimiter=",", skiprows=1, ndmin=2)
    if len(rows) == 0:
        raise RllError(f"the tracker published no /radar_pose; see {run_dir / 'logs' / 'tracker.log'}")
    scored = score_recorded(rows[:, 0].astype(np.int64), rows[:, 1:4], Session(query))
    stamps = scored.stamps_ns
    write_tum(run_dir / "estimate.tum", stamps, scored.estimate)
    write_tum(run_dir / "ground_truth.tum", stamps, scored.truth)
    write_tum(run_dir / "odometry_only.tum", stamps, scored.odometry_only)
    t_s = (stamps - stamps[0]) * 1e-9
    errors = scored.errors()
    plot_errors_over_time(run_dir / "errors.png", {"shared_embedding (live nodes)": (t_s, *errors["estimate"]),
                                                    "odometry_only": (t_s, *errors["odometry_only"])})
    plot_trajectories(run_dir / "trajectory.png", scored.truth,
                      {"shared_embedding (live nodes)": scored.estimate, "odometry_only": scored.odometry_only},
                      title=title)
    return scored.to_json()


def _result_bag(query: Path, map_dir: Path, run_dir: Path) -> dict[str, int]:
    """`run_dir/result_bag`: the recorded live topics with the session's radar and ground truth and
    the map (`evaluation.result_bag`) -> messages per topic."""
    from radar_lidar_loc.datasets.session import Session
    from radar_lidar_loc.evaluation.result_bag import read_recording, write_result_bag
    from radar_lidar_loc.mapping.store import MapStore

    estimates, recorded = read_recording(run_dir / LIVE_TOPICS_DIR)
    counts = write_result_bag(run_dir / RESULT_BAG_DIR, Session(query), MapStore(map_dir), estimates,
                              recorded=recorded)
    print(f"[demo] result bag {run_dir / RESULT_BAG_DIR}: " + ", ".join(f"{t} {n}" for t, n in counts.items()))
    return counts


def _offline_eval(query: Path, map_dir: Path, run_dir: Path) -> dict:
    """The same data through the offline pipeline (`rll eval tracking`'s, shared embedding and
    odometry only); its outputs go to `run_dir/eval_tracking*`. Returns its JSON."""
    import sys

    from radar_lidar_loc.datasets.session import Session
    from radar_lidar_loc.evaluation.tracking import TrackingEvalConfig, TrackingPipeline
    from radar_lidar_loc.mapping.store import MapStore

    cfg = TrackingEvalConfig(methods=("shared_embedding", "odometry_only"))
    result = TrackingPipeline(MapStore(map_dir), Session(query), cfg).run()
    doc = result.write(run_dir / "eval_tracking.json", run_dir / "eval_tracking.tum")
    print(result.table(), file=sys.stderr)
    return doc


def _print_table(summary: dict) -> None:
    print()
    print(f"{'method':<34} {'RMSE m':>8} {'RMSE deg':>9} {'max m':>8} {'frames':>7}")
    rows = [("shared embedding, live nodes", summary["live"]["shared_embedding"]),
            ("odometry only", summary["live"]["odometry_only"])]
    off = summary.get("offline_eval")
    if off:
        for name, m in off["methods"].items():
            rows.append((f"{name}, rll eval tracking", m))
    for name, m in rows:
        print(f"{name:<34} {m['rmse_translation_m']:>8.3f} {m['rmse_rotation_deg']:>9.3f} "
              f"{m['max_translation_error_m']:>8.2f} {m.get('frames', off['frames'] if off else 0):>7}")
    print()


def _sigterm_as_interrupt(signum, frame) -> None:
    """SIGTERM behaves like Ctrl-C, so every started process is stopped on the way out."""
    raise KeyboardInterrupt


def run(args: argparse.Namespace) -> int:
    from radar_lidar_loc.atomic_files import write_json

    if args.rate <= 0:
        raise BadInputError(f"--rate must be positive, got {args.rate}")
    signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
    t_start = time.monotonic()
    _map_session, query, map_dir = _cached_data(args)
    run_dir = _run_folder(args.out)
    csv_path, live_s = _live_run(query, map_dir, run_dir, args.rate)
    title = f"{args.world} town, seed {args.seed}: query drive"
    summary: dict = {"world": args.world, "seed": args.seed, "length_m": args.length_m, "rate": args.rate,
                     "map": str(map_dir), "query": str(query), "live": _score_live(csv_path, query, run_dir, title),
                     "live_run_s": round(live_s, 1)}
    summary["result_bag"] = {"path": str(run_dir / RESULT_BAG_DIR), "messages": _result_bag(query, map_dir, run_dir)}
    if not args.no_offline_eval:
        print("[demo] the same data offline: rll eval tracking")
        summary["offline_eval"] = _offline_eval(query, map_dir, run_dir)
    summary["total_s"] = round(time.monotonic() - t_start, 1)
    write_json(run_dir / "summary.json", summary)
    _print_table(summary)
    print(f"[demo] outputs in {run_dir} (summary.json, estimate.tum, ground_truth.tum, trajectory.png, errors.png, "
          f"{RESULT_BAG_DIR}/: open it in Foxglove with config/foxglove_results.json)")
    print(f"[demo] done in {summary['total_s']:.0f} s")
    return 0
