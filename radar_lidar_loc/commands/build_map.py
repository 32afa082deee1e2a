"""`rll build-map S1 [S2 ...] --out MAP` and `rll build-map --add S3 [S4 ...] MAP`: a map store from
session bags (several drives of one map frame merge into one store, docs/mapping.md)."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("session", nargs="+",
                        help="session bag directories (lidar + ground truth; radar optional), their ground truth in "
                             "one map frame; with --add, the last one is the map store to extend")
    parser.add_argument("--out", default=None, help="map store directory to create (not with --add)")
    parser.add_argument("--add", action="store_true",
                        help="extend the map store given last with the sessions before it (refused for a session "
                             "it already holds)")
    parser.add_argument("--jobs", type=int, default=None,
                        help="sessions built at once, one worker process each (default: one per session, at most "
                             "the CPUs)")
    parser.add_argument("--force", action="store_true", help="replace an existing map (once the new one is done)")
    parser.add_argument("--config", default=None,
                        help="YAML of MapBuildConfig fields (resolution_m, band: {z_min_m, z_max_m}, ...); with --add "
                             "the map's own parameters by default")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from radar_lidar_loc.config import load_config
    from radar_lidar_loc.errors import BadInputError
    from radar_lidar_loc.mapping.build import MapBuildConfig
    from radar_lidar_loc.mapping.merge import build_maps

    if args.add:
        if args.out is not None:
            raise BadInputError("--add extends the map store given last (rll build-map --add SESSION... MAP): "
                                "leave out --out")
        if len(args.session) < 2:
            raise BadInputError("--add needs the sessions to add and then the map store: "
                                "rll build-map --add SESSION... MAP")
        sessions, out = args.session[:-1], args.session[-1]
    else:
        if args.out is None:
            raise BadInputError("--out MAP is required (or --add to extend an existing map store)")
        sessions, out = args.session, args.out
    config = load_config(MapBuildConfig, args.config) if args.config else None
    report = build_maps(sessions, out, config, add=args.add, jobs=args.jobs, force=args.force,
                        progress=not args.no_progress)
    print(f"wrote {out}: {report.summary()}")
    return 0
