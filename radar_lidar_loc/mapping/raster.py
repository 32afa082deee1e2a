"""Accumulating lidar scans into the map store's occupancy tiles with bounded memory.

Only tiles that a scan touches exist; a tile no scan has touched for `flush_after_scans` scans is
encoded, written to the output's `tiles/` and dropped from memory. If the drive comes back, the
tile is read back (the 8-bit encoding is exact below saturation, `tiles.py`) and accumulation goes
on, so memory is bounded by the tiles around the recent part of the drive, however long it is.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from radar_lidar_loc.mapping.tiles import TileGrid, decode_hits, encode_hits, read_tile_png, tile_id, write_png


class TileAccumulator:
    """Per-pixel scan-hit counts (uint8, saturating) over the tile grid, map frame.

    Args:
        grid: tile geometry; saturation: hits at which a pixel is fully occupied;
        tiles_dir: where finished tiles are written (`<id>.png`);
        flush_after_scans: scans without a hit after which a tile leaves memory.
    """

    def __init__(self, grid: TileGrid, saturation: int, tiles_dir: Path, flush_after_scans: int = 200) -> None:
        self.grid = grid
        self.saturation = int(saturation)
        self.tiles_dir = Path(tiles_dir)
        self.tiles_dir.mkdir(parents=True, exist_ok=True)
        self.flush_after_scans = int(flush_after_scans)
        self._tiles: dict[tuple[int, int], np.ndarray] = {}
        self._last_hit: dict[tuple[int, int], int] = {}
        self._written: set[tuple[int, int]] = set()
        self._scan = 0
        self.peak_resident = 0
        self.reloads = 0

    @property
    def resident(self) -> int:
        return len(self._tiles)

    def add_scan(self, xy_map: np.ndarray) -> None:
        """Count one scan: every pixel holding >= 1 of its points (N, >=2 map-frame metres) gets +1."""
        self._scan += 1
        if len(xy_map):
            gx, gy = self.grid.global_pixels(xy_map)
            # One hit per pixel per scan: unique over packed (gx, gy).
            key = np.unique((gx << 32) + (gy & 0xFFFFFFFF))
            gx = key >> 32
            gy = (key & 0xFFFFFFFF).astype(np.int64)
            gy = np.where(gy >= 1 << 31, gy - (1 << 32), gy)
            ti, tj, row, col = self.grid.split_global(gx, gy)
            tkey = (ti << 32) + (tj & 0xFFFFFFFF)
            order = np.argsort(tkey, kind="stable")
            tkey, row, col, ti, tj = tkey[order], row[order], col[order], ti[order], tj[order]
            starts = np.flatnonzero(np.r_[True, tkey[1:] != tkey[:-1]])
            ends = np.r_[starts[1:], len(tkey)]
            for a, b in zip(starts, ends, strict=True):
                ij = (int(ti[a]), int(tj[a]))
                tile = self._tiles.get(ij)
                if tile is None:
                    tile = self._open(ij)
                r, c = row[a:b], col[a:b]
                tile[r, c] = np.minimum(tile[r, c] + 1, self.saturation)
                self._last_hit[ij] = self._scan
            self.peak_resident = max(self.peak_resident, len(self._tiles))
        if self._scan % 25 == 0:
            stale = [ij for ij, s in self._last_hit.items() if self._scan - s > self.flush_after_scans]
            for ij in stale:
                self._flush(ij)

    def _open(self, ij: tuple[int, int]) -> np.ndarray:
        s = self.grid.tile_px
        if ij in self._written:
            # The tile this builder wrote and flushed; a missing or unreadable one raises BadMapError.
            img = read_tile_png(self.tiles_dir / f"{tile_id(*ij)}.png", tile_id(*ij), s)
            tile = decode_hits(img, self.saturation)
            self.reloads += 1
        else:
            tile = np.zeros((s, s), dtype=np.uint8)
        self._tiles[ij] = tile
        return tile

    def _flush(self, ij: tuple[int, int]) -> None:
        tile = self._tiles.pop(ij)
        self._last_hit.pop(ij, None)
        write_png(self.tiles_dir / f"{tile_id(*ij)}.png", encode_hits(tile, self.saturation))
        self._written.add(ij)

    def finish(self) -> list[tuple[int, int]]:
        """Write every resident tile; returns the grid indices of all tiles written, sorted."""
        for ij in list(self._tiles):
            self._flush(ij)
        return sorted(self._written)
