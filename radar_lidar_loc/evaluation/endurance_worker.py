"""One worker process of a parallel endurance run (`run_endurance(..., jobs=N)` starts these).

    python -m radar_lidar_loc.evaluation.endurance_worker map WORLD --dir RECORDS
    python -m radar_lidar_loc.evaluation.endurance_worker drives --start K --dir RECORDS

`map` builds (or finds in the cache) one world's map; `drives` drives the unclaimed drives of the
run from task index K on. The run's configuration is read from RECORDS/config.json, which the
parent wrote; results go to RECORDS as JSON records (definitions: `evaluation/endurance.py`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from radar_lidar_loc.errors import RllError


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="what", required=True)
    m = sub.add_parser("map", help="build one world's map")
    m.add_argument("world")
    d = sub.add_parser("drives", help="drive unclaimed drives")
    d.add_argument("--start", type=int, default=0, help="task index to begin at")
    for p in (m, d):
        p.add_argument("--dir", type=Path, required=True, help="the run's records folder")
    args = ap.parse_args(argv)
    try:
        from radar_lidar_loc.evaluation.endurance import load_config_record, prepare_map, work_on_drives
        from radar_lidar_loc.nn.weights import set_threads

        cfg = load_config_record(args.dir)
        set_threads()
        if args.what == "map":
            account = prepare_map(args.world, cfg, args.dir)
            how = "from the cache" if account["cached"] else f"built in {account['wall_s']:.0f} s"
            print(f"map of {args.world}: {account['keyframes']} keyframes, {how}", flush=True)
        else:
            work_on_drives(cfg, args.dir, args.start,
                           on_record=lambda r: print(f"{r['world']} day {r['day']}: {r['account']['length_km']} km, "
                                                     f"RMSE {r['account']['rmse_translation_m']} m", flush=True))
    except RllError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
