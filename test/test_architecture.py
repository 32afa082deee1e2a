"""The package's import rules (docs/architecture.md): rclpy and ROS messages only in ros/, the core
never imports ros/, commands/ or the CLI, and nn/ stays below place_recognition/ and tracking/."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "radar_lidar_loc"
ROS_MODULES = ("rclpy", "geometry_msgs", "sensor_msgs", "nav_msgs", "std_msgs", "std_srvs", "diagnostic_msgs",
               "rosgraph_msgs", "tf2_ros")
CORE = ("tracking", "place_recognition", "mapping", "nn", "datasets", "sim", "training")


def _imports() -> dict[str, set[str]]:
    """module path (relative to the package, e.g. 'tracking/localizer.py') -> every module it imports
    anywhere (top level or inside functions)."""
    out = {}
    for f in sorted(PACKAGE.rglob("*.py")):
        names = set()
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, ast.Import):
                names |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module)
        out[f.relative_to(PACKAGE).as_posix()] = names
    return out


def _package(rel: str) -> str:
    return rel.split("/")[0] if "/" in rel else ""  # "" = a top-level module


def test_rclpy_and_ros_messages_only_in_ros():
    bad = {rel: sorted(n for n in names if n.split(".")[0] in ROS_MODULES)
           for rel, names in _imports().items() if _package(rel) != "ros"}
    assert not {k: v for k, v in bad.items() if v}, bad


def test_the_core_imports_neither_ros_nor_commands_nor_the_cli():
    bad = {}
    for rel, names in _imports().items():
        if _package(rel) in CORE or (_package(rel) == "" and rel not in ("cli.py", "__init__.py")):
            hits = sorted(n for n in names if n.startswith(("radar_lidar_loc.ros", "radar_lidar_loc.commands"))
                          or n == "radar_lidar_loc.cli")
            if hits:
                bad[rel] = hits
    assert not bad, bad


def test_nn_is_below_place_recognition_and_tracking_and_place_recognition_below_tracking():
    imports = _imports()
    for rel, names in imports.items():
        if _package(rel) == "nn":
            assert not any(n.startswith(("radar_lidar_loc.place_recognition", "radar_lidar_loc.tracking"))
                           for n in names), (rel, names)
        if _package(rel) == "place_recognition":
            assert not any(n.startswith("radar_lidar_loc.tracking") for n in names), (rel, names)


def test_what_the_nodes_run_never_imports_torch():
    """Inference runs the networks' ONNX twins with OpenCV (nn.onnx_net): tracking/,
    place_recognition/, mapping/ and ros/ import no torch anywhere (torch alone is ~244 MB resident;
    docs/performance.md), nor do the inference modules of nn/."""
    inference_nn = ("nn/onnx_net.py", "nn/onnx_metadata.py", "nn/specs.py")
    bad = {rel: sorted(n for n in names if n.split(".")[0] == "torch")
           for rel, names in _imports().items()
           if _package(rel) in ("tracking", "place_recognition", "mapping", "ros") or rel in inference_nn}
    assert not {k: v for k, v in bad.items() if v}, bad
