"""The keyframe descriptor search at scale: the approximate FAISS index against the exact search,
its file in the map store (round trip, stale and corrupt files rebuilt), the automatic choice by
map size, and the exact search without FAISS (docs/place_recognition.md, "Scaling")."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.place_recognition import approximate as approx
from radar_lidar_loc.place_recognition.index import DescriptorIndex, open_index
from radar_lidar_loc.place_recognition.scaling import synthetic_database

# The dev install has FAISS (requirements-dev.txt); the last test runs without it in any case.
needs_faiss = pytest.mark.skipif(not approx.faiss_available(), reason="FAISS (faiss-cpu) is not installed")


@pytest.fixture(scope="module")
def database():
    """20 000 keyframe-like descriptors (40 km) and 400 radar-like queries."""
    return synthetic_database(20_000, 1024, n_queries=400, seed=3)


@pytest.fixture(scope="module")
def built(database):
    return approx.ApproximateIndex.build(database[0])


@needs_faiss
def test_approximate_top1_is_the_exact_one_for_995_permille_of_queries(database, built):
    db, queries, truth = database
    index = DescriptorIndex(db, built)
    assert index.backend == "approximate" and index.rerank == 200 < len(db) // 50
    a_idx, a_dist = index.search_batch(queries, 10)
    e_idx, e_dist = index.search_batch_exact(queries, 10)
    agree = float(np.mean(a_idx[:, 0] == e_idx[:, 0]))
    assert agree >= 0.995, f"top-1 as the exact search's for {100 * agree:.2f} % of the queries"
    # The distances are exact (re-ranked with the float32 descriptors), so never below the exact ones.
    np.testing.assert_allclose(a_dist, np.linalg.norm(db[a_idx] - queries[:, None], axis=-1), atol=1e-4)
    assert np.all(a_dist >= e_dist - 1e-5)
    # The single-query search is the batched one; the exact reference is the exact index's answer.
    for i in range(0, 400, 80):
        np.testing.assert_array_equal(index.search(queries[i], 10)[0], a_idx[i])
        np.testing.assert_array_equal(index.search_exact(queries[i], 10)[0], DescriptorIndex(db).search(queries[i], 10)[0])
    # The database is a hard one: the exact search itself misses some queries' own keyframe.
    assert 0.9 < np.mean(e_idx[:, 0] == truth) < 1.0
    # 64 B of codes per keyframe plus a share of the 4 MB PCA, beside the 4 KB of exact descriptors.
    assert 4096 < index.bytes_per_keyframe() < 4096 + 400


@needs_faiss
def test_index_file_round_trip_through_the_map_store(tmp_path, database, built):
    db, queries, _ = database
    kdir = tmp_path / "map" / "keyframes"
    kdir.mkdir(parents=True)
    first = open_index(db, "approximate", keyframes_dir=kdir, weights_hash="aaaa", source_sha="src1")
    faiss_file, record_file = approx.index_paths(kdir, "aaaa")
    assert first.file == faiss_file and faiss_file.is_file() and "built" in first.note and "written" in first.note
    record = json.loads(record_file.read_text())
    assert record["count"] == len(db) and record["dim"] == 1024 and record["source_sha"] == "src1"
    assert record["factory"] == "PCAR256,PQ128x4fs" and record["index_bytes"] == faiss_file.stat().st_size
    # FAISS's own format: faiss.read_index opens it as the index type named in the record.
    import faiss

    raw = faiss.read_index(str(faiss_file))
    assert raw.ntotal == len(db) and type(faiss.downcast_index(raw.index)).__name__ == "IndexPQFastScan"
    second = open_index(db, "approximate", keyframes_dir=kdir, weights_hash="aaaa", source_sha="src1")
    assert second.note.endswith(f"read {faiss_file.name}") and second.file == faiss_file
    assert faiss_file.stat().st_mtime_ns == first.file.stat().st_mtime_ns
    np.testing.assert_array_equal(second.index.approximate.candidates(queries[:50], 200),
                                  first.index.approximate.candidates(queries[:50], 200))
    np.testing.assert_array_equal(second.index.search_batch(queries[:50], 10)[0], first.index.search_batch(queries[:50], 10)[0])


def _stored(tmp_path, db, name="w1"):
    kdir = tmp_path / "keyframes"
    kdir.mkdir(exist_ok=True)
    open_index(db, "approximate", keyframes_dir=kdir, weights_hash=name, source_sha="src")
    return kdir, *approx.index_paths(kdir, name)


@needs_faiss
def test_stale_and_corrupt_index_files_are_rebuilt(tmp_path):
    db, db_queries, _ = synthetic_database(3000, 1024, n_queries=20, seed=5)
    other, other_queries, _ = synthetic_database(3000, 1024, n_queries=20, seed=6)
    kdir, faiss_file, record_file = _stored(tmp_path, db)

    def reopen(d=db, sha="src", name="w1"):
        opened = open_index(d, "approximate", keyframes_dir=kdir, weights_hash=name, source_sha=sha)
        assert opened.index.backend == "approximate"
        q = db_queries if d is db else other_queries
        np.testing.assert_array_equal(opened.index.search_batch(q, 1)[0], opened.index.search_batch_exact(q, 1)[0])
        return opened.note

    assert "read" in reopen()
    # Other keyframes (another source_sha) or other descriptors: stale, rebuilt, and then read.
    assert "rebuilt" in (note := reopen(sha="src2")) and "stale: its source_sha" in note
    assert "read" in reopen(sha="src2")
    assert "rebuilt" in (note := reopen(d=other, sha="src2")) and "descriptors_sha" in note
    # Flipped bytes, a truncated file, a missing or garbage record: corrupt or stale, rebuilt.
    data = bytearray(faiss_file.read_bytes())
    data[len(data) // 2] ^= 0xFF
    faiss_file.write_bytes(bytes(data))
    assert "rebuilt" in (note := reopen(d=other, sha="src2")) and "corrupt" in note
    faiss_file.write_bytes(faiss_file.read_bytes()[:1000])
    assert "corrupt" in reopen(d=other, sha="src2")
    record_file.write_text("{not json")
    assert "unreadable" in reopen(d=other, sha="src2")
    record_file.unlink()
    assert "rebuilt" not in (note := reopen(d=other, sha="src2")) and "built" in note and "written" in note
    # A file that passes the hash but that FAISS cannot read (its record rewritten to match it).
    garbage = b"not a faiss index" * 100
    faiss_file.write_bytes(garbage)
    import hashlib

    record = json.loads(record_file.read_text())
    record.update(index_sha256=hashlib.sha256(garbage).hexdigest(), index_bytes=len(garbage))
    record_file.write_text(json.dumps(record))
    assert "FAISS cannot read it" in reopen(d=other, sha="src2")


@needs_faiss
def test_index_of_other_weights_is_stale(tmp_path):
    """Each weights file has its own index file; one built from another weights' descriptors is rebuilt."""
    db_a, _, _ = synthetic_database(2000, 1024, n_queries=1, seed=7)
    db_b, queries, _ = synthetic_database(2000, 1024, n_queries=20, seed=8)
    kdir, file_a, rec_a = _stored(tmp_path, db_a, "aaaa")
    _, file_b, rec_b = _stored(tmp_path, db_b, "bbbb")
    assert file_a.read_bytes() != file_b.read_bytes()
    file_b.write_bytes(file_a.read_bytes())  # weights bbbb's file now holds weights aaaa's index
    rec_b.write_text(rec_a.read_text())
    opened = open_index(db_b, "approximate", keyframes_dir=kdir, weights_hash="bbbb", source_sha="src")
    assert "rebuilt" in opened.note and "stale" in opened.note
    assert "read" in open_index(db_a, "approximate", keyframes_dir=kdir, weights_hash="aaaa", source_sha="src").note
    idx = opened.index.search_batch(queries, 1)[0]
    np.testing.assert_array_equal(idx, DescriptorIndex(db_b).search_batch(queries, 1)[0])


@needs_faiss
def test_auto_choice_by_size(tmp_path):
    db, _, _ = synthetic_database(1000, 256, n_queries=1, seed=9)
    assert open_index(db[:999], "auto", min_keyframes=1000).index.backend == "exact"
    big = open_index(db, "auto", min_keyframes=1000)
    assert big.index.backend == "approximate" and "1000 keyframes >= 1000" in big.note and big.file is None
    assert open_index(db, "exact", min_keyframes=64).index.backend == "exact"
    assert open_index(db[:64], "approximate").index.backend == "approximate"
    assert approx.factory_string(64, 1024) == "PCAR64,PQ32x4fs" and approx.factory_string(10**6, 1024) == "PCAR256,PQ128x4fs"
    with pytest.raises(BadInputError, match="at least 64 keyframes"):
        open_index(db[:63], "approximate")
    with pytest.raises(BadInputError, match="search must be one of"):
        open_index(db, "fast")


@needs_faiss
def test_global_localizer_picks_the_search_by_map_size_and_rebuilds_for_other_weights(tmp_path):
    """Through a map store: the auto choice by the configured threshold, the index file keyed by the
    weights' hash beside the descriptor cache, and another weights file's index rebuilt when stale."""
    import torch

    from radar_lidar_loc.nn import weights as weight_io
    from radar_lidar_loc.place_recognition.localizer import SHIPPED_WEIGHTS, GlobalLocalizer, GlobalLocalizerConfig

    class Store:  # what GlobalLocalizer reads of a MapStore
        path = tmp_path / "map"

        def keyframes(self):
            rng = np.random.default_rng(0)
            images = (rng.uniform(size=(120, 40, 120)) < 0.05).astype(np.float32)
            poses = np.c_[np.arange(120) * 2.0, np.zeros(120), np.zeros(120)]
            return np.arange(120), poses, images

    (Store.path / "keyframes").mkdir(parents=True)
    store = Store()
    exact = GlobalLocalizer(store, config=GlobalLocalizerConfig(approximate_min_keyframes=121))
    assert exact.index.backend == "exact" and exact.index_file is None and "below the 121" in exact.search_note
    auto = GlobalLocalizer(store, config=GlobalLocalizerConfig(approximate_min_keyframes=120))
    assert auto.index.backend == "approximate" and auto.index_file is not None
    assert auto.index_file.name == f"descriptor_index_{auto.model.hash}.faiss"
    assert auto.index_file.parent == auto.cache_file.parent == Store.path / "keyframes"
    again = GlobalLocalizer(store, config=GlobalLocalizerConfig(search="approximate"))
    assert again.search_note.endswith(f"read {auto.index_file.name}")
    # Other weights (a perturbed copy): their own descriptors, cache and index file.
    state, meta = weight_io.load_weights(SHIPPED_WEIGHTS)
    key = next(k for k, v in state.items() if v.dtype.is_floating_point and v.ndim == 4)
    state[key] = state[key] + 0.05 * torch.randn_like(state[key])
    other = tmp_path / "other.pt"
    weight_io.save_weights(state, other, meta)
    cfg = GlobalLocalizerConfig(search="approximate")
    gl_b = GlobalLocalizer(store, weights=other, config=cfg)
    assert gl_b.model.hash != auto.model.hash and gl_b.index_file != auto.index_file
    # Weights b's index file replaced by a's (a stale file under b's hash): rebuilt from b's descriptors.
    for src, dst in zip(approx.index_paths(auto.index_file.parent, auto.model.hash),
                        approx.index_paths(gl_b.index_file.parent, gl_b.model.hash), strict=True):
        dst.write_bytes(src.read_bytes())
    rebuilt = GlobalLocalizer(store, weights=other, config=cfg)
    assert "rebuilt" in rebuilt.search_note and "stale" in rebuilt.search_note
    # Random images' descriptors lie close together: equal distances (to float rounding), not indices.
    q = rebuilt.index.descriptors[:20] + 0.01
    np.testing.assert_allclose(rebuilt.index.search_batch(q, 1)[1], rebuilt.index.search_batch_exact(q, 1)[1], atol=1e-6)
    with pytest.raises(BadInputError, match="'search'"):
        GlobalLocalizerConfig(search="fast")
    with pytest.raises(BadInputError, match="approximate_min_keyframes"):
        GlobalLocalizerConfig(approximate_min_keyframes=10)


def test_without_faiss_the_exact_search_works_and_the_approximate_one_says_what_to_install(monkeypatch):
    db, queries, _ = synthetic_database(500, 128, n_queries=5, seed=10)
    monkeypatch.setitem(sys.modules, "faiss", None)  # `import faiss` raises ImportError
    assert not approx.faiss_available()
    opened = open_index(db, "auto", min_keyframes=100)
    assert opened.index.backend == "exact" and "FAISS is not installed" in opened.note
    idx, _ = opened.index.search(queries[0], 5)
    assert len(idx) == 5
    assert open_index(db, "exact").index.backend == "exact"
    with pytest.raises(BadInputError, match="pip install faiss-cpu") as err:
        open_index(db, "approximate")
    assert "--search exact" in str(err.value) and "\n" not in str(err.value)
