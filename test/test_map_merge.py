"""Maps from many drives (`rll build-map S1 S2 --out MAP`, `rll build-map --add S3 MAP`): two short
simulated drives of one town merged into one store, against each built on its own."""

from __future__ import annotations

import argparse
import csv
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import run_rll

from radar_lidar_loc.commands import build_map as build_map_cmd
from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.mapping import MapStore
from radar_lidar_loc.mapping.tiles import decode_hits


def _cli(*args: str) -> int:
    p = argparse.ArgumentParser()
    build_map_cmd.add_arguments(p)
    return build_map_cmd.run(p.parse_args([*args, "--no-progress"]))


@pytest.fixture(scope="module")
def drives(tmp_path_factory) -> dict[str, Path]:
    """Two drives of urban (seed 5, 25 m), each built alone, both merged at once (two worker
    processes), and the first's store extended with the second."""
    root = tmp_path_factory.mktemp("merge")
    done = run_rll("simulate", "--world", "urban", "--seed", "5", "--length-m", "25", "--out", str(root / "D"))
    assert done.returncode == 0, done.stderr
    s1, s2 = root / "D" / "map_session", root / "D" / "query_session"
    assert _cli(str(s1), "--out", str(root / "A")) == 0
    assert _cli(str(s2), "--out", str(root / "B")) == 0
    assert _cli(str(s1), str(s2), "--out", str(root / "AB"), "--jobs", "2") == 0
    shutil.copytree(root / "A", root / "A_plus_B")
    assert _cli("--add", str(s2), str(root / "A_plus_B")) == 0
    return {"s1": s1, "s2": s2, **{k: root / k for k in ("A", "B", "AB", "A_plus_B")}, "root": root}


def _hits(store: MapStore, tid: str) -> np.ndarray:
    return decode_hits(store.tile(tid), store.saturation).astype(np.int32)


def _keyframe_rows(path: Path) -> list[list[str]]:
    with (path / "keyframes" / "poses.csv").open(newline="") as fh:
        return list(csv.reader(fh))[1:]


def test_merged_store_covers_both_drives_and_accumulates_evidence(drives):
    a, b, ab = MapStore(drives["A"]), MapStore(drives["B"]), MapStore(drives["AB"])
    assert set(ab.tile_ids) == set(a.tile_ids) | set(b.tile_ids)
    ba, bb, bab = a.bounds(), b.bounds(), ab.bounds()
    assert bab == (min(ba[0], bb[0]), min(ba[1], bb[1]), max(ba[2], bb[2]), max(ba[3], bb[3]))
    both_seen = more_confident = 0
    for tid in ab.tile_ids:
        ha = _hits(a, tid) if tid in a.tile_ids else 0
        hb = _hits(b, tid) if tid in b.tile_ids else 0
        hab = _hits(ab, tid)
        # The scan-hit counts add up, saturating: what one build over both drives' sweeps counts.
        assert np.array_equal(hab, np.minimum(ha + hb, ab.saturation)), tid
        occ_a = a.tile(tid) if tid in a.tile_ids else np.zeros_like(ab.tile(tid))
        occ_b = b.tile(tid) if tid in b.tile_ids else np.zeros_like(ab.tile(tid))
        both = (occ_a > 0) & (occ_b > 0)
        best = np.maximum(occ_a, occ_b)
        assert (ab.tile(tid)[both] >= best[both]).all()
        # Where neither drive alone saturated the cell, the merged one is strictly more confident.
        unsaturated = both & (best < 255)
        assert (ab.tile(tid)[unsaturated] > best[unsaturated]).all()
        both_seen += int(both.sum())
        more_confident += int(unsaturated.sum())
    # The drives share streets: many cells seen by both.
    assert both_seen > 500 and more_confident > 100


def test_merged_keyframes_are_both_sets_and_sessions_are_recorded(drives):
    a, b, ab = MapStore(drives["A"]), MapStore(drives["B"]), MapStore(drives["AB"])
    ka, kb, kab = a.keyframe_data(), b.keyframe_data(), ab.keyframe_data()
    assert np.array_equal(kab.ids, np.arange(len(ka.ids) + len(kb.ids)))
    assert np.array_equal(kab.poses, np.concatenate([ka.poses, kb.poses]))
    for name in ("occupancy", "max_height", "radar"):
        assert np.array_equal(getattr(kab, name), np.concatenate([getattr(ka, name), getattr(kb, name)])), name
    assert _keyframe_rows(drives["AB"])[len(ka.ids)][1:] == _keyframe_rows(drives["B"])[0][1:]  # text as written
    meta = ab.meta
    assert meta["keyframes"]["count"] == len(kab.ids)
    sessions = meta["sessions"]
    assert [s["path"] for s in sessions] == [str(drives["s1"].resolve()), str(drives["s2"].resolve())]
    assert sessions[0]["fingerprint"] == a.meta["sessions"][0]["fingerprint"] != sessions[1]["fingerprint"]
    assert sessions[1]["fingerprint"] == b.meta["sessions"][0]["fingerprint"]
    assert [s["keyframes"] for s in sessions] == [{"first_id": 0, "count": len(ka.ids)},
                                                  {"first_id": len(ka.ids), "count": len(kb.ids)}]
    assert sessions[1]["provenance"]["role"] == "query" and meta["source_session"] == a.meta["source_session"]
    report = yaml.safe_load((drives["AB"] / "build_report.yaml").read_text())
    assert report["jobs"] == 2 and len(report["parts"]) == 2
    assert report["frames"] == sum(p["frames"] for p in report["parts"])


def test_add_gives_the_same_store_as_building_both_at_once(drives):
    ab, added = drives["AB"], drives["A_plus_B"]
    assert yaml.safe_load((ab / "map.yaml").read_text()) == yaml.safe_load((added / "map.yaml").read_text())
    tiles = sorted(p.name for p in (ab / "tiles").iterdir())
    assert tiles == sorted(p.name for p in (added / "tiles").iterdir())
    for name in tiles:
        assert (ab / "tiles" / name).read_bytes() == (added / "tiles" / name).read_bytes(), name
    assert (ab / "keyframes" / "poses.csv").read_bytes() == (added / "keyframes" / "poses.csv").read_bytes()
    with np.load(ab / "keyframes" / "ring_sector.npz") as x, np.load(added / "keyframes" / "ring_sector.npz") as y:
        assert sorted(x.files) == sorted(y.files)
        for name in x.files:
            assert np.array_equal(x[name], y[name]), name
    assert not list(added.parent.glob(".A_plus_B*"))  # nothing left beside the store


def test_a_session_twice_is_refused_and_the_store_is_left_as_it_was(drives, tmp_path):
    store = drives["A_plus_B"]
    before = (store / "map.yaml").read_bytes()
    with pytest.raises(BadInputError, match="already in map"):
        _cli("--add", str(drives["s2"]), str(store))
    # A copy of the drive elsewhere is the same ground truth: refused by its fingerprint.
    copy = tmp_path / "copy_of_query"
    shutil.copytree(drives["s2"], copy)
    with pytest.raises(BadInputError, match="same drive"):
        _cli("--add", str(copy), str(store))
    assert (store / "map.yaml").read_bytes() == before
    assert not list(store.parent.glob(".A_plus_B.merging-*"))
    with pytest.raises(BadInputError, match="given twice"):
        _cli(str(drives["s1"]), str(drives["s1"]), "--out", str(tmp_path / "twice"))
    with pytest.raises(BadInputError, match="not a map store"):
        _cli("--add", str(drives["s2"]), str(tmp_path / "nothing_here"))


def test_add_builds_with_the_stores_parameters_and_refuses_others(drives, tmp_path):
    coarse = tmp_path / "coarse"
    cfg = tmp_path / "coarse.yaml"
    cfg.write_text("resolution_m: 0.5\nkeyframe_spacing_m: 4.0\n")
    assert _cli(str(drives["s1"]), "--out", str(coarse), "--config", str(cfg)) == 0
    other = tmp_path / "other"
    shutil.copytree(coarse, other)
    assert _cli("--add", str(drives["s2"]), str(coarse)) == 0  # no --config: the store's own parameters
    merged = MapStore(coarse)
    assert merged.grid.resolution_m == 0.5 and merged.meta["keyframes"]["spacing_m"] == 4.0
    assert len(merged.meta["sessions"]) == 2
    fine = tmp_path / "fine.yaml"
    fine.write_text("resolution_m: 0.25\n")
    with pytest.raises(BadInputError, match="other map parameters"):
        _cli("--add", str(drives["s2"]), str(other), "--config", str(fine))


def test_descriptor_cache_is_rebuilt_for_the_extended_keyframes(drives, tmp_path):
    from radar_lidar_loc.place_recognition.localizer import GlobalLocalizer

    store = tmp_path / "store"
    shutil.copytree(drives["A"], store)
    gl = GlobalLocalizer(MapStore(store))
    assert gl.cache_file is not None and gl.cache_file.is_file()
    n_a = len(gl)
    assert _cli("--add", str(drives["s2"]), str(store)) == 0
    assert not list((store / "keyframes").glob("descriptors_*.npz"))  # the old set's cache is not carried over
    extended = GlobalLocalizer(MapStore(store))
    assert len(extended) == n_a + len(MapStore(drives["B"]).keyframe_data().ids)
    assert extended.cache_file is not None and extended.cache_file.is_file()
    with np.load(extended.cache_file) as z:
        assert np.array_equal(z["ids"], MapStore(store).keyframe_data().ids)
