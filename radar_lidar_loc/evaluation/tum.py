"""TUM trajectory files: one line per pose `t x y z qx qy qz qw` (t in seconds)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from radar_lidar_loc.atomic_files import write_text
from radar_lidar_loc.geometry import yaw_to_quaternion


def format_tum(stamps_ns: np.ndarray, poses: np.ndarray) -> str:
    """TUM text of planar poses (N, 3) (x, y m, yaw rad) at integer-nanosecond stamps; z = 0."""
    lines = []
    for t, (x, y, yaw) in zip(np.asarray(stamps_ns, dtype=np.int64), np.asarray(poses, dtype=np.float64), strict=True):
        qx, qy, qz, qw = yaw_to_quaternion(float(yaw))
        lines.append(f"{int(t) // 1_000_000_000}.{int(t) % 1_000_000_000:09d} {x:.6f} {y:.6f} 0.000000 "
                     f"{qx:.9f} {qy:.9f} {qz:.9f} {qw:.9f}")
    return "\n".join(lines) + ("\n" if lines else "")


def write_tum(path: str | Path, stamps_ns: np.ndarray, poses: np.ndarray) -> None:
    """Write `format_tum`'s text to `path` atomically."""
    write_text(path, format_tum(stamps_ns, poses))


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(stamps_s (N,), poses (N, 3)) from a TUM file written by `write_tum` (planar)."""
    data = np.loadtxt(path, ndmin=2)
    yaw = 2.0 * np.arctan2(data[:, 6], data[:, 7])
    return data[:, 0], np.stack([data[:, 1], data[:, 2], yaw], axis=1)
