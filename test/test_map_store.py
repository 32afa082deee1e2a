"""MapStore (contract 5): validation, lazy LRU tiles, window() convention and speed, grids, bad tiles."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from radar_lidar_loc.errors import BadMapError
from radar_lidar_loc.mapping import MapStore
from radar_lidar_loc.mapping.metadata import map_metadata, write_map_yaml
from radar_lidar_loc.mapping.tiles import TileGrid, tile_id, write_png

RES, TILE_M = 0.25, 10.0  # small tiles, so a test map has many of them


def field_value(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A smooth map-frame pattern in [0, 1] (not symmetric in x, y or under rotation)."""
    return 0.5 + 0.3 * np.sin(x / 7.0 + 0.3) * np.cos(y / 5.0) + 0.15 * np.sin((x + 2 * y) / 11.0)


def write_field_map(path: Path, ni: int = 12, nj: int = 10, i0: int = -5, j0: int = -4) -> Path:
    """A map store of ni x nj tiles holding `field_value` (pixel centres, north-up tiles)."""
    grid = TileGrid(RES, TILE_M)
    s = grid.tile_px
    (path / "tiles").mkdir(parents=True)
    (path / "keyframes").mkdir()
    tiles = []
    for i in range(i0, i0 + ni):
        for j in range(j0, j0 + nj):
            c = np.arange(s)
            r = np.arange(s)
            x = i * TILE_M + (c + 0.5) * RES
            y = j * TILE_M + (s - r - 0.5) * RES
            img = np.rint(field_value(x[None, :], y[:, None]) * 255).astype(np.uint8)
            write_png(path / "tiles" / f"{tile_id(i, j)}.png", img)
            tiles.append((i, j))
    meta = map_metadata(grid, tiles, 4, {"z_min_m": -1.0, "z_max_m": 1.5}, {"test": True}, {"spacing_m": 2.0})
    write_map_yaml(path, meta)
    return path


@pytest.fixture(scope="module")
def field_map(tmp_path_factory) -> Path:
    return write_field_map(tmp_path_factory.mktemp("store") / "map")


def expected_window(x, y, yaw, w, res):
    c0 = (w - 1) / 2.0
    r, c = np.mgrid[0:w, 0:w]
    xb, yb = (c0 - r) * res, (c0 - c) * res
    mx = x + math.cos(yaw) * xb - math.sin(yaw) * yb
    my = y + math.sin(yaw) * xb + math.cos(yaw) * yb
    return field_value(mx, my), mx, my


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.4, math.pi / 2])
def test_window_follows_bev_convention(field_map, yaw):
    store = MapStore(field_map, cache_tiles=16)
    x, y, w, res = 3.3, -1.7, 64, 0.25
    got, known = store.window_with_mask(x, y, yaw, w, res)
    want, _, _ = expected_window(x, y, yaw, w, res)
    assert got.dtype == np.float32 and got.shape == (w, w) and known.all()
    assert np.abs(got - want).max() < 0.02  # bilinear on 8-bit values of a smooth field
    # At a coarser resolution (pyramid level 1) the area-averaged field is still close.
    got2 = store.window(x, y, yaw, 48, 0.5)
    want2, _, _ = expected_window(x, y, yaw, 48, 0.5)
    assert np.abs(got2 - want2).max() < 0.03


def test_single_occupied_pixel_lands_where_the_convention_says(tmp_path):
    """A point 6 m ahead and 3 m left of the pose appears at row c0 - 6/res, column c0 - 3/res."""
    grid = TileGrid(RES, TILE_M)
    (tmp_path / "m" / "tiles").mkdir(parents=True)
    tiles = [(i, j) for i in range(-2, 2) for j in range(-2, 2)]
    pose = (1.0, 2.0, math.radians(30))
    bx, by = 6.0, 3.0
    px = pose[0] + math.cos(pose[2]) * bx - math.sin(pose[2]) * by
    py = pose[1] + math.sin(pose[2]) * bx + math.cos(pose[2]) * by
    for i, j in tiles:
        img = np.zeros((grid.tile_px, grid.tile_px), np.uint8)
        if (i, j) == grid.tile_of(px, py):
            col = int((px - i * TILE_M) / RES)
            row = grid.tile_px - 1 - int((py - j * TILE_M) / RES)
            img[row, col] = 255
        write_png(tmp_path / "m" / "tiles" / f"{tile_id(i, j)}.png", img)
    write_map_yaml(tmp_path / "m", map_metadata(grid, tiles, 4, {}, {}, {}))
    w = 101
    win = MapStore(tmp_path / "m").window(*pose, w, RES)
    r, c = np.unravel_index(np.argmax(win), win.shape)
    c0 = (w - 1) / 2
    assert abs(r - (c0 - bx / RES)) <= 1 and abs(c - (c0 - by / RES)) <= 1


def test_outside_the_map_is_zero_and_unknown(field_map):
    store = MapStore(field_map, cache_tiles=4)
    min_x, min_y, max_x, max_y = store.bounds()
    img, known = store.window_with_mask(max_x + 500.0, 0.0, 0.0, 32, 0.5)
    assert not known.any() and not img.any()
    img, known = store.window_with_mask(max_x, (min_y + max_y) / 2, 0.0, 40, 0.25)
    assert 0 < known.mean() < 1
    assert not img[~known].any()  # outside: 0
    # Left half of the image is +y side... the edge runs across rows: forward (+x) rows are outside.
    assert not known[:10].any() and known[-10:].all()


def test_lru_cache_never_exceeds_cap_while_moving(field_map):
    store = MapStore(field_map, cache_tiles=6)
    assert len(store.tile_ids) == 120 and store.resident_tiles == 0  # lazy: nothing loaded at open
    seen = set()
    for k in range(60):
        x = -45.0 + k * 1.5
        store.window(x, 0.5 * k - 10, 0.1 * k, 32, 0.25)
        assert store.resident_tiles <= 6
        seen.update(store.resident_tile_ids)
    assert store.stats.evictions > 0 and store.stats.misses >= len(seen) > 6
    hits = store.stats.hits
    store.window(x, 0.5 * 59 - 10, 0.1 * 59, 32, 0.25)  # same place again: all cache hits
    assert store.stats.hits > hits


def test_occupancy_grid_window_convention(field_map):
    store = MapStore(field_map, cache_tiles=16)
    g = store.occupancy_grid_window(5.0, -3.0, 20.0, 0.5)
    assert g.data.dtype == np.int8 and g.data.shape == (40, 40)
    assert g.origin_x == pytest.approx(-5.0) and g.origin_y == pytest.approx(-13.0)
    i, j = np.mgrid[0:40, 0:40]
    want = field_value(g.origin_x + (j + 0.5) * 0.5, g.origin_y + (i + 0.5) * 0.5) * 100
    assert np.abs(g.data - want).max() <= 3  # row i along +y, column j along +x
    outside = store.occupancy_grid_window(1000.0, 0.0, 10.0, 0.5)
    assert (outside.data == -1).all()
    full = store.full_map(1.0)
    assert full.data.shape == (100, 120) and (full.data >= 0).all()
    assert full.origin_x == -50.0 and full.origin_y == -40.0


def test_validation_names_the_problem(tmp_path, field_map):
    with pytest.raises(BadMapError, match="does not exist"):
        MapStore(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BadMapError, match="map.yaml is missing"):
        MapStore(tmp_path / "empty")
    import shutil

    m = tmp_path / "m"
    shutil.copytree(field_map, m)
    meta = yaml.safe_load((m / "map.yaml").read_text())
    for change, match in [({"format_version": 99}, "format_version 99"), ({"resolution_m": -1}, "resolution_m"),
                          ({"frame": "odom"}, "frame")]:
        (m / "map.yaml").write_text(yaml.safe_dump({**meta, **change}))
        with pytest.raises(BadMapError, match=match):
            MapStore(m)
    (m / "map.yaml").write_text(yaml.safe_dump({k: v for k, v in meta.items() if k != "tiles"}))
    with pytest.raises(BadMapError, match="tiles"):
        MapStore(m)
    (m / "map.yaml").write_text(yaml.safe_dump(meta))
    (m / "tiles" / "x0_y0.png").unlink()
    with pytest.raises(BadMapError, match="x0_y0"):
        MapStore(m)


def test_corrupt_tile_raises_naming_it_or_reads_as_unknown(tmp_path, field_map):
    import shutil

    m = tmp_path / "m"
    shutil.copytree(field_map, m)
    p = m / "tiles" / "x0_y0.png"
    p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2])  # truncated
    store = MapStore(m, cache_tiles=8)
    with pytest.raises(BadMapError, match="x0_y0"):
        store.window(5.0, 5.0, 0.0, 32, 0.25)
    img, known = store.window_with_mask(5.0, 5.0, 0.0, 32, 0.25, on_bad_tile="unknown")
    assert not known.any() and "x0_y0" in store.bad_tiles
    g = store.occupancy_grid_window(10.0, 5.0, 20.0, 0.25, on_bad_tile="unknown")
    assert g.bad_tiles == ["x0_y0"]
    # Origin (0, -5): the bad tile (x 0..10, y 0..10) is columns 0..40, rows 20..60; the rest is known.
    bad = np.zeros(g.data.shape, bool)
    bad[20:60, :40] = True
    assert (g.data[bad] == -1).all() and (g.data[~bad] >= 0).all()
    lenient = MapStore(m, bad_tiles="unknown")
    assert lenient.full_map(1.0).bad_tiles == ["x0_y0"]


def test_window_latency_256_at_half_metre(field_map, record_property):
    """Median window() latency, 256 x 256 at 0.5 m, warm cache (target < 3 ms)."""
    store = MapStore(field_map, cache_tiles=200)
    rng = np.random.default_rng(0)
    poses = np.c_[rng.uniform(-30, 50, 300), rng.uniform(-30, 50, 300), rng.uniform(-3, 3, 300)]
    for p in poses[:20]:
        store.window(*p, 256, 0.5)
    times = []
    for p in poses:
        t0 = time.perf_counter()
        store.window(*p, 256, 0.5)
        times.append(time.perf_counter() - t0)
    median_ms = float(np.median(times) * 1e3)
    record_property("window_median_ms", median_ms)
    print(f"window() 256x256 @ 0.5 m median {median_ms:.2f} ms")
    assert median_ms < 10.0  # generous for a loaded shared machine; measured ~1 ms


def _tile_max_pool(store: MapStore, block_m: float) -> tuple[np.ndarray, float, float]:
    """The whole map max-pooled over `block_m` squares from its min corner, in percent (rows along
    +y from min_y), -1 where no tile is: what a bounded `full_map` must give, made the slow way."""
    min_x, min_y, max_x, max_y = store.bounds()
    h, w = math.ceil((max_y - min_y) / block_m - 1e-9), math.ceil((max_x - min_x) / block_m - 1e-9)
    out = np.full((h, w), -1, np.int16)
    s = store.grid.tile_px
    for tid in store.tile_ids:
        i, j = (int(v) for v in tid[1:].split("_y"))
        img = store.tile(tid)[::-1]  # rows along +y
        for r in range(s):
            y = j * TILE_M + (r + 0.5) * RES
            row = int((y - min_y) // block_m)
            xs = i * TILE_M + (np.arange(s) + 0.5) * RES
            cols = ((xs - min_x) // block_m).astype(int)
            np.maximum.at(out[row], cols, np.rint(img[r].astype(np.float32) * 100 / 255).astype(np.int16))
    return out, min_x, min_y


@pytest.mark.parametrize("max_cells, cell_m, shape", [(40, 5.0, (20, 24)), (5, 30.0, (4, 4))])
def test_full_map_stays_within_max_cells_and_max_pools(field_map, max_cells, cell_m, shape):
    """A map wider than max_cells at the asked resolution gets coarser cells: ones that divide the
    tile's pixels (12 tiles a side, 40 cells: 2 cells of 5 m per 10 m tile), or whole tiles per
    cell (5 cells: 3 x 3 tiles each); each the max over its area, as the finer /map is."""
    store = MapStore(field_map)
    assert store.full_map(1.0).data.shape == (100, 120)  # within the default bound: unchanged
    full = store.full_map(1.0, max_cells=max_cells)
    assert max(full.data.shape) <= max_cells and full.data.shape == shape
    assert full.resolution_m == cell_m and (full.origin_x, full.origin_y) == (-50.0, -40.0)
    want, _, _ = _tile_max_pool(store, cell_m)
    assert np.array_equal(full.data, want[:shape[0], :shape[1]].astype(np.int8))


def test_full_map_in_steps_and_from_its_cache(tmp_path, field_map):
    import shutil

    from radar_lidar_loc.mapping.store import FullMapJob

    m = tmp_path / "m"
    shutil.copytree(field_map, m)
    store = MapStore(m)
    whole = store.full_map(1.0, 64)
    job = FullMapJob(store, 1.0, 64)
    steps = 0
    while not job.step(0.0):  # one tile a step
        steps += 1
    assert steps == len(store) - 1 and np.array_equal(job.result().data, whole.data)
    assert not list(m.glob("full_map_*"))  # no cache unless asked for
    built = store.full_map(1.0, 64, cache=True)
    path = store.full_map_cache_path(1.0, 64)
    assert path.name == "full_map_1m_64.npz" and path.is_file()
    again = MapStore(m).load_full_map_cache(1.0, 64)
    assert again is not None and np.array_equal(again.data, built.data)
    assert (again.origin_x, again.origin_y, again.resolution_m) == (built.origin_x, built.origin_y, built.resolution_m)
    assert MapStore(m).load_full_map_cache(1.0, 2048) is None  # another size: not this cache
    # A changed map.yaml (here a tile dropped from the list) invalidates it.
    meta = yaml.safe_load((m / "map.yaml").read_text())
    meta["tiles"] = meta["tiles"][1:]
    (m / "map.yaml").write_text(yaml.safe_dump(meta))
    changed = MapStore(m)
    assert changed.load_full_map_cache(1.0, 64) is None
    assert (changed.full_map(1.0, 64, cache=True).data == -1).sum() > (built.data == -1).sum()


def test_tile_index_lookup_and_listing(field_map):
    """The packed, sorted tile index finds every listed tile (negative indices too) and nothing else;
    `meta["tiles"]` still reads as map.yaml's list."""
    store = MapStore(field_map)
    listed = yaml.safe_load((field_map / "map.yaml").read_text())["tiles"]
    assert len(store) == len(listed) == 120
    assert sorted(store.tile_ids) == sorted(t["id"] for t in listed)
    assert sorted(store.meta["tiles"], key=lambda t: t["id"]) == sorted(listed, key=lambda t: t["id"])
    for i in range(-7, 9):
        for j in range(-6, 8):
            inside = -5 <= i < 7 and -4 <= j < 6
            assert store.has_tile(tile_id(i, j)) == inside
    assert not store.has_tile("not_a_tile")
    assert store.bounds() == (-50.0, -40.0, 70.0, 60.0)


def test_tile_list_read_fast_or_as_yaml_alike(tmp_path, field_map):
    """map.yaml as the builder writes it (tile list last, read without YAML nodes) and the same
    content in any other YAML layout open to the same store; a malformed list is refused either way."""
    import shutil

    other = tmp_path / "other"
    shutil.copytree(field_map, other)
    meta = yaml.safe_load((field_map / "map.yaml").read_text())
    (other / "map.yaml").write_text(yaml.safe_dump(meta, sort_keys=True, default_flow_style=True))
    fast, slow = MapStore(field_map), MapStore(other)
    assert fast.tile_ids == slow.tile_ids and fast.bounds() == slow.bounds()
    assert {k: v for k, v in fast.meta.items() if k != "tiles"} == {k: v for k, v in slow.meta.items() if k != "tiles"}
    assert list(fast.meta["tiles"]) == list(slow.meta["tiles"])
    text = (field_map / "map.yaml").read_text()
    from radar_lidar_loc.mapping.store import _read_tile_rows

    assert _read_tile_rows(text.encode()) is not None  # the writer's layout: read without YAML nodes
    assert _read_tile_rows((other / "map.yaml").read_bytes()) is None
    bad = tmp_path / "bad"
    shutil.copytree(field_map, bad)
    for broken, match in [(text.replace("- id: x0_y0\n  min_x: 0.0", "- id: x0_y0\n  min_x: 10.0"), "x0_y0"),
                          (text.replace("- id: x1_y2\n", "- id: x01_y2\n"), "x01_y2"),
                          (text + "- id: x0_y0\n  min_x: 0.0\n  min_y: 0.0\n", "listed twice")]:
        (bad / "map.yaml").write_text(broken)
        with pytest.raises(BadMapError, match=match):
            MapStore(bad)
