"""Scan Context (Kim and Kim, IROS 2018): the hand-crafted place-recognition baseline.

A Scan Context is a ring x sector image (docs/internal-api.md convention: ring i covers range
``[i, i+1) * max_range / rings``, sector j the clockwise angle ``[j, j+1) * 2*pi / sectors`` from
forward). Its bins hold the maximum point height of a lidar submap (the original), the lidar
occupancy (the variant the paper compares with) or the mean radar intensity (MulRan's radar
Scan Context). The image itself is built by `radar_lidar_loc.lidar` / `radar.to_ring_sector`;
this module holds the matching:

- ring key: the mean of each ring (rotation invariant), searched with a KD-tree for candidates;
- distance: the minimum over circular column shifts of ``1 - mean cosine similarity`` of the
  column pairs that are both non-empty;
- yaw: the best shift. A query taken with the vehicle turned by +d (counter-clockwise) relative to
  the candidate sees every feature ``d / (2*pi/sectors)`` sectors further clockwise, so the best
  shift k (query column j matches candidate column j - k) gives a relative yaw of ``+k * 2*pi/S``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from radar_lidar_loc.errors import BadInputError


def ring_key(context: np.ndarray) -> np.ndarray:
    """Rotation-invariant ring key: mean of each ring. (rings, sectors) -> (rings,), or batched."""
    return np.asarray(context, dtype=np.float64).mean(axis=-1)


def _normalized_columns(ctx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Columns scaled to unit norm (empty columns stay zero) and the non-empty mask, float64."""
    ctx = np.asarray(ctx, dtype=np.float64)
    norm = np.linalg.norm(ctx, axis=-2, keepdims=True)
    mask = (norm > 0).astype(np.float64)
    return ctx / np.where(norm > 0, norm, 1.0), mask


def shift_distances(query: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """Scan Context distance for every circular shift.

    Args:
        query: (rings, sectors).
        candidates: (M, rings, sectors) or (rings, sectors).
    Returns:
        (M, sectors) distances in [0, 2] (or (sectors,) for one candidate); entry k compares query
        column j with candidate column j - k. Where no column pair is non-empty in both, 1.
    """
    q = np.asarray(query)
    c = np.asarray(candidates)
    single = c.ndim == 2
    if single:
        c = c[None]
    if q.ndim != 2 or c.ndim != 3 or c.shape[1:] != q.shape:
        raise BadInputError(f"Scan Context shapes differ: query {q.shape}, candidates {c.shape}")
    s = q.shape[1]
    qn, qm = _normalized_columns(q)
    cn, cm = _normalized_columns(c)
    # Circular cross-correlation along sectors, summed over rings: sim[k] = sum_j q[:, j] . c[:, j-k].
    fq = np.fft.rfft(qn, axis=-1)
    fc = np.fft.rfft(cn, axis=-1)
    sim = np.fft.irfft((fq[None] * np.conj(fc)).sum(axis=1), n=s, axis=-1)
    both = np.fft.irfft(np.fft.rfft(qm[0], axis=-1)[None] * np.conj(np.fft.rfft(cm[:, 0], axis=-1)), n=s, axis=-1)
    both = np.rint(both)
    dist = np.where(both > 0.5, 1.0 - sim / np.maximum(both, 1.0), 1.0)
    return dist[0] if single else dist


def distance_and_shift(query: np.ndarray, candidate: np.ndarray) -> tuple[float, int]:
    """(Scan Context distance, best shift in sectors) of one pair."""
    d = shift_distances(query, candidate)
    k = int(np.argmin(d))
    return float(d[k]), k


def shift_to_yaw(shift: int | float, sectors: int) -> float:
    """Relative yaw (rad, counter-clockwise, query w.r.t. candidate) of a column shift, in [-pi, pi)."""
    yaw = float(shift) * 2.0 * math.pi / sectors
    return (yaw + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class ScanContextMatch:
    """Result of one Scan Context query: database index, distance, relative yaw (rad)."""

    index: int
    distance: float
    yaw_rad: float


class ScanContextDatabase:
    """Scan Contexts of a map with a KD-tree over ring keys (exact search among candidates).

    Args:
        contexts: (K, rings, sectors) database images.
        num_candidates: candidates taken from the ring-key tree (the original uses 10).
        candidate_fraction: at least this fraction of the database is taken (original: 1%).
    """

    def __init__(self, contexts: np.ndarray, num_candidates: int = 10, candidate_fraction: float = 0.01) -> None:
        contexts = np.asarray(contexts, dtype=np.float32)
        if contexts.ndim != 3 or len(contexts) == 0:
            raise BadInputError(f"Scan Context database needs (K, rings, sectors) images, got shape {contexts.shape}")
        self.contexts = contexts
        self.keys = ring_key(contexts)
        self.tree = cKDTree(self.keys)
        self.k = int(min(len(contexts), max(num_candidates, math.ceil(candidate_fraction * len(contexts)))))

    def __len__(self) -> int:
        return len(self.contexts)

    def query(self, context: np.ndarray) -> ScanContextMatch:
        """Best database match of one (rings, sectors) query."""
        context = np.asarray(context, dtype=np.float32)
        if context.shape != self.contexts.shape[1:]:
            raise BadInputError(f"Scan Context query shape {context.shape} differs from the database's "
                                f"{self.contexts.shape[1:]}")
        _, idx = self.tree.query(ring_key(context), k=self.k)
        idx = np.atleast_1d(idx)
        d = shift_distances(context, self.contexts[idx])
        best_per = d.argmin(axis=1)
        dbest = d[np.arange(len(idx)), best_per]
        i = int(np.argmin(dbest))
        return ScanContextMatch(int(idx[i]), float(dbest[i]), shift_to_yaw(int(best_per[i]), context.shape[1]))
