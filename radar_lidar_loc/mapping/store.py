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
import math
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml

from radar_lidar_loc.errors import BadInputError, BadMapError
from radar_lidar_loc.mapping.tiles import ENCODING_NAME, TileGrid, parse_tile_id, read_tile_png

FORMAT_VERSION = 1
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
        self.meta = _load_metadata(self.path)
        self.grid = TileGrid(float(self.meta["resolution_m"]), float(self.meta["tile_size_m"]))
        self._index: dict[tuple[int, int], str] = {}
        for entry in self.meta["tiles"]:
            tid = str(entry["id"])
            ij = parse_tile_id(tid)
            exp = (ij[0] * self.grid.tile_size_m, ij[1] * self.grid.tile_size_m)
            got = (float(entry["min_x"]), float(entry["min_y"]))
            if abs(got[0] - exp[0]) > 1e-6 or abs(got[1] - exp[1]) > 1e-6:
                raise BadMapError(f"{self.path / 'map.yaml'}: tile '{tid}' has min_x, min_y {got}, but its id "
                                  f"puts it at {exp} on the {self.grid.tile_size_m} m grid: corrupt tile list")
            if ij in self._index:
                raise BadMapError(f"{self.path / 'map.yaml'}: tile '{tid}' is listed twice")
            self._index[ij] = tid
        present = {p.name for p in (self.path / "tiles").glob("*.png")} if (self.path / "tiles").is_dir() else set()
        missing = [tid for tid in self._index.values() if f"{tid}.png" not in present]
        if missing:
            more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
            raise BadMapError(f"map {self.path}: tile file(s) missing from tiles/: {', '.join(missing[:3])}{more}; "
                              "the map is incomplete, rebuild it with rll build-map")
        self._ids = set(self._index.values())
        self._cache: OrderedDict[str, list[np.ndarray]] = OrderedDict()
        self._lock = threading.Lock()
        self.stats = CacheStats()
        self.bad_tiles: dict[str, str] = {}
        self.saturation = int(self.meta["occupancy_encoding"].get("saturation_hits", 1))

    # ------------------------------------------------------------------ metadata
    @property
    def tile_ids(self) -> list[str]:
        return list(self._index.values())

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
        if not self._index:
            return (0.0, 0.0, 0.0, 0.0)
        ii = [ij[0] for ij in self._index]
        jj = [ij[1] for ij in self._index]
        t = self.grid.tile_size_m
        return (min(ii) * t, min(jj) * t, (max(ii) + 1) * t, (max(jj) + 1) * t)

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
        if tid not in self._ids:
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
                tid = self._index.get((i, -b - 1))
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

    def full_map(self, resolution_m: float = 1.0) -> GridWindow:
        """The whole map, max-pooled to ~`resolution_m`, as an OccupancyGrid-ready `GridWindow`.

        The resolution is rounded so that a whole number of cells fits a tile. Tiles are read one
        at a time without entering the cache (so a window's working set is not evicted);
        unreadable tiles are -1 and listed in `bad_tiles` (and `self.bad_tiles`).
        """
        if not resolution_m > 0:
            raise BadInputError(f"full map resolution must be positive, got {resolution_m}")
        per_tile = max(1, int(round(self.grid.tile_size_m / resolution_m)))
        per_tile = min(per_tile, self.grid.tile_px)
        res = self.grid.tile_size_m / per_tile
        min_x, min_y, max_x, max_y = self.bounds()
        ni = int(round((max_x - min_x) / self.grid.tile_size_m))
        nj = int(round((max_y - min_y) / self.grid.tile_size_m))
        i0 = int(round(min_x / self.grid.tile_size_m))
        j0 = int(round(min_y / self.grid.tile_size_m))
        out = np.full((nj * per_tile, ni * per_tile), -1, dtype=np.int8)
        bad: list[str] = []
        for (i, j), tid in self._index.items():
            with self._lock:
                cached = self._cache.get(tid)
            try:
                img = cached[0] if cached is not None else read_tile_png(self.tile_path(tid), tid, self.grid.tile_px)
            except BadMapError as exc:
                with self._lock:
                    self.bad_tiles[tid] = str(exc)
                bad.append(tid)
                continue
            f = self.grid.tile_px // per_tile
            small = (_max_pool(img, f) if f * per_tile == self.grid.tile_px
                     else cv2.resize(img, (per_tile, per_tile), interpolation=cv2.INTER_AREA))
            occ = np.rint(small.astype(np.float32) * (100.0 / 255.0)).astype(np.int8)
            r0, c0 = (j - j0) * per_tile, (i - i0) * per_tile
            out[r0:r0 + per_tile, c0:c0 + per_tile] = occ[::-1]  # north-up tile -> rows from min_y
        return GridWindow(out, min_x, min_y, res, bad)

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


def _load_metadata(path: Path) -> dict:
    """Read and validate `map.yaml`; `BadMapError` naming what is wrong."""
    if not path.is_dir():
        raise BadMapError(f"map directory {path} does not exist; build one with rll build-map SESSION --out {path}")
    yml = path / "map.yaml"
    if not yml.is_file():
        raise BadMapError(f"{yml} is missing: {path} is not a map store (or its build did not finish)")
    try:
        meta = yaml.safe_load(yml.read_text())
    except yaml.YAMLError as exc:
        raise BadMapError(f"{yml} is not valid YAML: {exc}") from exc
    if not isinstance(meta, dict):
        raise BadMapError(f"{yml} must hold a mapping")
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
    tiles = meta["tiles"]
    if not isinstance(tiles, list):
        raise BadMapError(f"{yml}: tiles must be a list of {{id, min_x, min_y}}")
    for n, t in enumerate(tiles):
        if not isinstance(t, dict) or not {"id", "min_x", "min_y"} <= set(t):
            raise BadMapError(f"{yml}: tiles[{n}] must have id, min_x, min_y; got {t!r}")
    return meta
