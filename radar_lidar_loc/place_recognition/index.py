"""Nearest-neighbour search over place descriptors, exact or approximate, and their cache in a map store.

Descriptors are unit-norm, so the squared Euclidean distance is ``2 - 2 q.x``. The exact search is
one matrix-vector product over the database (float32) and a partial sort: linear in the database,
memory-bandwidth bound (~0.03 ms for a 1 km map of 500 keyframes at 2 m, 8-17 ms for 100 km,
~150 ms for 1000 km). Above `GlobalLocalizerConfig.approximate_min_keyframes` (or when asked),
`open_index` adds an approximate index (`approximate.py`, FAISS): its candidates are re-ranked
with the exact descriptors. The exact search stays the reference (`DescriptorIndex.search_exact`)
and what small maps use. Measurements: docs/place_recognition.md, "Scaling".

Cache (docs/contracts.md §2): ``MAP/keyframes/descriptors_<weightshash>.npz`` (allow_pickle=False)
holding ``ids`` (K,) int64, ``descriptors`` (K, D) float32 and ``embeddings`` (K, rings, sectors)
float16 (for yaw estimation), plus ``source_sha`` (a hash of the keyframe images they came from,
so a rebuilt map invalidates the cache); the approximate index's file beside it
(``descriptor_index_<weightshash>.faiss`` and ``.json``, `approximate.py`).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from radar_lidar_loc.atomic_files import atomic_path
from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.place_recognition import approximate as approx

SEARCH_MODES = ("auto", "exact", "approximate")
DEFAULT_RERANK = 200
# 10 000 keyframes (20 km at 2 m): the exact search takes ~0.4-1 ms there (more on a loaded CPU),
# the approximate one ~0.3 ms; from there on the exact one grows ~10x faster with the map
# (docs/place_recognition.md, "Scaling").
DEFAULT_MIN_KEYFRAMES = 10_000


class DescriptorIndex:
    """Top-k search by Euclidean distance over (K, D) unit-norm descriptors.

    Without `approximate`: exact. With it (an `approximate.ApproximateIndex` over the same
    descriptors): its best max(`rerank`, k) candidates are re-ranked by their exact distance, so
    the distances are exact and the answer is the exact one whenever the exact top-k are among the
    candidates. `search_exact` / `search_batch_exact` are always exact (the reference).
    """

    def __init__(self, descriptors: np.ndarray, approximate: approx.ApproximateIndex | None = None,
                 rerank: int = DEFAULT_RERANK) -> None:
        d = np.ascontiguousarray(descriptors, dtype=np.float32)
        if d.ndim != 2 or len(d) == 0:
            raise BadInputError(f"descriptor index needs a non-empty (K, D) array, got shape {d.shape}")
        if not np.all(np.isfinite(d)):
            raise BadInputError("descriptor index holds non-finite values: recompute the descriptors")
        if approximate is not None and (approximate.ntotal, approximate.dim) != d.shape:
            raise BadInputError(f"the approximate index holds {approximate.ntotal} x {approximate.dim} "
                                f"descriptors, the database {d.shape[0]} x {d.shape[1]}")
        if rerank < 1:
            raise BadInputError(f"rerank must be >= 1, got {rerank}")
        self.descriptors = d
        self.approximate = approximate
        self.rerank = int(rerank)

    def __len__(self) -> int:
        return len(self.descriptors)

    @property
    def dim(self) -> int:
        return self.descriptors.shape[1]

    @property
    def backend(self) -> str:
        """'exact' or 'approximate': what `search` uses."""
        return "exact" if self.approximate is None else "approximate"

    def bytes_per_keyframe(self) -> float:
        """Memory of the search per keyframe: the float32 descriptors, plus the approximate index
        (its codes and its share of the PCA and codebooks)."""
        extra = self.approximate.serialized_bytes() / len(self) if self.approximate is not None else 0.0
        return float(self.descriptors.itemsize * self.dim + extra)

    def _query(self, query: np.ndarray) -> np.ndarray:
        q = np.asarray(query, dtype=np.float32).reshape(-1)
        if q.shape[0] != self.dim:
            raise BadInputError(f"query descriptor has {q.shape[0]} values, the index {self.dim}")
        return q

    def search(self, query: np.ndarray, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """(indices (k,), Euclidean distances (k,)) of the k nearest descriptors, nearest first."""
        q = self._query(query)
        if self.approximate is None:
            return self._exact(q, k)
        cand = self.approximate.candidates(q[None], max(self.rerank, k))[0]
        return self._rerank(q, cand, k)

    def search_exact(self, query: np.ndarray, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """`search` by the exact search, whatever the backend."""
        return self._exact(self._query(query), k)

    def _exact(self, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        sq = np.maximum(2.0 - 2.0 * (self.descriptors @ q), 0.0)
        k = int(min(max(k, 1), len(sq)))
        if k < len(sq):
            part = np.argpartition(sq, k - 1)[:k]
        else:
            part = np.arange(len(sq))
        order = part[np.argsort(sq[part], kind="stable")]
        return order, np.sqrt(sq[order])

    def _rerank(self, q: np.ndarray, cand: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The k of the candidates nearest by exact distance (ties: the lower index first)."""
        cand = np.unique(cand[cand >= 0])
        sq = np.maximum(2.0 - 2.0 * (self.descriptors[cand] @ q), 0.0)
        order = np.argsort(sq, kind="stable")[:max(k, 1)]
        return cand[order], np.sqrt(sq[order])

    def search_batch(self, queries: np.ndarray, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Batched `search`: (Q, D) -> (indices (Q, k), distances (Q, k))."""
        if self.approximate is None:
            return self.search_batch_exact(queries, k)
        q = np.ascontiguousarray(queries, dtype=np.float32).reshape(-1, self.dim)
        cands = self.approximate.candidates(q, max(self.rerank, k))
        k = int(min(max(k, 1), len(self)))
        idx, dist = np.zeros((len(q), k), dtype=np.int64), np.zeros((len(q), k), dtype=np.float32)
        for i in range(len(q)):
            ii, dd = self._rerank(q[i], cands[i], k)
            idx[i, :len(ii)], dist[i, :len(dd)] = ii, dd
        return idx, dist

    def search_batch_exact(self, queries: np.ndarray, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """`search_batch` by the exact search, whatever the backend."""
        q = np.asarray(queries, dtype=np.float32)
        sq = np.maximum(2.0 - 2.0 * (q @ self.descriptors.T), 0.0)
        k = int(min(max(k, 1), sq.shape[1]))
        if k < sq.shape[1]:
            part = np.argpartition(sq, k - 1, axis=1)[:, :k]
        else:
            part = np.tile(np.arange(sq.shape[1]), (len(q), 1))
        vals = np.take_along_axis(sq, part, axis=1)
        order = np.argsort(vals, axis=1, kind="stable")
        idx = np.take_along_axis(part, order, axis=1)
        return idx, np.sqrt(np.take_along_axis(sq, idx, axis=1))


@dataclass
class OpenedIndex:
    """`open_index`'s answer: the index, the .faiss file it was read from or written to (None:
    exact, or in memory only), and a line saying which search and why."""

    index: DescriptorIndex
    file: Path | None
    note: str


def open_index(descriptors: np.ndarray, search: str = "auto", min_keyframes: int = DEFAULT_MIN_KEYFRAMES,
               rerank: int = DEFAULT_RERANK, keyframes_dir: str | Path | None = None, weights_hash: str = "",
               source_sha: str = "") -> OpenedIndex:
    """The `DescriptorIndex` for a map's keyframe descriptors.

    search: "exact"; "approximate" (FAISS; `BadInputError` when it is not installed or the map has
    fewer than `approximate.MIN_KEYFRAMES` keyframes); "auto": approximate from `min_keyframes`
    keyframes on when FAISS is installed, else exact. The approximate index is read from
    `keyframes_dir` (its file keyed by `weights_hash`, checked against the descriptors and
    `source_sha`, `approximate.load_index`), or built and written there (when writable); without a
    `keyframes_dir` it is built in memory.
    """
    if search not in SEARCH_MODES:
        raise BadInputError(f"search must be one of {SEARCH_MODES}, got {search!r}")
    d = np.ascontiguousarray(descriptors, dtype=np.float32)
    n = len(d)
    if search == "exact":
        return OpenedIndex(DescriptorIndex(d, rerank=rerank), None, "exact search (asked for)")
    if search == "auto":
        if n < min_keyframes:
            return OpenedIndex(DescriptorIndex(d, rerank=rerank), None,
                               f"exact search ({n} keyframes, below the {min_keyframes} of the approximate one)")
        if not approx.faiss_available():
            return OpenedIndex(DescriptorIndex(d, rerank=rerank), None,
                               f"exact search: {n} keyframes would take the approximate one, but FAISS is not "
                               "installed (pip install faiss-cpu, or radar_lidar_loc[scale])")
    why = "asked for" if search == "approximate" else f"{n} keyframes >= {min_keyframes}"
    kdir = Path(keyframes_dir) if keyframes_dir is not None else None
    ann, file, how = None, None, "built in memory"
    if kdir is not None:
        ann, reason = approx.load_index(kdir, weights_hash, d, source_sha)
        if ann is not None:
            file, how = approx.index_paths(kdir, weights_hash)[0], reason
        else:
            how = f"rebuilt ({reason})" if reason else "built"
    if ann is None:
        ann = approx.ApproximateIndex.build(d)
        how += f" in {ann.build_s:.1f} s"
        if kdir is not None:
            file = approx.save_index(kdir, weights_hash, ann, d, source_sha)
            how += f", written to {file}" if file is not None else ", not written (the map directory is read-only)"
    return OpenedIndex(DescriptorIndex(d, ann, rerank), file,
                       f"approximate search ({why}; FAISS {ann.factory}, exact re-ranking of {rerank}): {how}")


@dataclass
class DescriptorCache:
    """Learned descriptors of a map's keyframes for one weights file."""

    ids: np.ndarray
    descriptors: np.ndarray
    embeddings: np.ndarray
    source_sha: str


def images_sha(images: np.ndarray) -> str:
    """Short content hash of the keyframe images descriptors are computed from."""
    return hashlib.sha256(np.ascontiguousarray(images, dtype=np.float32).tobytes()).hexdigest()[:16]


def cache_path(keyframes_dir: str | Path, weights_hash: str) -> Path:
    return Path(keyframes_dir) / f"descriptors_{weights_hash}.npz"


def load_cache(keyframes_dir: str | Path, weights_hash: str, source_sha: str) -> DescriptorCache | None:
    """The cached descriptors if present, readable and made from the same images, else None."""
    path = cache_path(keyframes_dir, weights_hash)
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            cache = DescriptorCache(z["ids"].astype(np.int64), z["descriptors"].astype(np.float32),
                                    z["embeddings"], str(z["source_sha"]))
    except (OSError, KeyError, ValueError):
        return None  # unreadable or from an older layout: recomputed and rewritten
    if cache.source_sha != source_sha or len(cache.ids) != len(cache.descriptors):
        return None
    return cache


def save_cache(keyframes_dir: str | Path, weights_hash: str, cache: DescriptorCache) -> Path | None:
    """Write the cache atomically; returns the path, or None when the map directory is read-only."""
    path = cache_path(keyframes_dir, weights_hash)
    try:
        with atomic_path(path) as tmp:
            np.savez(tmp, ids=cache.ids.astype(np.int64), descriptors=cache.descriptors.astype(np.float32),
                     embeddings=cache.embeddings.astype(np.float16), source_sha=np.array(cache.source_sha))
    except OSError:
        return None
    return path
