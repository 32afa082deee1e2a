"""The descriptor search at scale: a synthetic keyframe database and the timing of both searches.

`synthetic_database` makes descriptors that are distributed like the shipped network's keyframe
descriptors, for maps far larger than any evaluation drive. Measured on the three evaluation maps
(1 504 lidar keyframes, seed 1001) and reproduced here:

- a common direction holds ~80 % of each unit-norm descriptor's energy (|FFT| magnitudes are all
  positive): two unrelated keyframes have a similarity of ~0.80 (measured 0.80);
- the other ~20 % spreads over a few hundred directions: eigenvalues j^-0.5 exp(-(j / 120)^2) over
  384 directions, so the first 10 / 20 / 50 / 100 / 200 principal components hold 30 / 46 / 74 /
  92 / 99.6 % of the variance (measured 33 / 47 / 71 / 90 / 99.4 %);
- keyframes lie along 1 km routes (500 keyframes), each one's variable part correlated 0.78 with
  the previous one's (adjacent keyframes' similarity 0.957, measured 0.956-0.960), decorrelated
  ~20 m on;
- a query keeps 64 % of its keyframe's variable part and draws the rest anew: radar-to-lidar
  noise, median distance 0.38 to its keyframe (the map drives' radar scans to their own lidar
  keyframes: 0.32-0.38, urban the farthest).

An earlier version of the benchmark drew i.i.d. Gaussian descriptors: the exact search's time does
not depend on the data, but an approximate index's recall does, and descriptors with no structure
at all are a worst case no real database has (docs/place_recognition.md, "Scaling").
"""

from __future__ import annotations

import time

import numpy as np

from radar_lidar_loc.place_recognition.index import DEFAULT_RERANK, DescriptorIndex

ROUTE_KEYFRAMES = 500
LATENT_DIM = 384
MEAN_ENERGY = 0.8
NEIGHBOUR_CORRELATION = 0.78
QUERY_KEPT = 0.64  # share of the keyframe's variable part a query keeps (amplitude)


def synthetic_database(n: int, dim: int = 1024, n_queries: int = 200,
                       seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(database (n, dim), queries (n_queries, dim), each query's keyframe (n_queries,)), all unit
    norm float32, keyframe-like (module docstring); deterministic in `seed`."""
    rng = np.random.default_rng(seed)
    r = min(LATENT_DIM, dim)
    mean = np.abs(rng.standard_normal(dim))
    mean *= np.sqrt(MEAN_ENERGY) / np.linalg.norm(mean)
    basis, _ = np.linalg.qr(rng.standard_normal((dim, r)))
    j = np.arange(1, r + 1)
    lam = j ** -0.5 * np.exp(-((j / 120.0) ** 2))
    lam *= (1.0 - MEAN_ENERGY) / lam.sum()
    mix = (basis * np.sqrt(lam)).T.astype(np.float32)  # (r, dim)
    routes = -(-n // ROUTE_KEYFRAMES)
    z = rng.standard_normal((routes, ROUTE_KEYFRAMES, r), dtype=np.float32)
    a = np.float32(np.sqrt(1.0 - NEIGHBOUR_CORRELATION**2))
    for t in range(1, ROUTE_KEYFRAMES):  # AR(1) along each route, stationary from its start
        z[:, t] = NEIGHBOUR_CORRELATION * z[:, t - 1] + a * z[:, t]
    z = z.reshape(-1, r)[:n]
    mean32 = mean.astype(np.float32)
    db = np.empty((n, dim), dtype=np.float32)
    for i in range(0, n, 65_536):  # bounded temporaries
        block = z[i:i + 65_536] @ mix + mean32
        db[i:i + 65_536] = block / np.linalg.norm(block, axis=1, keepdims=True)
    truth = rng.integers(0, n, n_queries)
    zq = QUERY_KEPT * z[truth] + np.float32(np.sqrt(1.0 - QUERY_KEPT**2)) * rng.standard_normal(
        (n_queries, r), dtype=np.float32)
    q = zq @ mix + mean32
    return db, (q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32), truth


def _time(fn, queries: np.ndarray) -> list[float]:
    times = []
    for row in queries:
        t0 = time.perf_counter()
        fn(row)
        times.append((time.perf_counter() - t0) * 1e3)
    return times


def benchmark_search(n_database: int, dim: int = 1024, n_queries: int = 50, k: int = 10, seed: int = 0,
                     approximate: bool = True, n_agreement: int = 200, rerank: int = DEFAULT_RERANK) -> dict:
    """Both searches on a synthetic database of `n_database` keyframes (e.g. 100 km every 2 m = 50 000).

    Returns {"n_database", "exact": {median_ms, p95_ms, bytes_per_keyframe, memory_mb}, and with
    `approximate` (FAISS installed) "approximate": {median_ms, p95_ms, top1_agree_pct (queries whose
    top-1 is the exact search's), top10_recall_pct (share of the exact top-10 it returns),
    truth_top1_pct / exact_truth_top1_pct (top-1 is the query's own keyframe), bytes_per_keyframe,
    index_bytes_per_keyframe, build_s}}. Times: `n_queries` single queries of the top-`k`, one at a
    time; agreement over `n_agreement` queries.
    """
    db, queries, truth = synthetic_database(n_database, dim, max(n_queries, n_agreement), seed)
    exact = DescriptorIndex(db)
    times = _time(lambda q: exact.search(q, k), queries[:n_queries])
    out: dict = {"n_database": int(n_database),
                 "exact": {"median_ms": float(np.median(times)), "p95_ms": float(np.percentile(times, 95)),
                           "bytes_per_keyframe": exact.bytes_per_keyframe(), "memory_mb": db.nbytes / 1e6}}
    if not approximate:
        return out
    from radar_lidar_loc.place_recognition.approximate import ApproximateIndex

    ann = ApproximateIndex.build(db)
    index = DescriptorIndex(db, ann, rerank)
    index.search(queries[0], k)  # first call: FAISS's lookup tables
    times = _time(lambda q: index.search(q, k), queries[:n_queries])
    agree_q = queries[:n_agreement]
    e_idx, _ = exact.search_batch_exact(agree_q, 10)
    a_idx, _ = index.search_batch(agree_q, 10)
    top10 = np.mean([len(set(a) & set(e)) / 10.0 for a, e in zip(a_idx, e_idx, strict=True)])
    t = truth[:n_agreement]
    out["approximate"] = {
        "median_ms": float(np.median(times)), "p95_ms": float(np.percentile(times, 95)),
        "top1_agree_pct": float(100.0 * np.mean(a_idx[:, 0] == e_idx[:, 0])),
        "top10_recall_pct": float(100.0 * top10),
        "truth_top1_pct": float(100.0 * np.mean(a_idx[:, 0] == t)),
        "exact_truth_top1_pct": float(100.0 * np.mean(e_idx[:, 0] == t)),
        "bytes_per_keyframe": index.bytes_per_keyframe(),
        "index_bytes_per_keyframe": index.bytes_per_keyframe() - exact.bytes_per_keyframe(),
        "build_s": ann.build_s, "factory": ann.factory, "rerank": rerank}
    return out
