"""`rll play SESSION [--rate R] [--clock] [--loop] [--topics ...] [--start-offset S]`.

Same as the `player` executable (radar_lidar_loc.ros.player_node); rclpy is imported only when
the command runs, so `rll --help` works without ROS.
"""

from __future__ import annotations

import argparse

from radar_lidar_loc.ros.player_args import add_arguments  # noqa: F401  (the CLI's parser uses it)


def run(args: argparse.Namespace) -> int:
    from radar_lidar_loc.ros.player_node import run_player

    return run_player(args)
