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
                 source: dict, keyframes: dict, sessions: list[dict] | None = None) -> dict:
    """The `map.yaml` mapping for tiles at grid indices `tiles` (sorted in the output).

    `sessions`: the drives the map holds (`session_entry`, in the order they were added); left
    out of the file when None (a synthetic store that no drive made).
    """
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
        **({"sessions": sessions} if sessions is not None else {}),
        "bounds": bounds,
        "tiles": [{"id": tile_id(i, j), "min_x": float(i * size), "min_y": float(j * size)} for i, j in tiles],
    }


def session_entry(source: dict, fingerprint: str | None, first_keyframe_id: int, keyframes: int, frames: int,
                  distance_m: float, radar_keyframes: bool, lidar_height_m: float, radar_height_m: float) -> dict:
    """One drive of `map.yaml`'s `sessions` list (docs/contracts.md §2)."""
    return {
        "fingerprint": fingerprint,
        "path": source.get("path"),
        "provenance": source.get("provenance"),
        "keyframes": {"first_id": int(first_keyframe_id), "count": int(keyframes)},
        "frames": int(frames),
        "distance_m": round(float(distance_m), 3),
        "radar_keyframes": bool(radar_keyframes),
        "lidar_height_m": float(lidar_height_m),
        "radar_height_m": float(radar_height_m),
    }


def trajectory_fingerprint(stamps_ns, poses) -> str:
    """A drive's identity in a map store: the first 16 hex digits of the SHA-256 of its ground
    truth (stamps int64 ns, then poses (N, 3) float64, little-endian). The same drive gives the
    same fingerprint wherever its bag lies and whatever its storage (mcap, sqlite3)."""
    import hashlib

    import numpy as np

    h = hashlib.sha256(np.ascontiguousarray(stamps_ns, dtype="<i8").tobytes())
    h.update(np.ascontiguousarray(poses, dtype="<f8").tobytes())
    return h.hexdigest()[:16]


class _Dumper(getattr(yaml, "CSafeDumper", yaml.SafeDumper)):  # type: ignore[misc]
    """libyaml's safe dumper where PyYAML has it (a 1000 km map lists tens of thousands of tiles),
    writing a value met twice (a session's provenance) in full rather than as a YAML alias."""

    def ignore_aliases(self, data) -> bool:
        return True


def write_map_yaml(out_dir: Path, meta: dict) -> None:
    (Path(out_dir) / "map.yaml").write_text(yaml.dump(meta, Dumper=_Dumper, sort_keys=False))
