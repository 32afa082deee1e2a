"""`rll eval radar-odometry FOLDER --gt CSV --json FILE`: the tracking matcher radar-to-radar.

Each scan of FOLDER (Oxford polar PNGs named `<unix_us>.png`, in FOLDER or FOLDER/radar) is
matched against the previous one by the `Localizer`'s own radar odometry
(`tracking.radar_odometry`: the motion prior of scans without wheel odometry): the previous scan's
BEV (`anchor_px` wide) is the 'map', the prediction is the previous pair's motion (constant
velocity; zero for the first pair), both scans are de-skewed with that velocity (and matched again
with the estimate's when it differs). The estimate is the later scan's radar pose in the earlier
scan's frame, compared with the Oxford ground-truth radar odometry.

Oxford ground-truth convention (established from the sample in ../shared: the vehicle drives
forward and x is about +1.6..+2.5 m per row): a row (x, y, yaw) is the pose of the scan
`source_radar_timestamp` (later) in the frame of `destination_radar_timestamp` (earlier), in the
dataset's vehicle frame with y to the right and yaw clockwise seen from above. In REP-103 that
is (x, -y, -yaw). The sign of yaw was confirmed on the sample: the handcrafted matcher's yaw
estimates have the same sign as -yaw on every pair where |yaw| > 0.2 deg (docs/tracking.md).
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path
from typing import Any

from radar_lidar_loc.atomic_files import write_json
from radar_lidar_loc.errors import BadInputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("folder", type=Path, help="folder of Oxford-layout polar PNGs (or its parent with radar/)")
    parser.add_argument("--gt", required=True, type=Path, help="Oxford ground-truth radar odometry CSV")
    parser.add_argument("--json", required=True, type=Path, help="output JSON")
    parser.add_argument("--method", choices=["shared_embedding", "handcrafted"], default="shared_embedding")
    parser.add_argument("--weights", type=Path, help="tracking weights (default: the shipped ones)")
    parser.add_argument("--no-motion-compensation", action="store_true", help="match the raw (skewed) scans")
    parser.add_argument("--force", action="store_true", help="overwrite an existing JSON")


def read_oxford_gt(path: Path) -> dict[tuple[int, int], tuple[float, float, float]]:
    """(destination_us, source_us) -> REP-103 motion (x m, y m, yaw rad) of source in destination."""
    if not path.is_file():
        raise BadInputError(f"ground-truth CSV {path} does not exist")
    out = {}
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        need = {"x", "y", "yaw", "source_radar_timestamp", "destination_radar_timestamp"}
        if reader.fieldnames is None or not need <= set(reader.fieldnames):
            raise BadInputError(f"{path} is not an Oxford radar odometry CSV: it needs columns {sorted(need)}")
        for row in reader:
            try:
                key = (int(row["destination_radar_timestamp"]), int(row["source_radar_timestamp"]))
                out[key] = (float(row["x"]), -float(row["y"]), -float(row["yaw"]))
            except ValueError as exc:
                raise BadInputError(f"{path}: bad row {row}: {exc}") from exc
    return out


def run(args: argparse.Namespace) -> int:
    import dataclasses

    import numpy as np

    from radar_lidar_loc.evaluation.metrics import relative_motion
    from radar_lidar_loc.geometry import wrap_angle
    from radar_lidar_loc.radar import PolarScan
    from radar_lidar_loc.tracking.localizer import Localizer, LocalizerConfig

    if args.json.exists() and not args.force:
        raise BadInputError(f"{args.json} exists: pass --force to overwrite it")
    folder: Path = args.folder
    if not folder.is_dir():
        raise BadInputError(f"{folder} is not a directory of radar PNGs")
    pngs = sorted(folder.glob("*.png")) or sorted((folder / "radar").glob("*.png"))
    if len(pngs) < 2:
        raise BadInputError(f"{folder} holds fewer than two radar PNGs (looked in it and in radar/)")
    try:
        stamps = [int(p.stem) for p in pngs]
    except ValueError as exc:
        raise BadInputError(f"radar PNG names must be <unix_us>.png: {exc}") from exc
    gt = read_oxford_gt(args.gt)
    cfg = LocalizerConfig(method=args.method, weights=str(args.weights) if args.weights else "",
                          motion_compensation=not args.no_motion_compensation)
    # The Localizer's own radar odometry (the motion prior of scans without wheel odometry).
    loc = Localizer(None, cfg)
    odo = loc.radar_odometry
    assert odo is not None  # LocalizerConfig's radar odometry is enabled by default
    pairs: list[dict[str, Any]] = []
    odo.step(stamps[0] * 1000, PolarScan.from_oxford_png(pngs[0]))
    for path, stamp, prev_stamp in zip(pngs[1:], stamps[1:], stamps[:-1], strict=True):
        increment = odo.step(stamp * 1000, PolarScan.from_oxford_png(path))
        if odo.last_match is None:
            raise BadInputError(f"scans {prev_stamp} and {stamp} are more than {odo.cfg.max_gap_s} s apart: "
                                f"not consecutive scans")
        est = odo.last_match.pose  # the radar's motion (Oxford: base_link is the radar)
        entry: dict[str, Any] = {"from": prev_stamp, "to": stamp}
        truth = gt.get((prev_stamp, stamp))
        if truth is not None:
            e = relative_motion(np.array(truth), est.as_array())
            entry["error_translation_m"] = round(float(math.hypot(e[0], e[1])), 4)
            entry["error_rotation_deg"] = round(float(abs(math.degrees(wrap_angle(e[2])))), 4)
            entry["gt"] = [round(v, 5) for v in truth]
        else:
            entry["error_translation_m"] = None
            entry["error_rotation_deg"] = None
        entry["estimate"] = [round(v, 5) for v in est.as_array().tolist()]
        entry.update(confidence=round(odo.last_match.confidence, 4), passes=odo.last_passes,
                     used=increment is not None)  # used: strong enough to be the Localizer's prior
        pairs.append(entry)
    scored = [p for p in pairs if p["error_translation_m"] is not None]
    if not scored:
        raise BadInputError(f"no pair of consecutive scans in {folder} appears in {args.gt}")
    result = {"pairs": pairs,
              "median_translation_error_m": round(float(np.median([p["error_translation_m"] for p in scored])), 4),
              "median_rotation_error_deg": round(float(np.median([p["error_rotation_deg"] for p in scored])), 4),
              "method": args.method, "motion_compensation": not args.no_motion_compensation,
              "matcher": dataclasses.asdict(cfg.matcher), "radar_odometry": dataclasses.asdict(odo.cfg)}
    write_json(args.json, result)
    print(f"{'from':>17} {'to':>17} {'gt dx':>7} {'est dx':>7} {'gt dyaw':>8} {'est dyaw':>8} {'err m':>6} {'err deg':>7}",
          file=sys.stderr)
    for p in pairs:
        g = p.get("gt") or [float("nan")] * 3
        print(f"{p['from']:>17} {p['to']:>17} {g[0]:>7.3f} {p['estimate'][0]:>7.3f} {math.degrees(g[2]):>8.3f} "
              f"{math.degrees(p['estimate'][2]):>8.3f} {p['error_translation_m'] or float('nan'):>6.3f} "
              f"{p['error_rotation_deg'] or float('nan'):>7.3f}", file=sys.stderr)
    print(f"median: {result['median_translation_error_m']} m, {result['median_rotation_error_deg']} deg", file=sys.stderr)
    return 0
