"""`map.yaml` content (docs/contracts.md §2): one function that writes it for every producer."""

from __future__ import annotations

from pathlib import Path

import yaml

from radar_lidar_loc.mapping.store import FORMAT_VERSION
from radar_lidar_loc.mapping.tiles import ENCODING_NAME, TileGrid, tile_id

PIXEL_CONVENTION = (
    "tile (i, j) has min_x = i * tile_size_m, min_y = j * tile_size_m, id x<i>_y<j>; its PNG is S x S, "
    "S = tile_size_m / resolution_m, north-up: pixel (row r, col c) covers map-frame x in "
    "[min_x + c*res, min_x + (c+1)*res) and y in [min_y + (S-1-r)*res, min_y + (S-r)*res) "
    "(column along +x, row 0 at the tile's max y)"
)


def map_metadata(grid: TileGrid, tiles: list[tuple[int, int]], saturation_hits: int, height_band: dict,
                 source: dict, keyframes: dict) -> dict:
    """The `map.yaml` mapping for tiles at grid indices `tiles` (sorted in the output)."""
    tiles = sorted(tiles)
    size = grid.tile_size_m
    if tiles:
        ii = [ij[0] for ij in tiles]
        jj = [ij[1] for ij in tiles]
        bounds = {"min_x": float(min(ii) * size), "min_y": float(min(jj) * size),
                  "max_x": float((max(ii) + 1) * size), "max_y": float((max(jj) + 1) * size)}
    else:
        bounds = {"min_x": 0.0, "min_y": 0.0, "max_x": 0.0, "max_y": 0.0}
    return {
        "format_version": FORMAT_VERSION,
        "frame": "map",
        "resolution_m": float(grid.resolution_m),
        "tile_size_m": float(size),
        "tile_px": grid.tile_px,
        "pixel_convention": PIXEL_CONVENTION,
        "occupancy_encoding": {
            "name": ENCODING_NAME, "saturation_hits": int(saturation_hits),
            "value": "round(255 * min(hits, saturation_hits) / saturation_hits); hits = lidar scans with an "
                     "in-band point in the pixel; occupancy = value / 255; 0 = no return seen",
        },
        "height_band": height_band,
        "source_session": source,
        "keyframes": keyframes,
        "bounds": bounds,
        "tiles": [{"id": tile_id(i, j), "min_x": float(i * size), "min_y": float(j * size)} for i, j in tiles],
    }


def write_map_yaml(out_dir: Path, meta: dict) -> None:
    (Path(out_dir) / "map.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
