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
    parser.add_argument("--lidar-height-m", type=float, default=None, metavar="H",
                        help="height of the lidar (oxford: the first Velodyne; mulran: the Ouster) above the ground, "
                             "m; default: estimated from the lidar's ground returns")
    parser.add_argument("--radar-height-m", type=float, default=None, metavar="H",
                        help="height of the radar above the ground, m; default: oxford from the lidar's height and "
                             "the extrinsics, mulran the lidar's height")
    parser.add_argument("--odometry-noise", default=None, metavar="SPEC",
                        help="write /odom simulated from the ground truth, e.g. "
                             "scale=1.05,yaw_bias_deg=0.29,sigma_m=0.02,seed=0 (keys: scale, yaw_bias_deg, sigma_m, "
                             "sigma_yaw_deg, seed; bias and noise per radar scan); see docs/sessions.md")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from radar_lidar_loc.datasets import get_converter
    from radar_lidar_loc.datasets.odometry_noise import OdometryNoise
    from radar_lidar_loc.geometry import Pose2

    out = Path(args.out)
    if out.exists() and not args.force:
        raise BadInputError(f"output {out} already exists: choose another --out or pass --force")
    convert = get_converter(args.dataset)
    noise = OdometryNoise.parse(args.odometry_noise) if args.odometry_noise is not None else None
    options = {"storage": args.storage, "overwrite": args.force, "lidar_height_m": args.lidar_height_m,
               "radar_height_m": args.radar_height_m, "odometry_noise": noise}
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
    for line in describe(summary):
        print(line)
    return 0


def describe(summary: dict) -> list[str]:
    """Human-readable lines on a converter's summary: heights, ground-truth coverage, odometry."""
    lines = []
    heights = summary.get("heights")
    if heights:
        rec = heights["mount_heights"]
        per = ", ".join(f"{name} {h:.3f} m ({rec['how'][name]})" for name, h in rec["sensors_m"].items())
        lines.append(f"mount heights above the ground: {per}; session.yaml lidar.mount_z_m {heights['mount_z_m']:.3f}, "
                     f"lidar.radar_mount_z_m {heights['radar_mount_z_m']:.3f}")
        fit = rec.get("ground_fit")
        if fit:
            lines.append(f"ground plane fit: {fit['sweeps_used']} sweeps used ({fit['sweeps_without_ground']} without "
                         f"ground, {fit['sweeps_outlying']} outlying), {fit['points_fitted']} inlier points "
                         f"({fit['inlier_fraction']:.0%} of those tried), rms residual {fit['rms_residual_m']:.3f} m, "
                         f"height spread {fit['height_spread_m']:.3f} m over the sweeps, ground roll "
                         f"{fit['ground_roll_deg']:.2f} deg / pitch {fit['ground_pitch_deg']:.2f} deg in the lidar frame")
    covered = summary.get("covered_by_ground_truth") or {}
    if covered:
        parts = ", ".join(f"{name} {n}/{total}" for name, (n, total) in covered.items() if total)
        lines.append(f"stamps within the ground truth's span: {parts}")
    odom = summary.get("odometry")
    if isinstance(odom, dict) and odom.get("simulated"):
        params = ", ".join(f"{k}={v:g}" for k, v in odom["parameters"].items())
        lines.append(f"/odom simulated from the ground truth ({params})")
    return lines
