"""Approximate nearest-neighbour search over place descriptors (FAISS), and its file in a map store.

The index (chosen by measurement, docs/place_recognition.md "Scaling"): PCA of the descriptors to
256 dimensions, a random rotation (every sub-quantizer gets an equal share of the variance), then
4-bit product quantization searched with FAISS's fast-scan kernels: 128 sub-quantizers of 2
dimensions, 64 bytes per keyframe, scanned exhaustively. `index.DescriptorIndex` re-ranks the best
`rerank` (200) of its candidates with the exact float32 descriptors, so the distances it returns
are exact and its top-1 is the exact search's whenever that keyframe is among the candidates.
IVF (inverted lists) and HNSW (a graph) were measured and rejected: on keyframe-like descriptors
with radar-to-lidar query noise, IVF found the exact top-1 for 71-96 % of the queries at the
probe counts that kept it fast, and HNSW needed ~6 ms at 100 000 keyframes for 99.3 % and 94 s
to build; 32-byte codes (4 dimensions per sub-quantizer) were twice as fast but found it for
99.5 % at 500 000 keyframes, against 100 % (results in docs/results.md).

File (docs/contracts.md §2): `MAP/keyframes/descriptor_index_<weightshash>.faiss`, FAISS's own
format (`faiss.write_index`; read back with `faiss.deserialize_index` from the bytes whose hash was
checked; no pickle), beside `descriptor_index_<weightshash>.json`, what it was built from:
`format_version`, `factory`, `faiss_version`, `count`, `dim`, `source_sha` (the keyframe images'
hash, as the descriptor cache's), `descriptors_sha` (the descriptors' own), `index_sha256` and
`index_bytes` of the .faiss file, `build_s`. `load_index` takes the file only when every field
matches the descriptors at hand, the file's hash matches and the index finds a sample of the
keyframes themselves; otherwise the caller rebuilds it (`index.OpenedIndex.note` says why).

faiss (`faiss-cpu`, the package's `scale` extra) is imported only here and only when the
approximate search is used: the exact search works without it.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from radar_lidar_loc.atomic_files import atomic_path, write_json
from radar_lidar_loc.errors import BadInputError

FORMAT_VERSION = 1
PCA_DIM = 256  # dimensions kept by the PCA (fewer for short descriptors or tiny maps)
DIMS_PER_SUBQUANTIZER = 2  # 4 bits each: two bits per kept dimension
MIN_KEYFRAMES = 64  # the PCA and the 16-centroid sub-quantizers need that many descriptors
TRAIN_SAMPLE = 65_536  # descriptors the PCA and the quantizers are trained on (the rest are only encoded)
SELF_CHECK = 8  # keyframes whose own descriptor must be among their candidates when a file is loaded
MISSING = ("the approximate descriptor search needs FAISS, which is not installed: pip install faiss-cpu "
           "(or radar_lidar_loc[scale]), or use the exact search (localizer.search: exact, rll eval "
           "place-recognition --search exact)")


def faiss_available() -> bool:
    try:
        import faiss  # noqa: F401
    except ImportError:
        return False
    return True


def _faiss() -> Any:
    try:
        import faiss
    except ImportError as exc:
        raise BadInputError(MISSING) from exc
    return faiss


def factory_string(n: int, dim: int) -> str:
    """The FAISS index_factory string for `n` descriptors of `dim` values (module docstring)."""
    d_out = min(PCA_DIM, dim, n) // DIMS_PER_SUBQUANTIZER * DIMS_PER_SUBQUANTIZER
    return f"PCAR{d_out},PQ{d_out // DIMS_PER_SUBQUANTIZER}x4fs"


def descriptors_sha(descriptors: np.ndarray) -> str:
    """Short content hash of (K, D) float32 descriptors: what an index file was built from."""
    d = np.ascontiguousarray(descriptors, dtype=np.float32)
    h = hashlib.sha256(f"{d.shape[0]}x{d.shape[1]}".encode())
    h.update(d.data)  # C-contiguous: hashed in place, without a copy
    return h.hexdigest()[:16]


class ApproximateIndex:
    """A FAISS index over (K, D) descriptors giving candidate positions 0..K-1 (module docstring)."""

    def __init__(self, index: Any, factory: str, build_s: float = 0.0) -> None:
        self.index = index
        self.factory = factory
        self.build_s = build_s

    @classmethod
    def build(cls, descriptors: np.ndarray, seed: int = 0) -> ApproximateIndex:
        """Train on up to `TRAIN_SAMPLE` descriptors (a seeded random sample), then add all."""
        faiss = _faiss()
        d = np.ascontiguousarray(descriptors, dtype=np.float32)
        n, dim = d.shape
        if n < MIN_KEYFRAMES:
            raise BadInputError(f"the approximate descriptor search needs at least {MIN_KEYFRAMES} keyframes, "
                                f"the map has {n}: use the exact search")
        t0 = time.perf_counter()
        factory = factory_string(n, dim)
        index = faiss.index_factory(dim, factory)
        pq = faiss.downcast_index(index.index).pq
        pq.cp.min_points_per_centroid = 1  # small maps train on fewer points than FAISS would like; no warning
        pq.cp.seed = seed
        train = d if n <= TRAIN_SAMPLE else d[np.sort(np.random.default_rng(seed).choice(n, TRAIN_SAMPLE, replace=False))]
        index.train(train)
        for i in range(0, n, TRAIN_SAMPLE):  # bounded temporaries (the PCA output of a chunk)
            index.add(d[i:i + TRAIN_SAMPLE])
        return cls(index, factory, time.perf_counter() - t0)

    @property
    def ntotal(self) -> int:
        return int(self.index.ntotal)

    @property
    def dim(self) -> int:
        return int(self.index.d)

    def candidates(self, queries: np.ndarray, r: int) -> np.ndarray:
        """(Q, D) queries -> (Q, r) candidate positions, best first by the quantized distance; -1
        pads a row when the index holds fewer than r descriptors."""
        q = np.ascontiguousarray(np.atleast_2d(queries), dtype=np.float32)
        _, idx = self.index.search(q, int(r))
        return np.asarray(idx, dtype=np.int64)

    def serialized_bytes(self) -> int:
        """Size of the index in FAISS's format: the memory it holds, up to small headers."""
        return int(_faiss().serialize_index(self.index).nbytes)


# ----------------------------------------------------------------------------------- the file
def index_paths(keyframes_dir: str | Path, weights_hash: str) -> tuple[Path, Path]:
    """(the .faiss file, its .json record) for one weights file."""
    base = Path(keyframes_dir) / f"descriptor_index_{weights_hash}"
    return base.with_suffix(".faiss"), base.with_suffix(".json")


def _record(index: ApproximateIndex, descriptors: np.ndarray, source_sha: str) -> dict:
    return {"format_version": FORMAT_VERSION, "factory": index.factory, "faiss_version": _faiss().__version__,
            "count": int(descriptors.shape[0]), "dim": int(descriptors.shape[1]), "source_sha": source_sha,
            "descriptors_sha": descriptors_sha(descriptors)}


def save_index(keyframes_dir: str | Path, weights_hash: str, index: ApproximateIndex, descriptors: np.ndarray,
               source_sha: str) -> Path | None:
    """Write the index and then its record, each atomically; returns the .faiss path, or None when
    the map directory is read-only (the index then lives in memory only)."""
    faiss = _faiss()
    path, rec_path = index_paths(keyframes_dir, weights_hash)
    record = _record(index, descriptors, source_sha)
    try:
        with atomic_path(path) as tmp:
            faiss.write_index(index.index, str(tmp))
            data = tmp.read_bytes()
        record.update(index_sha256=hashlib.sha256(data).hexdigest(), index_bytes=len(data),
                      build_s=round(index.build_s, 3))
        write_json(rec_path, record)
    except OSError:
        return None
    return path


def load_index(keyframes_dir: str | Path, weights_hash: str, descriptors: np.ndarray,
               source_sha: str) -> tuple[ApproximateIndex | None, str]:
    """(the stored index, "read <file>") if it was built from exactly these descriptors and reads
    back whole; (None, "") when there is none; (None, why it cannot be used: stale or corrupt)."""
    faiss = _faiss()
    path, rec_path = index_paths(keyframes_dir, weights_hash)
    if not path.is_file() or not rec_path.is_file():
        return None, ""
    try:
        record = json.loads(rec_path.read_text())
        if not isinstance(record, dict):
            raise ValueError("not a mapping")
    except (OSError, ValueError) as exc:
        return None, f"{rec_path.name} is unreadable ({exc})"
    want = _record(ApproximateIndex(None, factory_string(*descriptors.shape)), descriptors, source_sha)
    for key in ("format_version", "factory", "count", "dim", "source_sha", "descriptors_sha"):
        if record.get(key) != want[key]:
            return None, f"{path.name} is stale: its {key} is {record.get(key)!r}, these descriptors need {want[key]!r}"
    try:
        data = path.read_bytes()
    except OSError as exc:
        return None, f"{path.name} is unreadable ({exc})"
    if hashlib.sha256(data).hexdigest() != record.get("index_sha256") or len(data) != record.get("index_bytes"):
        return None, f"{path.name} is corrupt: its content does not match the SHA-256 in {rec_path.name}"
    try:
        raw = faiss.deserialize_index(np.frombuffer(data, dtype=np.uint8))
    except RuntimeError as exc:
        return None, f"{path.name} is corrupt: FAISS cannot read it ({str(exc).splitlines()[0][:200]})"
    index = ApproximateIndex(raw, str(record["factory"]), float(record.get("build_s", 0.0)))
    n, dim = descriptors.shape
    if index.ntotal != n or index.dim != dim:
        return None, f"{path.name} is corrupt: it holds {index.ntotal} x {index.dim}, the map {n} x {dim}"
    probe = np.linspace(0, n - 1, min(SELF_CHECK, n)).astype(np.int64)
    found = index.candidates(descriptors[probe], min(n, 50))
    if not all(p in row for p, row in zip(probe, found, strict=True)):
        return None, f"{path.name} is corrupt: it does not find the keyframes' own descriptors"
    return index, f"read {path.name}"
