"""Writing the place-recognition keyframe database of a map store (docs/internal-api.md).

`keyframes/poses.csv` (id, x, y, yaw: base_link in the map frame, m and rad) and
`keyframes/ring_sector.npz` (allow_pickle=False) with `ids`, `occupancy`, `max_height`, `radar`,
each (K, rings, sectors) float32. Rows are streamed to raw scratch files while the map is built and
packed into the NPZ at the end (through memory maps), so memory does not grow with the drive.
"""

from __future__ import annotations

import csv
from collections import deque
from dataclasses import dataclass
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

    def add_rows(self, ids: np.ndarray, pose_rows: list[list[str]], occupancy: np.ndarray, max_height: np.ndarray,
                 radar: np.ndarray) -> None:
        """Several keyframes at once (a merge copying another store's): ids (n,), their poses.csv
        rows' x, y, yaw as written there (text, copied unchanged), three (n, rings, sectors) arrays."""
        n = len(ids)
        if len(pose_rows) != n:
            raise ValueError(f"{n} keyframe ids but {len(pose_rows)} pose rows")
        for kid, row in zip(ids, pose_rows, strict=True):
            self._csv.writerow([int(kid), *row])
        for name, arr in zip(ARRAYS, (occupancy, max_height, radar), strict=True):
            a = np.ascontiguousarray(arr, dtype="<f4")
            if a.shape != (n, *self.shape):
                raise ValueError(f"keyframe {name} rows have shape {a.shape}, expected {(n, *self.shape)}")
            self._raw[name].write(a.tobytes())
        self.ids.extend(int(k) for k in ids)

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
        # numpy's stub: **kwds might fill its allow_pickle: bool; these keys are array names.
        np.savez_compressed(self.dir / "ring_sector.npz", **arrays)  # type: ignore[arg-type]
        for name in ARRAYS:
            arrays.pop(name, None)
            (self.dir / f".{name}.f32").unlink()
        return k


@dataclass
class RadarImage:
    """A radar scan's ring x sector image (rings, sectors) float32 at its stamp, for the keyframes."""

    stamp_ns: int
    ring_sector: np.ndarray


class RadarBuffer:
    """Radar ring x sector images in time order; `at(stamp)` gives the one nearest in time.

    Queries come in increasing time; images older than the last answer are dropped, so the buffer
    holds only the images between the keyframes still pending and the present.
    """

    def __init__(self) -> None:
        self._items: deque[RadarImage] = deque()
        self.used = 0

    def __len__(self) -> int:
        return len(self._items)

    def add(self, image: RadarImage) -> None:
        self._items.append(image)

    def at(self, stamp_ns: int) -> np.ndarray | None:
        """The image nearest in time to `stamp_ns` (ns), or None if there is none yet."""
        items = self._items
        if not items:
            return None
        best = min(range(len(items)), key=lambda k: abs(int(items[k].stamp_ns) - int(stamp_ns)))
        for _ in range(best):
            items.popleft()
        self.used += 1
        return items[0].ring_sector
