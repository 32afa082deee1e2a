"""Test tool: the package lookups of the `ros2` CLI, for environments without it (ROS 2 from pip).

usage: ros2_lookup.py pkg prefix PKG
       ros2_lookup.py run PKG EXE [--ros-args --params-file FILE -p NAME:=VALUE -r FROM:=TO ...]

`pkg prefix` prints the package's install prefix from the ament index (AMENT_PREFIX_PATH), as
`ros2 pkg prefix` does. `run` resolves `<prefix>/lib/PKG/EXE` as `ros2 run` does, checks that it is
an executable file, that every `--params-file` exists and holds `ros__parameters` for the node
named EXE, and that every `-p NAME:=VALUE` names a parameter that params file declares; it prints
`resolved EXE` and does not start the node (test/test_colcon_build.py starts one). Any failure
exits 1 with one line naming what is wrong.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import yaml


def _fail(text: str) -> None:
    print(f"ros2_lookup: {text}", file=sys.stderr)
    raise SystemExit(1)


def _prefix(pkg: str) -> Path:
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        return Path(get_package_prefix(pkg))
    except PackageNotFoundError:
        _fail(f"package '{pkg}' not found in the ament index (AMENT_PREFIX_PATH={os.environ.get('AMENT_PREFIX_PATH')})")
        raise  # unreachable: _fail exits


def _flatten(params: dict, prefix: str = "") -> set[str]:
    """Parameter names of a `ros__parameters` mapping, nested sections as `a.b.c`."""
    names = set()
    for key, value in params.items():
        name = f"{prefix}{key}"
        names |= _flatten(value, f"{name}.") if isinstance(value, dict) else {name}
    return names


def _run(pkg: str, exe: str, args: list[str]) -> None:
    path = _prefix(pkg) / "lib" / pkg / exe
    if not path.is_file() or not os.access(path, os.X_OK):
        _fail(f"no executable {path}")
    if args and args[0] != "--ros-args":
        _fail(f"arguments after the executable must start with --ros-args, got {args[0]!r}")
    declared: set[str] | None = None
    overrides: list[str] = []
    i = 1
    while i < len(args):
        flag = args[i]
        if flag in ("--params-file", "-p", "-r") and i + 1 >= len(args):
            _fail(f"{flag} without a value")
        if flag == "--params-file":
            file = Path(args[i + 1])
            if not file.is_file():
                _fail(f"params file {file} does not exist")
            doc = yaml.safe_load(file.read_text()) or {}
            node = doc.get(exe, {}) if isinstance(doc, dict) else {}
            if not isinstance(node, dict) or not isinstance(node.get("ros__parameters"), dict):
                _fail(f"params file {file} has no {exe}: ros__parameters: section")
            declared = (declared or set()) | _flatten(node["ros__parameters"])
        elif flag == "-p":
            if ":=" not in args[i + 1]:
                _fail(f"-p takes NAME:=VALUE, got {args[i + 1]!r}")
            overrides.append(args[i + 1].split(":=", 1)[0])
        elif flag == "-r":
            if ":=" not in args[i + 1]:
                _fail(f"-r takes FROM:=TO, got {args[i + 1]!r}")
        else:
            _fail(f"unexpected ROS argument {flag!r}")
        i += 2
    if overrides and declared is None:
        _fail("-p given without a --params-file to check the names against")
    unknown = [n for n in overrides if declared is not None and n not in declared]
    if unknown:
        _fail(f"{exe} has no parameter(s) {', '.join(unknown)}")
    print(f"resolved {path}")


def main(argv: list[str]) -> None:
    if len(argv) == 3 and argv[:2] == ["pkg", "prefix"]:
        print(_prefix(argv[2]))
    elif len(argv) >= 3 and argv[0] == "run":
        _run(argv[1], argv[2], argv[3:])
    else:
        _fail(f"unsupported: ros2 {' '.join(argv)} (this tool does `pkg prefix` and `run` lookups only)")


if __name__ == "__main__":
    main(sys.argv[1:])
