"""Writing the place-recognition keyframe database of a map store (docs/internal-api.md).

`keyframes/poses.csv` (id, x, y, yaw: base_link in the map frame, m and rad) and
`keyframes/ring_sector.npz` (allow_pickle=False) with `ids`, `occupancy`, `max_height`, `radar`,
each (K, rings, sectors) float32. Rows are streamed to raw scratch files while the map is built and
packed into the NPZ at the end (through memory maps), so memory does not grow with the drive.
"""

from __future__ import annotations

import csv
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from radar_lidar_loc.geometry import Pose2

ARRAYS = ("occupancy", "max_height", "radar")


class KeyframeWriter:
    """Collects keyframes into `directory` (the map's `keyframes/`, inside the build's temp dir)."""

    def __init__(self, directory: Path, rings: int, sectors: int) -> None:
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.shape = (int(rings), int(sectors))
        self._csv_fh = (self.dir / "poses.csv").open("w", newline="")
        self._csv = csv.writer(self._csv_fh)
        self._csv.writerow(["id", "x", "y", "yaw"])
        self._raw = {name: (self.dir / f".{name}.f32").open("wb") for name in ARRAYS}
        self.ids: list[int] = []

    def add(self, kid: int, pose: Pose2, occupancy: np.ndarray, max_height: np.ndarray, radar: np.ndarray) -> None:
        """One keyframe: id, base_link pose (map frame), three (rings, sectors) images."""
        self._csv.writerow([int(kid), f"{pose.x:.4f}", f"{pose.y:.4f}", f"{pose.yaw:.6f}"])
        for name, arr in zip(ARRAYS, (occupancy, max_height, radar), strict=True):
            a = np.asarray(arr, dtype="<f4")
            if a.shape != self.shape:
                raise ValueError(f"keyframe {name} has shape {a.shape}, expected {self.shape}")
            self._raw[name].write(a.tobytes())
        self.ids.append(int(kid))

    def close(self) -> int:
        """Write `ring_sector.npz` and remove the scratch files; returns the number of keyframes."""
        self._csv_fh.close()
        for fh in self._raw.values():
            fh.close()
        k = len(self.ids)
        arrays: dict[str, np.ndarray] = {"ids": np.asarray(self.ids, dtype=np.int64)}
        for name in ARRAYS:
            path = self.dir / f".{name}.f32"
            arrays[name] = (np.memmap(path, dtype="<f4", mode="r", shape=(k, *self.shape)) if k
                            else np.zeros((0, *self.shape), dtype=np.float32))
        np.savez_compressed(self.dir / "ring_sector.npz", **arrays)
        for name in ARRAYS:
            arrays.pop(name, None)
            (self.dir / f".{name}.f32").unlink()
        return k


class NearestRadar:
    """The radar ring x sector image nearest in time to increasing query stamps.

    `frames` yields objects with `stamp_ns` and `scan` (a `PolarScan`) in time order; it is read
    lazily and only the two scans bracketing the query are held. Ring x sector images are computed
    once per scan used.
    """

    def __init__(self, frames: Iterator | None, rings: int, sectors: int, max_range_m: float) -> None:
        self._it = iter(frames) if frames is not None else None
        self._args = (rings, sectors, max_range_m)
        self._prev = None
        self._next = None
        self._cache: dict[int, np.ndarray] = {}
        self.used = 0
        if self._it is not None:
            self._next = next(self._it, None)

    def at(self, stamp_ns: int) -> np.ndarray | None:
        """Ring x sector (rings, sectors) float32 of the radar scan nearest to `stamp_ns`, or None."""
        if self._it is None:
            return None
        while self._next is not None and self._next.stamp_ns <= stamp_ns:
            self._prev, self._next = self._next, next(self._it, None)
        cands = [f for f in (self._prev, self._next) if f is not None]
        if not cands:
            return None
        best = min(cands, key=lambda f: abs(int(f.stamp_ns) - int(stamp_ns)))
        key = int(best.stamp_ns)
        if key not in self._cache:
            self._cache = {k: v for k, v in self._cache.items() if k >= int(self._prev.stamp_ns if self._prev
                                                                                else key)}
            self._cache[key] = best.scan.to_ring_sector(*self._args)
            self.used += 1
        return self._cache[key]
