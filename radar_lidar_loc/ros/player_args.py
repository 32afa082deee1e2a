"""The player's command-line options, for `rll play` and the `player` executable alike.

rclpy-free, so `rll --help` works without ROS and neither side imports the other.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the player's options to `parser`."""
    parser.add_argument("session", help="session bag directory")
    parser.add_argument("--rate", type=float, default=1.0, help="playback speed factor (1.0 = recorded timing)")
    parser.add_argument("--clock", action="store_true", help="publish /clock (rosgraph_msgs/Clock) with bag time")
    parser.add_argument("--loop", action="store_true", help="start over at the end (bag time jumps back)")
    parser.add_argument("--topics", nargs="+", default=None, metavar="TOPIC", help="play only these topics")
    parser.add_argument("--start-offset", type=float, default=0.0, metavar="S",
                        help="skip the first S seconds of the bag")
    parser.add_argument("--delay", type=float, default=0.0, metavar="S",
                        help="wait S seconds after creating the publishers (lets subscribers discover them)")
    parser.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="S",
                        help="before playing, wait up to S seconds for a subscriber (on /radar/polar if played)")
    parser.add_argument("--quiet", action="store_true", help="no progress line")
