"""`MapStore` (public API, docs/contracts.md §5): a map store directory opened lazily.

Layout (contract 2): `map.yaml`, `tiles/<id>.png`, `keyframes/`. Tiles are read on demand into a
bounded LRU cache, so the memory a store uses is set by `cache_tiles`, not by the map's size.

Frames: `window()` takes the pose of any frame (usually `base_link` or `radar`) in the `map`
frame and returns the map in that frame's BEV convention (docs/internal-api.md: row 0 = forward,
column 0 = left, centre pixel at the pose). `occupancy_grid_window()` and `full_map()` return
axis-aligned grids in the nav_msgs/OccupancyGrid convention (see `GridWindow`).

One module, over 400 lines: the public `MapStore` (contract 5) with its tile cache, windows, grids
and keyframe access, which share the validated metadata and the LRU cache.
"""

from __future__ import annotations

import csv
import hashlib
import math
import os
import re
import threading
import time
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml

from radar_lidar_loc.errors import BadInputError, BadMapError
from radar_lidar_loc.mapping.tiles import ENCODING_NAME, TileGrid, parse_tile_id, read_tile_png, tile_id

FORMAT_VERSION = 1
# `full_map` keeps the whole-map grid within this many cells per side (a 2048 x 2048 /map is 4 MiB,
# 2 km of map at 1 m; a larger map gets coarser cells, so /map stays bounded however big the map).
FULL_MAP_MAX_CELLS = 2048
REQUIRED_FIELDS = ("format_version", "frame", "resolution_m", "tile_size_m", "tiles", "height_band",
                   "occupancy_encoding", "pixel_convention", "source_session", "keyframes")
BAD_TILE_POLICIES = ("raise", "unknown")


@dataclass
class GridWindow:
    """An axis-aligned map-frame grid, nav_msgs/OccupancyGrid convention.

    `data` (height, width) int8, row-major from the origin corner: cell (row i, column j) covers
    x in [origin_x + j * res, origin_x + (j + 1) * res), y in [origin_y + i * res, ...), i.e. +x
    along columns, +y along rows. `origin_x`, `origin_y` is the map-frame position (m) of the outer
    corner of cell (0, 0); the origin's orientation is the identity (yaw 0). Values: 0..100 =
    occupancy in percent, -1 = unknown (outside the map, or a tile that could not be read).
    """

    data: np.ndarray
    origin_x: float
    origin_y: float
    resolution_m: float
    bad_tiles: list[str] = field(default_factory=list)

    @property
    def width(self) -> int:
        return int(self.data.shape[1])

    @property
    def height(self) -> int:
        return int(self.data.shape[0])


@dataclass
class KeyframeData:
    """The place-recognition database of a map (docs/internal-api.md, keyframes)."""

    ids: np.ndarray  # (K,) int64
    poses: np.ndarray  # (K, 3) x, y, yaw of base_link in the map frame (m, rad)
    occupancy: np.ndarray  # (K, rings, sectors) float32 lidar-submap occupancy in {0, 1}
    max_height: np.ndarray  # (K, rings, sectors) float32 max point height above ground (m)
    radar: np.ndarray  # (K, rings, sectors) float32 map drive's radar ring x sector image


@dataclass
class CacheStats:
    hits: int = 0
    misses: int = 0
    evictions: int = 0
    load_time_s: float = 0.0  # total time spent reading and decoding tiles
    last_load_s: float = 0.0


class MapStore:
    """A map store directory (contract 2) with lazily loaded tiles.

    Args:
        path: the map directory (holds `map.yaml`).
        cache_tiles: how many tiles stay in memory at most (each 8-bit S x S plus a 1/3 pyramid).
        bad_tiles: "raise" (default): a missing/truncated/corrupt tile raises `BadMapError` naming
            it when a window needs it; "unknown": such a tile is treated as unknown area (0 in
            `window`, -1 in grids), recorded in `self.bad_tiles` (id -> message) and not retried.

    Raises `BadMapError` at construction if `map.yaml` is missing, malformed, of another format
    version, lacks a required field, or names a tile whose file is absent.
    """

    def __init__(self, path: str | Path, cache_tiles: int = 64, bad_tiles: str = "raise") -> None:
        self.path = Path(path)
        if int(cache_tiles) < 1:
            raise BadInputError(f"cache_tiles must be >= 1, got {cache_tiles}")
        if bad_tiles not in BAD_TILE_POLICIES:
            raise BadInputError(f"bad_tiles must be one of {BAD_TILE_POLICIES}, got '{bad_tiles}'")
        self.cache_tiles = int(cache_tiles)
        self.bad_tile_policy = bad_tiles
        self.meta, self.meta_sha, ij, mins = _load_metadata(self.path)
        self.grid = TileGrid(float(self.meta["resolution_m"]), float(self.meta["tile_size_m"]))
        # The tile index: (i, j) packed into one int64 per tile, sorted, looked up by bisection.
        # A dict of tuples and id strings would cost ~250 bytes a tile (10 MB at 1000 km); this is 8.
        t = self.grid.tile_size_m
        off = np.flatnonzero((np.abs(mins - ij * t) > 1e-6).any(axis=1))
        if len(off):
            n = int(off[0])
            raise BadMapError(f"{self.path / 'map.yaml'}: tile '{tile_id(*ij[n])}' has min_x, min_y "
                              f"{tuple(float(v) for v in mins[n])}, but its id puts it at {tuple(float(v) for v in ij[n] * t)} "
                              f"on the {t} m grid: corrupt tile list")
        del mins
        keys = _pack(ij[:, 0], ij[:, 1])
        order = np.argsort(keys, kind="stable")
        self._keys = keys[order]
        self._ij = ij[order]
        if len(keys) and (dup := np.flatnonzero(self._keys[1:] == self._keys[:-1])).size:
            raise BadMapError(f"{self.path / 'map.yaml'}: tile '{tile_id(*self._ij[dup[0]])}' is listed twice")
        # map.yaml's list as the index gives it (its dicts would be most of a large map's memory).
        self.meta["tiles"] = _TileList(self)
        present = {p.name for p in os.scandir(self.path / "tiles")} if (self.path / "tiles").is_dir() else set()
        missing = [tid for tid in self.tile_ids if f"{tid}.png" not in present]
        del present
        if missing:
            more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
            raise BadMapError(f"map {self.path}: tile file(s) missing from tiles/: {', '.join(missing[:3])}{more}; "
                              "the map is incomplete, rebuild it with rll build-map")
        if len(self._ij):
            lo, hi = self._ij.min(axis=0), self._ij.max(axis=0)
            self._bounds = (float(lo[0] * t), float(lo[1] * t), float((hi[0] + 1) * t), float((hi[1] + 1) * t))
        else:
            self._bounds = (0.0, 0.0, 0.0, 0.0)
        self._cache: OrderedDict[str, list[np.ndarray]] = OrderedDict()
        self._lock = threading.Lock()
        self.stats = CacheStats()
        self.bad_tiles: dict[str, str] = {}
        self.saturation = int(self.meta["occupancy_encoding"].get("saturation_hits", 1))

    # ------------------------------------------------------------------ metadata
    @property
    def tile_ids(self) -> list[str]:
        """Every tile's id, in (i, j) order."""
        return [tile_id(int(i), int(j)) for i, j in self._ij]

    def __len__(self) -> int:
        """The number of tiles."""
        return len(self._keys)

    def has_tile(self, tid: str) -> bool:
        try:
            return self._lookup(*parse_tile_id(tid)) is not None
        except BadMapError:
            return False

    def _lookup(self, i: int, j: int) -> str | None:
        """The id of tile (i, j), or None where the map has none (a bisection of the sorted index)."""
        key = (int(i) << 32) + (int(j) + (1 << 31))
        k = int(np.searchsorted(self._keys, key))
        if k < len(self._keys) and int(self._keys[k]) == key:
            return tile_id(i, j)
        return None

    @property
    def resident_tiles(self) -> int:
        """Tiles in memory now (never more than `cache_tiles`)."""
        return len(self._cache)

    @property
    def resident_tile_ids(self) -> list[str]:
        with self._lock:
            return list(self._cache.keys())

    def bounds(self) -> tuple[float, float, float, float]:
        """(min_x, min_y, max_x, max_y) of the tiles, map frame, metres."""
        return self._bounds

    def tile_path(self, tid: str) -> Path:
        return self.path / "tiles" / f"{tid}.png"

    # ------------------------------------------------------------------ tiles
    def _levels(self, tid: str, min_level: int, policy: str) -> list[np.ndarray] | None:
        """The tile's pyramid (level 0 = full resolution) up to `min_level`, through the LRU.

        A tile that cannot be read is remembered in `bad_tiles` (and not retried); then it raises
        `BadMapError` under the "raise" policy and returns None under "unknown".
        """
        with self._lock:
            levels = self._cache.get(tid)
            if levels is not None:
                self._cache.move_to_end(tid)
                self.stats.hits += 1
            elif tid in self.bad_tiles:
                if policy == "raise":
                    raise BadMapError(self.bad_tiles[tid])
                return None
        if levels is None:
            t0 = time.perf_counter()
            try:
                img = read_tile_png(self.tile_path(tid), tid, self.grid.tile_px)
            except BadMapError as exc:
                with self._lock:
                    self.bad_tiles[tid] = str(exc)
                if policy == "raise":
                    raise
                return None
            levels = [img]
            dt = time.perf_counter() - t0
            with self._lock:
                self.stats.misses += 1
                self.stats.load_time_s += dt
                self.stats.last_load_s = dt
                self._cache[tid] = levels
                while len(self._cache) > self.cache_tiles:
                    self._cache.popitem(last=False)
                    self.stats.evictions += 1
        while len(levels) <= min_level:
            levels.append(_max_pool(levels[-1], 2))
        return levels

    def tile(self, tid: str) -> np.ndarray:
        """Tile `tid` as (S, S) uint8 (north-up, see `tiles.py`), loaded through the cache."""
        if not self.has_tile(tid):
            raise BadInputError(f"tile '{tid}' is not in map {self.path}")
        levels = self._levels(tid, 0, "raise")
        assert levels is not None  # the "raise" policy raises instead of returning None
        return levels[0]

    # ------------------------------------------------------------------ sampling
    def _pick_level(self, resolution_m: float) -> int:
        level = 0
        s = self.grid.tile_px
        while (self.grid.resolution_m * 2 ** (level + 1) <= resolution_m * (1 + 1e-6)
               and s % 2 ** (level + 1) == 0 and level < 6):
            level += 1
        return level

    def _sample(self, affine: np.ndarray, width: int, height: int, resolution_m: float,
                on_bad_tile: str | None) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """Sample the map through `affine` (2x3: output (column, row) -> map (x, y), metres).

        Returns (values float32 (H, W) in [0, 1], known uint8 (H, W) in {0, 1}, bad tile ids).
        """
        policy = on_bad_tile or self.bad_tile_policy
        if policy not in BAD_TILE_POLICIES:
            raise BadInputError(f"on_bad_tile must be one of {BAD_TILE_POLICIES}, got '{policy}'")
        level = self._pick_level(resolution_m)
        lr = self.grid.resolution_m * 2 ** level
        sl = self.grid.tile_px // 2 ** level
        corners = np.array([[-0.5, -0.5, 1], [width - 0.5, -0.5, 1], [-0.5, height - 0.5, 1],
                            [width - 0.5, height - 0.5, 1]], dtype=np.float64)
        mxy = corners @ affine.T
        # Global level pixels: column k centred at x = (k + 0.5) lr; row l centred at y = -(l + 0.5) lr.
        k0 = math.floor(mxy[:, 0].min() / lr) - 1
        k1 = math.floor(mxy[:, 0].max() / lr) + 2
        l0 = math.floor(-mxy[:, 1].max() / lr) - 1
        l1 = math.floor(-mxy[:, 1].min() / lr) + 2
        rw, rh = k1 - k0, l1 - l0
        region = np.zeros((rh, rw), dtype=np.float32)
        known = np.zeros((rh, rw), dtype=np.uint8)
        bad: list[str] = []
        for i in range(math.floor(k0 / sl), math.floor((k1 - 1) / sl) + 1):
            for b in range(math.floor(l0 / sl), math.floor((l1 - 1) / sl) + 1):
                tid = self._lookup(i, -b - 1)
                if tid is None:
                    continue
                levels = self._levels(tid, level, policy)
                if levels is None:
                    bad.append(tid)
                    continue
                img = levels[level]
                # Tile columns [i sl, (i+1) sl), rows [b sl, (b+1) sl) in global level pixels.
                ca, cb = max(k0, i * sl), min(k1, (i + 1) * sl)
                ra, rb = max(l0, b * sl), min(l1, (b + 1) * sl)
                region[ra - l0:rb - l0, ca - k0:cb - k0] = img[ra - b * sl:rb - b * sl, ca - i * sl:cb - i * sl]
                known[ra - l0:rb - l0, ca - k0:cb - k0] = 1
        m = np.empty((2, 3), dtype=np.float64)
        m[0] = affine[0] / lr
        m[0, 2] -= 0.5 + k0
        m[1] = -affine[1] / lr
        m[1, 2] -= 0.5 + l0
        flags = cv2.WARP_INVERSE_MAP
        values: np.ndarray = cv2.warpAffine(region, m, (width, height), flags=cv2.INTER_LINEAR | flags,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        mask = cv2.warpAffine(known, m, (width, height), flags=cv2.INTER_NEAREST | flags,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        values *= np.float32(1.0 / 255.0)
        return values, mask, bad

    def window_with_mask(self, x: float, y: float, yaw: float, size_px: int, resolution_m: float,
                         on_bad_tile: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """`window` plus a (W, W) bool mask: True where the map is known (inside a readable tile)."""
        if size_px <= 0 or not resolution_m > 0:
            raise BadInputError(f"window needs size_px > 0 and resolution_m > 0, got {size_px}, {resolution_m}")
        if not all(math.isfinite(v) for v in (x, y, yaw)):
            raise BadInputError(f"window pose must be finite, got ({x}, {y}, {yaw})")
        c, s = math.cos(yaw), math.sin(yaw)
        c0 = (size_px - 1) / 2.0
        res = float(resolution_m)
        # Output pixel (column u, row v) is the body point ((c0 - v) res, (c0 - u) res) at pose (x, y, yaw).
        affine = np.array([[s * res, -c * res, x + res * c0 * (c - s)],
                           [-c * res, -s * res, y + res * c0 * (s + c)]], dtype=np.float64)
        values, mask, _ = self._sample(affine, size_px, size_px, res, on_bad_tile)
        return values, mask.astype(bool)

    def window(self, x: float, y: float, yaw: float, size_px: int, resolution_m: float,
               on_bad_tile: str | None = None) -> np.ndarray:
        """The map around a pose, float32 (W, W) occupancy in [0, 1], contract 5.

        Args:
            x, y, yaw: pose of the frame (base_link, radar, ...) in the map frame (m, rad).
            size_px: W; resolution_m: metres per output pixel.
            on_bad_tile: override of the store's bad-tile policy for this call.

        Row 0 = forward (+x of the pose), column 0 = left (+y), pixel (r, c) is the body point
        ((c0 - r) res, (c0 - c) res) with c0 = (W - 1) / 2, as `PolarScan.to_cartesian`. Area
        outside the map is 0. Sampling is bilinear; an output coarser than the tiles samples a
        2^k pyramid level built by max-pooling (an occupied 0.25 m pixel keeps its 0.5 m cell
        occupied, so thin walls do not fade), the finest level not finer than the output.
        """
        return self.window_with_mask(x, y, yaw, size_px, resolution_m, on_bad_tile)[0]

    def occupancy_grid_window(self, cx: float, cy: float, size_m: float, resolution_m: float,
                              on_bad_tile: str | None = None) -> GridWindow:
        """Axis-aligned square grid of side ~`size_m` centred on (cx, cy) (map frame, m), ready for
        nav_msgs/OccupancyGrid (see `GridWindow`). The origin snaps to the output grid so windows
        from nearby centres line up cell for cell."""
        if not (size_m > 0 and resolution_m > 0):
            raise BadInputError(f"grid window needs size_m > 0 and resolution_m > 0, got {size_m}, {resolution_m}")
        n = max(1, int(round(size_m / resolution_m)))
        res = float(resolution_m)
        ox = math.floor((cx - n * res / 2.0) / res) * res
        oy = math.floor((cy - n * res / 2.0) / res) * res
        affine = np.array([[res, 0.0, ox + 0.5 * res], [0.0, res, oy + 0.5 * res]], dtype=np.float64)
        values, mask, bad = self._sample(affine, n, n, res, on_bad_tile)
        return GridWindow(_to_occupancy(values, mask), ox, oy, res, bad)

    def full_map(self, resolution_m: float = 1.0, max_cells: int = FULL_MAP_MAX_CELLS,
                 cache: bool = False) -> GridWindow:
        """The whole map, max-pooled to ~`resolution_m`, as an OccupancyGrid-ready `GridWindow`.

        The resolution is rounded so that a whole number of cells fits a tile, and coarsened so
        that neither side has more than `max_cells` cells (then to a cell that divides the tile's
        pixels, or to a whole number of tiles per cell): the grid's size is bounded whatever the
        map's. Tiles are read one at a time without entering the cache (so a window's working set
        is not evicted); unreadable tiles are -1 and listed in `bad_tiles` (and `self.bad_tiles`).
        It reads every tile: `FullMapJob` does the same in steps. With `cache`, the grid is read
        from, or written to, the store's `full_map_<res>m_<cells>.npz` (docs/contracts.md §2).
        """
        if cache:
            cached = self.load_full_map_cache(resolution_m, max_cells)
            if cached is not None:
                return cached
        job = FullMapJob(self, resolution_m, max_cells)
        job.step()
        grid = job.result()
        if cache:
            self.save_full_map_cache(grid, resolution_m, max_cells)
        return grid

    def full_map_cache_path(self, resolution_m: float, max_cells: int) -> Path:
        return self.path / f"full_map_{float(resolution_m):g}m_{int(max_cells)}.npz"

    def load_full_map_cache(self, resolution_m: float, max_cells: int) -> GridWindow | None:
        """The cached `full_map(resolution_m, max_cells)` if present, readable and made from this
        `map.yaml` (its hash), else None."""
        path = self.full_map_cache_path(resolution_m, max_cells)
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                if str(z["source_sha"]) != self.meta_sha:
                    return None
                data = z["data"]
                origin = z["origin"].astype(np.float64)
                res = float(z["resolution_m"])
        except (OSError, KeyError, ValueError):
            return None  # unreadable or of another layout: rebuilt and rewritten
        if data.dtype != np.int8 or data.ndim != 2 or origin.shape != (2,):
            return None
        return GridWindow(data, float(origin[0]), float(origin[1]), res, [])

    def save_full_map_cache(self, grid: GridWindow, resolution_m: float, max_cells: int) -> Path | None:
        """Write `grid` as the store's full-map cache; None (nothing written) when the grid holds
        unreadable tiles (they are to be reported again) or the map directory is read-only."""
        from radar_lidar_loc.atomic_files import atomic_path

        if grid.bad_tiles:
            return None
        path = self.full_map_cache_path(resolution_m, max_cells)
        try:
            with atomic_path(path) as tmp:
                np.savez_compressed(tmp, data=grid.data, origin=np.array([grid.origin_x, grid.origin_y]),
                                    resolution_m=np.array(grid.resolution_m), source_sha=np.array(self.meta_sha))
        except OSError:
            return None
        return path

    # ------------------------------------------------------------------ keyframes
    def keyframe_data(self) -> KeyframeData:
        """Read and check `keyframes/poses.csv` and `keyframes/ring_sector.npz`."""
        kdir = self.path / "keyframes"
        poses_csv, npz_path = kdir / "poses.csv", kdir / "ring_sector.npz"
        for p in (poses_csv, npz_path):
            if not p.is_file():
                raise BadMapError(f"map {self.path}: {p.relative_to(self.path)} is missing; rebuild with rll build-map")
        try:
            with poses_csv.open(newline="") as fh:
                rows = list(csv.DictReader(fh))
            ids_csv = np.array([int(r["id"]) for r in rows], dtype=np.int64)
            poses = np.array([[float(r["x"]), float(r["y"]), float(r["yaw"])] for r in rows],
                             dtype=np.float64).reshape(-1, 3)
        except (KeyError, ValueError, TypeError) as exc:
            raise BadMapError(f"{poses_csv} is malformed (need columns id,x,y,yaw): {exc}") from exc
        try:
            with np.load(npz_path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in ("ids", "occupancy", "max_height", "radar")}
        except (KeyError, ValueError, OSError) as exc:
            raise BadMapError(f"{npz_path} is corrupt or lacks ids/occupancy/max_height/radar: {exc}") from exc
        k = len(ids_csv)
        if not np.array_equal(arrays["ids"], ids_csv):
            raise BadMapError(f"{npz_path} ids do not match {poses_csv}: the keyframe database is inconsistent")
        for name in ("occupancy", "max_height", "radar"):
            a = arrays[name]
            if a.ndim != 3 or a.shape[0] != k:
                raise BadMapError(f"{npz_path}: '{name}' has shape {a.shape}, expected ({k}, rings, sectors)")
        return KeyframeData(ids_csv, poses, arrays["occupancy"].astype(np.float32),
                            arrays["max_height"].astype(np.float32), arrays["radar"].astype(np.float32))

    def keyframes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(ids (K,), poses (K, 3) map-frame base_link x, y, yaw, lidar ring x sector occupancy (K, R, S))."""
        kd = self.keyframe_data()
        return kd.ids, kd.poses, kd.occupancy


class FullMapJob:
    """`MapStore.full_map` built in steps, so a server can answer requests in between.

    `step(budget_s)` reads tiles (in index order, one at a time) until `budget_s` seconds have
    passed (at least one tile; all of them without a budget) and says whether all are done;
    `result()` is the grid once they are. Memory: the output grid (at most `max_cells` squared)
    and one tile.
    """

    def __init__(self, store: MapStore, resolution_m: float = 1.0, max_cells: int = FULL_MAP_MAX_CELLS) -> None:
        if not resolution_m > 0:
            raise BadInputError(f"full map resolution must be positive, got {resolution_m}")
        if int(max_cells) < 1:
            raise BadInputError(f"full map max_cells must be >= 1, got {max_cells}")
        self.store = store
        g = store.grid
        t, s = g.tile_size_m, g.tile_px
        min_x, min_y, max_x, max_y = store.bounds()
        ni = int(round((max_x - min_x) / t))
        nj = int(round((max_y - min_y) / t))
        self.i0, self.j0 = int(round(min_x / t)), int(round(min_y / t))
        side = max(ni, nj, 1)
        # Tiles per cell: what the resolution asks for, more where the grid would exceed max_cells.
        self.tiles_per_cell = max(int(round(resolution_m / t)) if resolution_m >= t else 1,
                                  math.ceil(side / int(max_cells)))
        if self.tiles_per_cell > 1:
            m = self.tiles_per_cell
            self.per_tile = 0
            res = t * m
            shape = (math.ceil(nj / m), math.ceil(ni / m))
        else:
            per_tile = min(max(1, int(round(t / resolution_m))), s)
            cap = int(max_cells) // side
            if per_tile > cap:  # coarser cells that divide the tile (max-pooled), within the cap
                per_tile = max(d for d in range(1, cap + 1) if s % d == 0)
            self.per_tile = per_tile
            res = t / per_tile
            shape = (nj * per_tile, ni * per_tile)
        self.grid = GridWindow(np.full(shape, -1, dtype=np.int8), min_x, min_y, res, [])
        self._next = 0
        self.seconds = 0.0

    @property
    def done(self) -> bool:
        return self._next >= len(self.store._ij)

    @property
    def tiles_done(self) -> int:
        return self._next

    def step(self, budget_s: float = math.inf) -> bool:
        t0 = time.perf_counter()
        st, out = self.store, self.grid.data
        s = st.grid.tile_px
        while not self.done:
            i, j = (int(v) for v in st._ij[self._next])
            self._next += 1
            tid = tile_id(i, j)
            with st._lock:
                cached = st._cache.get(tid)
            try:
                img = cached[0] if cached is not None else read_tile_png(st.tile_path(tid), tid, s)
            except BadMapError as exc:
                with st._lock:
                    st.bad_tiles[tid] = str(exc)
                self.grid.bad_tiles.append(tid)
            else:
                if self.per_tile:
                    p = self.per_tile
                    small = (_max_pool(img, s // p) if (s // p) * p == s
                             else cv2.resize(img, (p, p), interpolation=cv2.INTER_AREA))
                    occ = np.rint(small.astype(np.float32) * (100.0 / 255.0)).astype(np.int8)
                    r0, c0 = (j - self.j0) * p, (i - self.i0) * p
                    out[r0:r0 + p, c0:c0 + p] = occ[::-1]  # north-up tile -> rows from min_y
                else:
                    m = self.tiles_per_cell
                    r, c = (j - self.j0) // m, (i - self.i0) // m
                    out[r, c] = max(int(out[r, c]), int(round(int(img.max()) * 100.0 / 255.0)))
            if time.perf_counter() - t0 >= budget_s:
                break
        self.seconds += time.perf_counter() - t0
        return self.done

    def result(self) -> GridWindow:
        if not self.done:
            raise RuntimeError(f"full map not finished: {self._next} of {len(self.store._ij)} tiles read")
        return self.grid


class _TileList(Sequence):
    """`meta["tiles"]` of an open store: the `{id, min_x, min_y}` entries made on demand from the
    tile index (a 1000 km map would otherwise keep ~26 000 dicts in memory)."""

    def __init__(self, store: MapStore) -> None:
        self._ij = store._ij
        self._t = store.grid.tile_size_m

    def __len__(self) -> int:
        return len(self._ij)

    def __getitem__(self, k):
        if isinstance(k, slice):
            return [self[n] for n in range(*k.indices(len(self)))]
        i, j = (int(v) for v in self._ij[k])
        return {"id": tile_id(i, j), "min_x": float(i * self._t), "min_y": float(j * self._t)}


def _pack(i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Tile (i, j) -> one int64 key, ordered as (i, j) (j offset into 32 bits)."""
    return (np.asarray(i, dtype=np.int64) << 32) + (np.asarray(j, dtype=np.int64) + (1 << 31))


def _max_pool(img: np.ndarray, f: int) -> np.ndarray:
    """(S, S) -> (S/f, S/f): max over f x f blocks (S divisible by f)."""
    if f == 1:
        return img
    s0, s1 = img.shape[0] // f, img.shape[1] // f
    return img[: s0 * f, : s1 * f].reshape(s0, f, s1, f).max(axis=(1, 3))


def _to_occupancy(values: np.ndarray, known: np.ndarray) -> np.ndarray:
    occ = np.rint(values * 100.0).astype(np.int8)
    occ[known == 0] = -1
    return occ


# map.yaml's tile list as `write_map_yaml` writes it, the last key: read without building a YAML
# node per value (26 000 tiles: 3 s and 100 MB with libyaml, 0.05 s this way). Any other layout
# is read as YAML.
_TILE_LIST = b"\ntiles:\n"
_INT = rb"(-?(?:0|[1-9][0-9]*))"
_FLOAT = rb"(-?[0-9]+\.[0-9]*(?:e[-+][0-9]+)?)"
_TILE_ROW = re.compile(rb"- id: x" + _INT + rb"_y" + _INT + rb"\n  min_x: " + _FLOAT + rb"\n  min_y: " + _FLOAT + rb"\n")
_TILE_ROW_FIXED = 30  # the characters of a row outside its four numbers


def _read_tile_rows(raw: bytes) -> tuple[bytes, np.ndarray, np.ndarray] | None:
    """(the YAML before the tile list, ij (N, 2) int64, min_x/min_y (N, 2) float64) when `raw` ends
    with a tile list in the writer's layout, else None."""
    k = raw.rfind(_TILE_LIST)
    if k < 0:
        return None
    body = raw[k + len(_TILE_LIST):]
    rows = _TILE_ROW.findall(body)
    # Non-overlapping matches whose lengths add up to the body's cover all of it: nothing else is there.
    if not rows or _TILE_ROW_FIXED * len(rows) + sum(len(g) for r in rows for g in r) != len(body):
        return None
    a = np.array(rows)
    return raw[:k + 1], a[:, :2].astype(np.int64), a[:, 2:].astype(np.float64)


def _yaml_load(raw: bytes, yml: Path):
    try:
        # libyaml's loader where PyYAML has it.
        return yaml.load(raw, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    except yaml.YAMLError as exc:
        raise BadMapError(f"{yml} is not valid YAML: {exc}") from exc


def _load_metadata(path: Path) -> tuple[dict, str, np.ndarray, np.ndarray]:
    """Read and validate `map.yaml`; `BadMapError` naming what is wrong. -> (content without the
    tile list, the first 16 hex digits of the file's SHA-256, the tiles' (i, j) (N, 2) int64 and
    their min_x, min_y (N, 2) float64, in the file's order)."""
    if not path.is_dir():
        raise BadMapError(f"map directory {path} does not exist; build one with rll build-map SESSION --out {path}")
    yml = path / "map.yaml"
    if not yml.is_file():
        raise BadMapError(f"{yml} is missing: {path} is not a map store (or its build did not finish)")
    raw = yml.read_bytes()
    fast = _read_tile_rows(raw)
    meta = None
    if fast is not None:
        try:
            meta = yaml.load(fast[0], Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
        except yaml.YAMLError:
            meta = None  # not what it looked like: read the whole file as YAML below
        if not isinstance(meta, dict) or "tiles" in meta:
            meta = None
    if meta is None:
        fast = None
        meta = _yaml_load(raw, yml)
    if not isinstance(meta, dict):
        raise BadMapError(f"{yml} must hold a mapping")
    if fast is not None:
        meta["tiles"] = []  # stands for the rows read: checked below
    missing = [f for f in REQUIRED_FIELDS if f not in meta]
    if missing:
        raise BadMapError(f"{yml} lacks required field(s): {', '.join(missing)}")
    if meta["format_version"] != FORMAT_VERSION:
        raise BadMapError(f"{yml} has format_version {meta['format_version']!r}; this version reads "
                          f"{FORMAT_VERSION}: rebuild the map with this version's rll build-map")
    if meta["frame"] != "map":
        raise BadMapError(f"{yml}: frame is {meta['frame']!r}, expected 'map'")
    for key in ("resolution_m", "tile_size_m"):
        v = meta[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
            raise BadMapError(f"{yml}: {key} must be a positive number, got {v!r}")
    enc = meta["occupancy_encoding"]
    if not isinstance(enc, dict) or enc.get("name") != ENCODING_NAME:
        raise BadMapError(f"{yml}: occupancy_encoding must be {{name: {ENCODING_NAME}, ...}}, got {enc!r}")
    sat = enc.get("saturation_hits")
    if isinstance(sat, bool) or not isinstance(sat, int) or sat < 1:
        raise BadMapError(f"{yml}: occupancy_encoding.saturation_hits must be an integer >= 1, got {sat!r}")
    sessions = meta.get("sessions")
    if sessions is not None and (not isinstance(sessions, list) or not all(isinstance(e, dict) for e in sessions)):
        raise BadMapError(f"{yml}: sessions must be a list of {{fingerprint, path, provenance, keyframes, ...}}")
    if fast is not None:
        ij, mins = fast[1], fast[2]
    else:
        tiles = meta["tiles"]
        if not isinstance(tiles, list):
            raise BadMapError(f"{yml}: tiles must be a list of {{id, min_x, min_y}}")
        ij = np.empty((len(tiles), 2), dtype=np.int64)
        mins = np.empty((len(tiles), 2), dtype=np.float64)
        for n, t in enumerate(tiles):
            if not isinstance(t, dict) or not {"id", "min_x", "min_y"} <= set(t):
                raise BadMapError(f"{yml}: tiles[{n}] must have id, min_x, min_y; got {t!r}")
            tid = str(t["id"])
            ij[n] = parse_tile_id(tid)
            if tile_id(*ij[n]) != tid:
                raise BadMapError(f"{yml}: tile id '{tid}' is not written as x<i>_y<j> (tile files are named "
                                  f"{tile_id(*ij[n])}): corrupt tile list")
            try:
                mins[n] = (float(t["min_x"]), float(t["min_y"]))
            except (TypeError, ValueError) as exc:
                raise BadMapError(f"{yml}: tiles[{n}] min_x, min_y must be numbers, got {t!r}") from exc
    del meta["tiles"]
    return meta, hashlib.sha256(raw).hexdigest()[:16], ij, mins
