"""`make endurance`: >= 100 km of simulated driving streamed into the Localizer, scored per 10 km.

Builds (or reuses from --cache-dir) one map per world from a drive that covers the town, then
drives query loops through it on other days, rendering each radar scan and handing it straight to
the Localizer (no bags). Prints a per-segment table and writes everything to --out (JSON); each
finished drive is also kept in <out stem>.drives/, so a stopped run goes on where it stopped when
started again with the same options.
Definitions of losses, confident wrong poses and segments: radar_lidar_loc/evaluation/endurance.py.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from radar_lidar_loc.errors import RllError
from radar_lidar_loc.evaluation.endurance import DEFAULT_CACHE, EnduranceConfig, run_endurance
from radar_lidar_loc.evaluation.endurance_scoring import format_table
from radar_lidar_loc.sim.presets import PRESETS


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--km", type=float, default=100.0, help="total query driving over all worlds (km, default 100)")
    ap.add_argument("--worlds", nargs="+", default=list(PRESETS), choices=PRESETS, help="worlds, in turn")
    ap.add_argument("--out", type=Path, default=Path("runs/endurance.json"), help="JSON to write")
    ap.add_argument("--cache-dir", type=Path, default=DEFAULT_CACHE, help="where the map stores are kept")
    ap.add_argument("--seed", type=int, default=EnduranceConfig.seed, help="world seed (>= 1000, evaluation seeds)")
    ap.add_argument("--drive-km", type=float, default=EnduranceConfig.drive_km, help="length of one query drive (km)")
    ap.add_argument("--segment-km", type=float, default=EnduranceConfig.segment_km, help="scoring segment (km)")
    ap.add_argument("--map-max-km", type=float, default=0.0,
                    help="cut the mapping drive after this many km (0 = cover the whole town)")
    ap.add_argument("--world-size-m", type=float, default=0.0,
                    help="town size (m) instead of the presets' 1500 m (0 = preset; small towns for quick checks)")
    ap.add_argument("--config", type=Path, help="YAML with LocalizerConfig fields (as `rll eval tracking --config`)")
    ap.add_argument("--jobs", type=int, default=1,
                    help="worker processes, one torch thread each (default 1: this process; 2 on a 2-core machine)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    args = ap.parse_args(argv)
    try:
        from radar_lidar_loc.config import load_config
        from radar_lidar_loc.tracking.localizer import LocalizerConfig

        loc_cfg = load_config(LocalizerConfig, args.config) if args.config else LocalizerConfig()
        cfg = EnduranceConfig(km=args.km, worlds=args.worlds, seed=args.seed, drive_km=args.drive_km,
                              segment_km=args.segment_km, map_max_km=args.map_max_km,
                              world_size_m=args.world_size_m, localizer=loc_cfg,
                              cache_dir=str(args.cache_dir), progress=not args.no_progress)
        result = run_endurance(cfg, args.out, jobs=args.jobs)
    except RllError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(format_table(result))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
