"""`rll convert {oxford,mulran} SRC --out SESSION`: a real dataset sequence -> session bag."""

from __future__ import annotations

import argparse
import time

from radar_lidar_loc.errors import BadInputError


def _pose_arg(text: str):
    from radar_lidar_loc.geometry import Pose2

    try:
        x, y, yaw = (float(v) for v in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected 'x,y,yaw' (metres, radians), got {text!r}") from exc
    return Pose2(x, y, yaw)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", choices=["oxford", "mulran"], help="dataset the folder comes from")
    parser.add_argument("src", help="sequence folder in the dataset's own layout (see docs/sessions.md)")
    parser.add_argument("--out", required=True, help="session bag directory to create")
    parser.add_argument("--storage", choices=["mcap", "sqlite3"], default="mcap", help="rosbag2 storage (mcap)")
    parser.add_argument("--force", action="store_true", help="replace an existing output (once the new one is done)")
    parser.add_argument("--extrinsics", default=None,
                        help="oxford: the SDK's extrinsics folder (radar.txt, velodyne_*.txt); default SRC/extrinsics")
    parser.add_argument("--base-to-radar", type=_pose_arg, default=None, metavar="X,Y,YAW",
                        help="mulran: pose of the radar in base_link (m, m, rad); default 0,0,0")
    parser.add_argument("--base-to-lidar", type=_pose_arg, default=None, metavar="X,Y,YAW",
                        help="mulran: pose of the Ouster in base_link (m, m, rad); default 0,0,0")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from radar_lidar_loc.datasets import get_converter
    from radar_lidar_loc.geometry import Pose2

    out = Path(args.out)
    if out.exists() and not args.force:
        raise BadInputError(f"output {out} already exists: choose another --out or pass --force")
    convert = get_converter(args.dataset)
    options = {"storage": args.storage, "overwrite": args.force}
    if args.dataset == "oxford":
        if args.base_to_radar is not None or args.base_to_lidar is not None:
            raise BadInputError("--base-to-radar/--base-to-lidar apply to mulran; oxford reads SDK extrinsics "
                                "(--extrinsics)")
        options["extrinsics"] = args.extrinsics
    else:
        if args.extrinsics is not None:
            raise BadInputError("--extrinsics applies to oxford; for mulran pass --base-to-radar/--base-to-lidar")
        options["base_to_radar"] = args.base_to_radar or Pose2()
        options["base_to_lidar"] = args.base_to_lidar or Pose2()
    t0 = time.perf_counter()
    summary = convert(args.src, out, **options)
    counts = ", ".join(f"{topic} {n}" for topic, n in summary["counts"].items() if n)
    print(f"wrote {out} in {time.perf_counter() - t0:.1f} s: {counts}")
    return 0
