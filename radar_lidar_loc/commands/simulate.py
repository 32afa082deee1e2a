"""`rll simulate`: a map drive and a query drive of a procedural world as session bags."""

from __future__ import annotations

import argparse
import sys
import time


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--world", required=True, help="world preset: urban, riverside or campus")
    parser.add_argument("--seed", type=int, default=0, help="world and drive seed (non-negative integer)")
    parser.add_argument("--length-m", type=float, default=1000.0, help="length of the map drive (m)")
    parser.add_argument("--out", required=True, help="output directory (gets map_session/ and query_session/)")
    parser.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap", help="rosbag2 storage")
    parser.add_argument("--force", action="store_true", help="replace a non-empty output directory")


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from radar_lidar_loc.errors import BadInputError
    from radar_lidar_loc.sim.presets import PRESETS
    from radar_lidar_loc.sim.sessions import simulate_session_pair
    from radar_lidar_loc.sim.world import World

    if args.world not in PRESETS:
        raise BadInputError(f"unknown world '{args.world}': use one of {', '.join(PRESETS)}")
    if args.seed < 0:
        raise BadInputError(f"--seed must be a non-negative integer, got {args.seed}")
    if not args.length_m > 0:
        raise BadInputError(f"--length-m must be positive, got {args.length_m}")
    t0 = time.monotonic()
    world = World.generate(args.world, args.seed)
    bars: dict[str, tqdm] = {}

    def progress(role: str, frac: float) -> None:
        if role not in bars:
            bars[role] = tqdm(total=1000, desc=f"{role} drive", unit="‰", file=sys.stderr, leave=True)
        bar = bars[role]
        bar.update(int(frac * 1000) - bar.n)

    try:
        summary = simulate_session_pair(world, args.seed, args.length_m, args.out, args.storage, args.force, progress)
    finally:
        for bar in bars.values():
            bar.close()
    for role, s in summary.items():
        print(f"{role}_session: {s['length_m']:.0f} m, {s['duration_s']:.0f} s, {s['radar']} radar scans, "
              f"{s['lidar']} lidar scans")
    print(f"wrote {args.out} in {time.monotonic() - t0:.0f} s")
    return 0
