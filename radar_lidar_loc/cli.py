"""The `rll` command: one entry point, one module per subcommand under `radar_lidar_loc.commands`.

Each command module exposes `add_arguments(parser)` and `run(args) -> int` and imports heavy
libraries (torch, rosbags) inside `run`, so `rll --help` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from radar_lidar_loc.errors import RllError

# (command words, module under radar_lidar_loc.commands, one-line help)
COMMANDS: list[tuple[tuple[str, ...], str, str]] = [
    (("simulate",), "simulate", "simulate a map drive and a query drive of a procedural town as session bags"),
    (("build-map",), "build_map", "build a map store from sessions' lidar and poses (drives merge; --add extends)"),
    (("train", "place-recognition"), "train_place_recognition", "train the shared-embedding place recognizer"),
    (("train", "tracking"), "train_tracking", "train the shared-embedding tracking network"),
    (("export-onnx",), "export_onnx", "write the ONNX twin that inference runs beside a weights file"),
    (("eval", "place-recognition"), "eval_place_recognition", "Recall@1 of Scan Context and the shared embedding"),
    (("eval", "tracking"), "eval_tracking", "run the localizer over a session and score it against ground truth"),
    (("eval", "radar-odometry"), "eval_radar_odometry", "the tracking matcher radar-to-radar on consecutive scans"),
    (("convert",), "convert", "convert a real dataset sequence (oxford, mulran) into a session bag"),
    (("play",), "play", "replay a session bag into live ROS 2 topics"),
    (("demo",), "demo", "the main job end to end on the built-in simulated town"),
    (("config",), "config_dump", "print every parameter of a node with its default and doc (config dump NODE)"),
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rll", description="radar_lidar_loc: radar localization on lidar maps")
    top = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    groups: dict[str, argparse._SubParsersAction] = {}
    for words, module_name, help_text in COMMANDS:
        module = importlib.import_module(f"radar_lidar_loc.commands.{module_name}")
        if len(words) == 1:
            sub = top.add_parser(words[0], help=help_text, description=help_text)
        else:
            if words[0] not in groups:
                grp = top.add_parser(words[0], help=f"{words[0]} commands")
                groups[words[0]] = grp.add_subparsers(dest="subcommand", required=True, metavar="WHAT")
            sub = groups[words[0]].add_parser(words[1], help=help_text, description=help_text)
        module.add_arguments(sub)
        sub.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except RllError as exc:
        print(f"rll: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rll: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
