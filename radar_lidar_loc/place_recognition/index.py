"""Exact nearest-neighbour search over place descriptors, and their cache in a map store.

Descriptors are unit-norm, so the squared Euclidean distance is ``2 - 2 q.x``: one matrix-vector
product over the database (float32) and a partial sort give the exact top-k. The cost grows
linearly with the database: about 1 GFLOP/s-bound, i.e. sub-millisecond for a 1 km map (500
keyframes at 2 m) and a few milliseconds for 100 km (50 000 keyframes, 200 MB of descriptors);
see docs/place_recognition.md for measurements.

Cache (docs/contracts.md §2): ``MAP/keyframes/descriptors_<weightshash>.npz`` (allow_pickle=False)
holding ``ids`` (K,) int64, ``descriptors`` (K, D) float32 and ``embeddings`` (K, rings, sectors)
float16 (for yaw estimation), plus ``source_sha`` (a hash of the keyframe images they came from,
so a rebuilt map invalidates the cache).
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from radar_lidar_loc.atomic_files import atomic_path
from radar_lidar_loc.errors import BadInputError


class DescriptorIndex:
    """Exact top-k search by Euclidean distance over (K, D) unit-norm descriptors."""

    def __init__(self, descriptors: np.ndarray) -> None:
        d = np.ascontiguousarray(descriptors, dtype=np.float32)
        if d.ndim != 2 or len(d) == 0:
            raise BadInputError(f"descriptor index needs a non-empty (K, D) array, got shape {d.shape}")
        if not np.all(np.isfinite(d)):
            raise BadInputError("descriptor index holds non-finite values: recompute the descriptors")
        self.descriptors = d

    def __len__(self) -> int:
        return len(self.descriptors)

    @property
    def dim(self) -> int:
        return self.descriptors.shape[1]

    def search(self, query: np.ndarray, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """(indices (k,), Euclidean distances (k,)) of the k nearest descriptors, nearest first."""
        q = np.asarray(query, dtype=np.float32).reshape(-1)
        if q.shape[0] != self.dim:
            raise BadInputError(f"query descriptor has {q.shape[0]} values, the index {self.dim}")
        sq = np.maximum(2.0 - 2.0 * (self.descriptors @ q), 0.0)
        k = int(min(max(k, 1), len(sq)))
        if k < len(sq):
            part = np.argpartition(sq, k - 1)[:k]
        else:
            part = np.arange(len(sq))
        order = part[np.argsort(sq[part], kind="stable")]
        return order, np.sqrt(sq[order])

    def search_batch(self, queries: np.ndarray, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Batched `search`: (Q, D) -> (indices (Q, k), distances (Q, k))."""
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


def benchmark_search(n_database: int, dim: int = 1024, n_queries: int = 50, k: int = 10,
                     seed: int = 0) -> dict[str, float]:
    """Median / p95 search time (ms) of `DescriptorIndex` over a synthetic database of random
    unit-norm descriptors (n_database x dim, e.g. 100 km of keyframes every 2 m = 50 000)."""
    rng = np.random.default_rng(seed)
    db = rng.standard_normal((n_database, dim), dtype=np.float32)
    db /= np.linalg.norm(db, axis=1, keepdims=True)
    index = DescriptorIndex(db)
    q = db[rng.integers(0, n_database, n_queries)] + 0.05 * rng.standard_normal((n_queries, dim), dtype=np.float32)
    times = []
    for row in q:
        t0 = time.perf_counter()
        index.search(row, k)
        times.append((time.perf_counter() - t0) * 1e3)
    return {"n_database": float(n_database), "median_ms": float(np.median(times)),
            "p95_ms": float(np.percentile(times, 95)), "memory_mb": db.nbytes / 1e6}
