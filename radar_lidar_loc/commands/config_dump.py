"""`rll config dump {tracker,global_localizer,map_server}`: every parameter of a node with its
default and what it means, as a `--params-file` YAML (the dataclasses are the one source of the
defaults; `config/<node>.yaml` states the same values, checked by test_config_files.py)."""

from __future__ import annotations

import argparse
import json

NODES = ("tracker", "global_localizer", "map_server")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("what", choices=["dump"], help="dump: print the parameters")
    parser.add_argument("node", choices=NODES, help="the node whose parameters to print")


def node_config_class(node: str) -> type:
    """The config dataclass of `node` (imports the node's module, hence rclpy)."""
    if node == "tracker":
        from radar_lidar_loc.ros.tracker_node import TrackerNodeConfig

        return TrackerNodeConfig
    if node == "global_localizer":
        from radar_lidar_loc.ros.global_localizer_node import GlobalLocalizerNodeConfig

        return GlobalLocalizerNodeConfig
    from radar_lidar_loc.ros.map_server_node import MapServerConfig

    return MapServerConfig


def dump(node: str) -> str:
    """The YAML text: `<node>: ros__parameters:` with one `name: default  # doc` line per parameter."""
    from radar_lidar_loc.config import field_docs, flatten_fields

    cls = node_config_class(node)
    docs = field_docs(cls)
    lines = [f"# Every parameter of the `{node}` node with its default (`rll config dump {node}`).",
             f"{node}:", "  ros__parameters:"]
    for name, default, _t in flatten_fields(cls):
        value = json.dumps(list(default) if isinstance(default, tuple) else default)  # JSON scalars are YAML
        doc = docs.get(name, "")
        lines.append(f"    {name}: {value}" + (f"  # {doc}" if doc else ""))
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    print(dump(args.node), end="")
    return 0
