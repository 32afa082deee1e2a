"""Real Oxford radar on a real lidar map: the whole method on the co-registered sample.

What a user runs, end to end, with no hand-written configuration: `rll convert oxford` (three
times: without odometry, with wheel-like odometry simulated from the ground truth, and with
perfect odometry), `rll build-map` from the lidar of the first, and `rll eval tracking`'s pipeline
(`evaluation.tracking.TrackingPipeline`) on each, from the global localizer's pose and from the
first ground-truth pose (a user's /initialpose), the shared embedding, the handcrafted matcher and
odometry alone in the same run.

Used by `make bench` (group "real_oxford"), its test, and by hand:

    python -m radar_lidar_loc.evaluation.real_data [--src DIR] [--work DIR] [--json FILE]

The sample (`../shared/data/oxford-radar-sample/`, CC BY-NC-SA) is test data: nothing is trained
or tuned on it.
"""

from __future__ import annotations

import argparse
import io
import sys
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

from radar_lidar_loc.atomic_files import write_json
from radar_lidar_loc.errors import RllError
from radar_lidar_loc.sample_data import OXFORD_SAMPLE

SAMPLE = OXFORD_SAMPLE
# The wheel-like odometry: 5 % scale error, 0.29 deg yaw bias per scan, 2 cm noise.
ODOMETRY = {"none": None,
            "wheel-like": "scale=1.05,yaw_bias_deg=0.29,sigma_m=0.02,seed=0",
            "perfect": "scale=1.0,yaw_bias_deg=0.0,sigma_m=0.0,seed=0"}
METHODS = ("shared_embedding", "handcrafted", "odometry_only")
INITIAL = ("global", "ground_truth")
FIELDS = ("rmse_translation_m", "rmse_rotation_deg", "max_translation_error_m", "lost_frames", "relocalizations")


def _rll(*argv: str) -> str:
    """Run one `rll` command in this process -> its printed output; raise naming the command."""
    from radar_lidar_loc.cli import main

    out = io.StringIO()
    with redirect_stdout(out), redirect_stderr(out):
        rc = main(list(argv))
    if rc != 0:
        raise RllError(f"`rll {' '.join(argv)}` failed ({rc}): {out.getvalue().strip().splitlines()[-1:]}")
    return out.getvalue()


def run_real_oxford(src: Path = SAMPLE, work: Path = Path("runs/real_oxford"), initial: tuple[str, ...] = INITIAL,
                    methods: tuple[str, ...] = METHODS) -> dict:
    """Convert, map and evaluate (module docstring) in `work` -> the figures per odometry setting,
    initial pose and method (`rll eval tracking`'s JSON fields, from its pipeline
    `evaluation.tracking.TrackingPipeline`; its outputs `work/eval-<odometry>-<initial>.*`), with
    what the converter printed."""
    from radar_lidar_loc.datasets.session import Session
    from radar_lidar_loc.evaluation.tracking import TrackingEvalConfig, TrackingPipeline
    from radar_lidar_loc.mapping.store import MapStore

    if not (src / "radar").is_dir():
        raise RllError(f"{src} has no radar/ folder: pass the Oxford sample folder (--src)")
    work.mkdir(parents=True, exist_ok=True)
    result: dict = {"source": str(src), "methods": list(methods), "odometry": dict(ODOMETRY), "runs": {}}
    sessions = {}
    for name, spec in ODOMETRY.items():
        sessions[name] = work / f"session-{name}"
        extra = ["--odometry-noise", spec] if spec else []
        printed = _rll("convert", "oxford", str(src), "--out", str(sessions[name]), "--force", *extra)
        if name == "none":
            result["convert"] = [line for line in printed.splitlines() if "%|" not in line]
    map_dir = work / "map"
    result["build_map"] = _rll("build-map", str(sessions["none"]), "--out", str(map_dir), "--force",
                               "--no-progress").strip().splitlines()[-1]
    for name in ODOMETRY:
        for init in initial:
            out = work / f"eval-{name}-{init}.json"
            cfg = TrackingEvalConfig(methods=tuple(methods), initial=init)
            ev = TrackingPipeline(MapStore(map_dir), Session(sessions[name]), cfg).run(progress=False).write(
                out, out.with_suffix(".tum"))
            result["frames"] = ev["frames"]
            result["runs"][f"{name}/{init}"] = {
                m: {**{k: r[k] for k in FIELDS}, "runtime_ms_median": r["runtime_ms"]["median"],
                    "motion_priors": r["motion_priors"]} for m, r in ev["methods"].items()}
    return result


def format_table(result: dict) -> str:
    """One line per odometry setting, initial pose and method."""
    lines = [f"{'odometry':<11} {'initial':<13} {'method':<17} {'RMSE m':>7} {'RMSE deg':>8} {'max m':>6} "
             f"{'lost':>4} {'reloc':>5} {'ms med':>6}"]
    for key, methods in result["runs"].items():
        odo, init = key.split("/")
        for m, r in methods.items():
            lines.append(f"{odo:<11} {init:<13} {m:<17} {r['rmse_translation_m']:>7.3f} {r['rmse_rotation_deg']:>8.3f} "
                         f"{r['max_translation_error_m']:>6.2f} {r['lost_frames']:>4} {r['relocalizations']:>5} "
                         f"{r['runtime_ms_median']:>6.1f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--src", type=Path, default=SAMPLE, help="the Oxford sample folder (dataset layout)")
    ap.add_argument("--work", type=Path, default=Path("runs/real_oxford"), help="sessions, map and JSONs go here")
    ap.add_argument("--json", type=Path, help="write the figures here too")
    args = ap.parse_args(argv)
    try:
        result = run_real_oxford(args.src, args.work)
    except RllError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print("\n".join(result["convert"]))
    print(result["build_map"])
    print(format_table(result))
    if args.json:
        write_json(args.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
