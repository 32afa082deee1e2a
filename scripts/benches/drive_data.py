"""The simulated drive the pipeline, node and tracking benchmarks run on: a 200 m urban drive
(seed 1004) simulated and mapped once into ~/.cache/radar_lidar_loc/bench/ (about 40 s on the
2-core machine). Always this one drive, whatever else is cached: figures of two `make bench` runs
are then comparable (they once took the demo's drive when `make demo` had made one, so a run
after the demo measured another drive)."""

from __future__ import annotations

import os
from pathlib import Path


def cache_root() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "radar_lidar_loc"


def bench_drive() -> tuple[Path, Path]:
    """(query session directory, map store directory) of the benchmark drive."""
    out = cache_root() / "bench" / "urban-seed1004-200m"
    query, map_dir = out / "sim" / "query_session", out / "map"
    if not (map_dir / "map.yaml").is_file():
        from radar_lidar_loc.cli import main as rll

        rll(["simulate", "--world", "urban", "--seed", "1004", "--length-m", "200", "--out", str(out / "sim")])
        rll(["build-map", str(out / "sim" / "map_session"), "--out", str(map_dir)])
    return query, map_dir


def resident_mb(pid: int | str = "self") -> tuple[float, float]:
    """(current, peak) resident memory of a process in MB (VmRSS, VmHWM of /proc/PID/status)."""
    fields = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines() if ":" in line)
    return (int(fields["VmRSS"].split()[0]) / 1024.0, int(fields["VmHWM"].split()[0]) / 1024.0)
