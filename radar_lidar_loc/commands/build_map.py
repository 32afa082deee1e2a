"""`rll build-map SESSION --out MAP [--force] [--config YAML]`: a map store from a session bag."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("session", help="session bag directory (lidar + ground truth; radar optional)")
    parser.add_argument("--out", required=True, help="map store directory to create")
    parser.add_argument("--force", action="store_true", help="replace an existing map (once the new one is done)")
    parser.add_argument("--config", default=None,
                        help="YAML of MapBuildConfig fields (resolution_m, band: {z_min_m, z_max_m}, ...)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from radar_lidar_loc.config import load_config
    from radar_lidar_loc.mapping.build import MapBuildConfig, build_map

    config = load_config(MapBuildConfig, args.config)
    report = build_map(args.session, args.out, config, force=args.force, progress=not args.no_progress)
    print(f"wrote {args.out}: {report.summary()}")
    return 0
