"""The offline place-recognition pipeline: Recall@1 of Scan Context and the shared embedding.

`PlaceRecognitionPipeline(store, session, PlaceRecognitionEvalConfig()).run()` is what
`rll eval place-recognition` runs; `PlaceRecognitionResult.to_json()` is its JSON (docs/contracts.md
§3 plus `sequence` and `verification`), `.write` writes it and the recall plot, `.table`
is the printed Table I. One module of ~480 lines on purpose: it defines every row of that table,
and the rows share their queries, database and hit rule.

Database: the map drive's keyframes (lidar submap images for L2L and R2L, the map drive's radar
ring x sector images for R2R). Queries: the query drive's radar scans (R2R, R2L) and its lidar
submaps at keyframe spacing (L2L, made by the same map builder). A query is a hit when its top-1
lies within `threshold_m` (3 m) of its true position; queries with no keyframe that close are left
out (and counted). Positions are in the map frame (m): a radar query's is the radar's (ground
truth @ base_to_radar), a keyframe's and a lidar query's is base_link's. Scan Context images:
lidar = max point height per cell (the original); radar = mean intensity per cell; row R2L* is
Scan Context on the lidar occupancy image (the network's input; the JSON holds max height).

Sequences (`sequence` N scans, every `sequence_step`-th): each radar query is also localized from
itself and the N - 1 earlier scans linked by the query drive's wheel odometry
(`place_recognition.sequence.SequenceLocalizer`; JSON `sequence`, row R2L+s), and with
`verify_every` M every M-th of them as the global_localizer node answers when odometry flows:
checked by the tracking matcher with the scan de-skewed by the odometry's velocity
(`sequence.verified`, row R2L+sv). Verification (`verify_every` M): every M-th radar query
localized as the node does by default, the embedding's top candidates checked by the tracker's
verifier, only a verified place an answer (JSON `verification`, row R2L+v); refusals count as
misses, the share answered and the answers' precision are reported beside.

One module, over 400 lines: the pipeline, its result (contract-3 JSON) and the per-method query
helpers it alone uses.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from radar_lidar_loc.errors import BadInputError

MODES = ("L2L", "R2R", "R2L")


@dataclass
class PlaceRecognitionEvalConfig:
    """What the pipeline runs (`rll eval place-recognition`'s options; module docstring).

    threshold_m: hit distance (m). max_queries: use at most this many radar queries, evenly
    spread (0 = all; the sequences need all). verify_every: the verified rows on every N-th
    query (0 = none). sequence, sequence_step: scans per sequence (0 = none, else >= 2) and scans
    between two used ones. weights, tracking_weights: place-recognition and tracking weights
    ("" = the shipped ones). lidar_query_spacing_m: spacing (m) of the query drive's lidar
    submaps (the map builder's keyframe spacing). search: the shared embedding's keyframe
    descriptor search (`GlobalLocalizerConfig.search`: auto, exact or approximate), for every row
    that searches descriptors (L2L, R2R, R2L, the sequence and the verification).
    """

    threshold_m: float = 3.0
    max_queries: int = 0
    verify_every: int = 4
    sequence: int = 12
    sequence_step: int = 3
    weights: str = ""
    tracking_weights: str = ""
    lidar_query_spacing_m: float = 2.0
    search: str = "auto"

    def __post_init__(self) -> None:
        # The messages name the command's options: that is where these values come from.
        if self.verify_every < 0:
            raise BadInputError(f"--verify-every must be >= 0, got {self.verify_every}")
        if not self.threshold_m > 0:
            raise BadInputError(f"--threshold must be positive, got {self.threshold_m}")
        if self.sequence and self.max_queries:
            raise BadInputError("the sequence evaluation needs every radar scan: drop --max-queries or pass "
                                "--sequence 0")
        if self.sequence < 0 or self.sequence == 1 or self.sequence_step < 1:
            raise BadInputError(f"--sequence must be 0 or >= 2 and --sequence-step >= 1, got {self.sequence} and "
                                f"{self.sequence_step}")
        if not self.lidar_query_spacing_m > 0:
            raise BadInputError(f"lidar_query_spacing_m must be positive, got {self.lidar_query_spacing_m}")
        from radar_lidar_loc.place_recognition.index import SEARCH_MODES

        if self.search not in SEARCH_MODES:
            raise BadInputError(f"--search must be one of {', '.join(SEARCH_MODES)}, got {self.search!r}")


@dataclass
class PlaceRecognitionResult:
    """The pipeline's output.

    name: the query drive's world (or directory name); queries: mode -> queries used;
    radar_left_out: radar queries without a keyframe within the threshold; recall: method ->
    mode -> Recall@1 (%); curves: mode -> label -> per-query top-1 distance (m) to the truth;
    latency_ms: method -> per-query time (ms, radar conversion included); conversion_ms: per
    radar query, its ring x sector image; scan_context_occupancy_r2l: Recall@1 (%) of Scan Context
    on the lidar occupancy image (row R2L*); sequence, verification: the additions (None when
    not run); descriptor_dim: the embedding's descriptor length; search: the keyframe descriptor
    search used ('exact' or 'approximate'), search_note: which and why (`index.open_index`).
    """

    name: str
    threshold_m: float
    n_database: int
    queries: dict[str, int]
    radar_left_out: int
    recall: dict[str, dict[str, float]]
    curves: dict[str, dict[str, np.ndarray]]
    latency_ms: dict[str, np.ndarray]
    conversion_ms: np.ndarray
    scan_context_occupancy_r2l: float
    sequence: dict | None
    verification: dict | None
    descriptor_dim: int
    search: str = "exact"
    search_note: str = ""

    def to_json(self) -> dict:
        """The JSON of `rll eval place-recognition` (contract 3, `sequence`, `verification`)."""
        doc = {
            "threshold_m": float(self.threshold_m),
            "n_database": int(self.n_database),
            "n_queries": int(self.queries["R2L"]),
            "search": self.search,
            "methods": self.recall,
            "query_ms": {k: round(float(np.median(v)), 3) for k, v in self.latency_ms.items()},
        }
        if self.sequence is not None:
            doc["sequence"] = self.sequence
        if self.verification is not None:
            doc["verification"] = self.verification
        return doc

    def write(self, json_path: Path, plot_path: Path) -> None:
        """The JSON, then the recall-vs-threshold PNG (one panel per mode, 0-25 m)."""
        from radar_lidar_loc.atomic_files import write_json

        write_json(json_path, self.to_json())
        _plot(self.curves, plot_path, self.threshold_m)

    def summary_line(self) -> str:
        """Database and query counts, in one line."""
        return (f"database {self.n_database} keyframes; queries: {self.queries['R2L']} radar ({self.radar_left_out} "
                f"without a keyframe within {self.threshold_m} m left out), {self.queries['L2L']} lidar submaps")

    def table(self) -> str:
        """Table I (Recall@1 per mode and method, and the added rows) and the query latencies."""
        th, results = self.threshold_m, self.recall
        lines = ["", f"Recall@1 (%) at {th:g} m, multi-session place recognition ({self.name})",
                 f"{'':6}{'Scan Context':>14}{'Shared Embedding':>18}   queries"]
        for mode in MODES:
            lines.append(f"{mode:6}{results['scan_context'][mode]:>14.2f}{results['shared_embedding'][mode]:>18.2f}   "
                         f"{self.queries[mode]}")
        lines.append(f"{'R2L*':6}{self.scan_context_occupancy_r2l:>14.2f}{'':>18}   "
                     "(* Scan Context on lidar occupancy)")
        if self.sequence is not None:
            q = self.sequence
            lines.append(f"{'R2L+s':6}{'':>14}{q['R2L']:>18.2f}   {q['queries']} (+s: sequences of {q['scans']} scans "
                         f"every {q['step']}, {q['span_s']:.1f} s, linked by odometry; confident "
                         f"{q['answered_pct']:.1f}%, precision {q['precision_pct']:.1f}%, median "
                         f"{q['query_ms']:.1f} ms)")
            if "verified" in q:
                v = q["verified"]
                lines.append(f"{'R2L+sv':6}{'':>14}{v['R2L']:>18.2f}   {v['queries']} (+sv: every {v['every']}th "
                             f"sequence answer checked by the tracking matcher, as the node does; answered "
                             f"{v['answered_pct']:.1f}%, precision {v['precision_pct']:.1f}%, median "
                             f"{v['query_ms']:.0f} ms)")
        if self.verification is not None:
            v = self.verification
            lines.append(f"{'R2L+v':6}{'':>14}{v['R2L']:>18.2f}   {v['queries']} (+v: top {v['candidates']} verified "
                         f"by the tracking matcher; answered {v['answered_pct']:.1f}%, precision "
                         f"{v['precision_pct']:.1f}%, median {v['query_ms']:.0f} ms)")
        if self.search_note:
            lines.append(f"descriptor search: {self.search_note}")
        for k, v in self.latency_ms.items():
            lines.append(f"query latency {k}: median {np.median(v):.2f} ms, p95 {np.percentile(v, 95):.2f} ms "
                         f"(incl. radar ring x sector {np.median(self.conversion_ms):.2f} ms)")
        return "\n".join(lines)


class PlaceRecognitionPipeline:
    """Every query of one session against one map store's keyframes (module docstring).

    store: the lidar map (`mapping.MapStore`, its keyframes the database); session: the query
    drive (`datasets.Session` with radar, ground truth, lidar for L2L, /odom for the sequences).
    """

    def __init__(self, store, session, config: PlaceRecognitionEvalConfig | None = None) -> None:
        self.store, self.session = store, session
        self.config = config or PlaceRecognitionEvalConfig()

    def run(self, progress: bool = True) -> PlaceRecognitionResult:
        """Run every row; progress bars on stderr."""
        from radar_lidar_loc.place_recognition.index import open_index
        from radar_lidar_loc.place_recognition.localizer import EmbeddingModel, GlobalLocalizer, GlobalLocalizerConfig

        cfg, store, session = self.config, self.store, self.session
        kd = store.keyframe_data()
        db_xy = kd.poses[:, :2]
        # The lidar database's descriptors come through the map store's cache (keyed by weights hash);
        # the verifier (the tracker's, on the map) is used only by the verified rows.
        verifier = None
        if cfg.verify_every:
            from radar_lidar_loc.tracking.localizer import LocalizerConfig, make_verifier

            verifier = make_verifier(store, LocalizerConfig(weights=cfg.tracking_weights),
                                     session.info.base_to_radar)
        gl_cfg = GlobalLocalizerConfig(search=cfg.search)
        gl = GlobalLocalizer(store, cfg.weights or None, gl_cfg, verifier=verifier)
        model: EmbeddingModel = gl.model
        mcfg = model.config
        if kd.occupancy.shape[1:] != (mcfg.rings, mcfg.sectors):
            raise BadInputError(f"map keyframe images are {kd.occupancy.shape[1:]}, the weights expect "
                                f"{(mcfg.rings, mcfg.sectors)}")
        _, radar_db_desc = model.describe(kd.radar)
        # R2R's database (the map drive's radar images) is searched the same way, in memory.
        radar_index = open_index(radar_db_desc, cfg.search, gl_cfg.approximate_min_keyframes,
                                 gl_cfg.approximate_rerank).index

        r_xy, r_img, conv_ms, r_stamps = _radar_queries(session, cfg.max_queries, mcfg.rings, mcfg.sectors,
                                                        mcfg.max_range_m, progress)
        l_xy, l_occ, l_mh = _lidar_queries(session.path, cfg.lidar_query_spacing_m, progress)
        if len(r_xy) == 0:
            raise BadInputError(f"query session {session.path} has no radar scans with ground truth")

        th = cfg.threshold_m
        r_keep = _nearest_db_distance(r_xy, db_xy) <= th
        l_keep = _nearest_db_distance(l_xy, db_xy) <= th if len(l_xy) else np.zeros(0, bool)
        sequence = (_sequence(gl, session, cfg, r_stamps, r_img, r_xy, r_keep) if cfg.sequence else None)
        r_xy, r_img, conv_ms = r_xy[r_keep], r_img[r_keep], conv_ms[r_keep]
        l_xy, l_occ, l_mh = l_xy[l_keep], l_occ[l_keep], l_mh[l_keep]

        def err(idx, q_xy):
            return np.linalg.norm(db_xy[idx] - q_xy, axis=1)

        curves: dict = {m: {} for m in MODES}
        latency: dict = {}
        # Scan Context
        if len(l_xy):
            i, _ = _scan_context(kd.max_height, l_mh)
            curves["L2L"]["Scan Context"] = err(i, l_xy)
        i, _ = _scan_context(kd.radar, r_img)
        curves["R2R"]["Scan Context"] = err(i, r_xy)
        i, ms_sc = _scan_context(kd.max_height, r_img)
        curves["R2L"]["Scan Context"] = err(i, r_xy)
        i, _ = _scan_context(kd.occupancy, r_img)
        curves["R2L"]["Scan Context (occupancy)"] = sc_r2l_occ = err(i, r_xy)
        latency["scan_context"] = ms_sc + conv_ms
        # Shared embedding
        if len(l_xy):
            i, _ = _embedding(model, gl.index, l_occ)
            curves["L2L"]["Shared embedding"] = err(i, l_xy)
        i, _ = _embedding(model, radar_index, r_img)
        curves["R2R"]["Shared embedding"] = err(i, r_xy)
        i, ms_se = _embedding(model, gl.index, r_img)
        curves["R2L"]["Shared embedding"] = err(i, r_xy)
        latency["shared_embedding"] = ms_se + conv_ms

        recall: dict = {"scan_context": {}, "shared_embedding": {}}
        for mode in MODES:
            recall["scan_context"][mode] = round(_recall(curves[mode].get("Scan Context", np.zeros(0)), th), 2)
            recall["shared_embedding"][mode] = round(_recall(curves[mode].get("Shared embedding", np.zeros(0)), th), 2)
        verification = _verification(gl, session, cfg, db_xy, progress) if cfg.verify_every else None
        prov = session.info.provenance
        name = prov.get("world", session.path.name) if isinstance(prov, dict) else ""
        return PlaceRecognitionResult(
            name=name, threshold_m=th, n_database=len(db_xy),
            queries={"L2L": len(l_xy), "R2R": len(r_xy), "R2L": len(r_xy)}, radar_left_out=int((~r_keep).sum()),
            recall=recall, curves=curves, latency_ms=latency, conversion_ms=conv_ms,
            scan_context_occupancy_r2l=_recall(sc_r2l_occ, th), sequence=sequence, verification=verification,
            descriptor_dim=gl.index.dim, search=gl.index.backend, search_note=gl.search_note)


def search_scaling(dim: int, max_km: float, spacing_m: float = 2.0,
                   approximate: bool = True) -> list[tuple[float, dict]]:
    """Descriptor search time on synthetic keyframe databases of 1, 10 and `max_km` km of keyframes
    every `spacing_m` (m), exact and (with `approximate` and FAISS installed) approximate: (km,
    `place_recognition.scaling.benchmark_search`'s figures) each."""
    from radar_lidar_loc.place_recognition.approximate import faiss_available
    from radar_lidar_loc.place_recognition.scaling import benchmark_search

    ann = approximate and faiss_available()
    return [(km, benchmark_search(int(km * 1000.0 / spacing_m), dim, approximate=ann))
            for km in sorted({1.0, 10.0, float(max_km)})]


# ----------------------------------------------------------------------------------- the rows
def _radar_queries(session, max_queries: int, rings: int, sectors: int, max_range_m: float, progress: bool):
    """(positions (Q, 2), images (Q, R, S), scans' conversion ms, stamps ns (Q,)) of the query drive's
    radar scans with ground truth."""
    from tqdm import tqdm

    xy, imgs, conv_ms, stamps = [], [], [], []
    n = len(session)
    step = max(1, math.ceil(n / max_queries)) if max_queries > 0 else 1
    b2r = session.info.base_to_radar
    for i, frame in enumerate(tqdm(session.radar_frames(), total=n, desc="query radar scans", file=sys.stderr,
                                   disable=not progress)):
        if i % step or frame.gt is None:
            continue
        t0 = time.perf_counter()
        img = frame.scan.to_ring_sector(rings, sectors, max_range_m)
        conv_ms.append((time.perf_counter() - t0) * 1e3)
        # The query's position is the radar's; the map keyframes are base_link poses.
        pr = frame.gt @ b2r
        xy.append((pr.x, pr.y))
        imgs.append(img)
        stamps.append(frame.stamp_ns)
    return (np.asarray(xy, dtype=np.float64).reshape(-1, 2), np.asarray(imgs, dtype=np.float32), np.asarray(conv_ms),
            np.asarray(stamps, dtype=np.int64))


def _lidar_queries(session_path: Path, spacing_m: float, progress: bool):
    """(positions (Q, 2), occupancy (Q, R, S), max height (Q, R, S)) of the query drive's lidar submaps.

    The query drive is put through the same map builder as the database (into a temporary
    directory), so its submaps are made exactly as the keyframes were.
    """
    import tempfile

    from radar_lidar_loc.mapping import MapBuildConfig, MapStore, build_map

    with tempfile.TemporaryDirectory(prefix="rll_eval_pr_") as tmp:
        qmap = Path(tmp) / "query_map"
        build_map(session_path, qmap, MapBuildConfig(keyframe_spacing_m=spacing_m), progress=progress)
        kd = MapStore(qmap).keyframe_data()
    return kd.poses[:, :2].copy(), kd.occupancy, kd.max_height


def _nearest_db_distance(q_xy: np.ndarray, db_xy: np.ndarray) -> np.ndarray:
    from scipy.spatial import cKDTree

    d, _ = cKDTree(db_xy).query(q_xy, k=1)
    return np.asarray(d)


def _scan_context(db_imgs: np.ndarray, q_imgs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Top-1 index per query and per-query ms (ring-key tree + column-shift search)."""
    from radar_lidar_loc.place_recognition.scan_context import ScanContextDatabase

    db = ScanContextDatabase(db_imgs)
    idx, ms = np.zeros(len(q_imgs), dtype=np.int64), np.zeros(len(q_imgs))
    for i, q in enumerate(q_imgs):
        t0 = time.perf_counter()
        idx[i] = db.query(q).index
        ms[i] = (time.perf_counter() - t0) * 1e3
    return idx, ms


def _embedding(model, index, q_imgs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Top-1 index per query and per-query ms (network + descriptor + search in `index`, a
    `place_recognition.index.DescriptorIndex`)."""
    idx, ms = np.zeros(len(q_imgs), dtype=np.int64), np.zeros(len(q_imgs))
    for i, q in enumerate(q_imgs):
        t0 = time.perf_counter()
        _, d = model.describe(q[None])
        idx[i] = index.search(d[0], 1)[0][0]
        ms[i] = (time.perf_counter() - t0) * 1e3
    return idx, ms


def _verified_summary(hits: int, answered: int, n: int, every: int, ms: list[float]) -> dict:
    """Recall (refusals count as misses), share answered and precision of verified answers (%)."""
    return {"R2L": round(100.0 * hits / n, 2), "answered_pct": round(100.0 * answered / n, 2),
            "precision_pct": round(100.0 * hits / answered, 2) if answered else float("nan"),
            "queries": n, "every": int(every), "query_ms": round(float(np.median(ms)), 1)}


def _verification(gl, session, cfg: PlaceRecognitionEvalConfig, db_xy: np.ndarray, progress: bool) -> dict:
    """R2L with verification on every `cfg.verify_every`-th radar query (module docstring);
    `gl` has the tracking verifier."""
    from scipy.spatial import cKDTree
    from tqdm import tqdm

    e = session.info.base_to_radar
    th = cfg.threshold_m
    db_tree = cKDTree(db_xy)
    hits = answered = n = 0
    ms = []
    frames = session.radar_frames()
    for i, frame in enumerate(tqdm(frames, total=len(session), desc="R2L with verification", file=sys.stderr,
                                   disable=not progress)):
        if i % cfg.verify_every or frame.gt is None:
            continue
        pr = frame.gt @ e
        if db_tree.query((pr.x, pr.y))[0] > th:
            continue  # no keyframe within the threshold: left out, as for the other rows
        gp = gl.localize(frame.scan, e)
        n += 1
        ms.append(gp.query_ms)
        if gp.confident:
            answered += 1
            hits += int(gp.pose.distance(frame.gt) <= th)
    if n == 0:
        raise BadInputError("no radar query for the verification: lower --verify-every")
    return {**_verified_summary(hits, answered, n, cfg.verify_every, ms),
            "candidates": gl.verifier.cfg.candidates}


def _sequence(gl, session, cfg: PlaceRecognitionEvalConfig, stamps: np.ndarray, imgs: np.ndarray, xy: np.ndarray,
              keep: np.ndarray) -> dict:
    """R2L from sequences of radar scans linked by the query drive's odometry (module docstring).

    Every radar scan (in drive order) enters the sequence; the queries are the scans with a
    keyframe within the threshold once a whole sequence lies behind them. When `gl` has a verifier,
    every `cfg.verify_every`-th query is also answered with the verification (key `verified`).
    """
    from radar_lidar_loc.datasets.session import TOPIC_ODOM
    from radar_lidar_loc.geometry import Pose2, interpolate_poses, velocity_around
    from radar_lidar_loc.place_recognition.sequence import VELOCITY_WINDOW_S, SequenceConfig, SequenceLocalizer

    if not session.has(TOPIC_ODOM):
        raise BadInputError(f"query session {session.path} has no /odom for the sequence evaluation: pass "
                            "--sequence 0")
    o_st, o_poses, _ = session.odometry()
    odo = interpolate_poses(o_st, o_poses, stamps)

    def odom_at(stamp_ns: int) -> Pose2:
        return Pose2.from_array(interpolate_poses(o_st, o_poses, np.array([stamp_ns]))[0])

    seq = SequenceLocalizer(gl, SequenceConfig(scans=cfg.sequence, step=cfg.sequence_step))
    e = session.info.base_to_radar
    verify_every = cfg.verify_every if gl.verifier is not None else 0
    # The same frames as `imgs`, for the polar scans the verifier matches (only read when verifying).
    frames = (f for f in session.radar_frames() if f.gt is not None) if verify_every else None
    hits = answered = right = n = 0
    v_hits = v_answered = 0
    ms, v_ms = [], []
    for i in range(len(imgs)):
        frame = next(frames) if frames is not None else None
        seq.add_image(imgs[i], Pose2.from_array(odo[i]))
        if not keep[i] or not seq.ready:
            continue
        gp = seq.localize(e)
        n += 1
        ms.append(gp.query_ms)
        hit = _hit(gp.pose @ e, xy[i], cfg.threshold_m)
        hits += hit
        if gp.confident:
            answered += 1
            right += hit
        if verify_every and (n - 1) % verify_every == 0:
            assert frame is not None  # the frames are read when verifying
            if frame.stamp_ns != stamps[i]:
                raise BadInputError(f"query session {session.path}: radar frames changed while being read")
            velocity = velocity_around(odom_at, int(stamps[i]), VELOCITY_WINDOW_S)
            vp = seq.localize(e, scan=frame.scan, velocity=velocity)
            v_ms.append(vp.query_ms)
            if vp.confident:
                v_answered += 1
                v_hits += _hit(vp.pose @ e, xy[i], cfg.threshold_m)
    if n == 0:
        raise BadInputError("no radar query has a whole sequence behind it: lower --sequence or --sequence-step")
    span = (seq.config.span - 1) * float(np.median(np.diff(stamps))) * 1e-9 if len(stamps) > 1 else 0.0
    return {"R2L": round(100.0 * hits / n, 2), "answered_pct": round(100.0 * answered / n, 2),
            "precision_pct": round(100.0 * right / answered, 2) if answered else float("nan"),
            "queries": n, "scans": seq.config.scans, "step": seq.config.step, "span_s": round(span, 2),
            "query_ms": round(float(np.median(ms)), 2),
            **({"verified": _verified_summary(v_hits, v_answered, len(v_ms), verify_every, v_ms)} if v_ms else {})}


def _hit(radar_pose, xy: np.ndarray, threshold_m: float) -> bool:
    """The radar pose (map frame) lies within threshold_m of the true radar position xy."""
    return math.hypot(radar_pose.x - xy[0], radar_pose.y - xy[1]) <= threshold_m


def _recall(err_m: np.ndarray, threshold: float) -> float:
    return float(100.0 * np.mean(err_m <= threshold)) if len(err_m) else float("nan")


def _plot(curves: dict, path: Path, threshold: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from radar_lidar_loc.atomic_files import save_figure

    th = np.linspace(0.0, 25.0, 101)
    fig, axes = plt.subplots(1, 3, figsize=(14, 4), sharey=True)
    for ax, mode in zip(axes, MODES, strict=True):
        for label, err in curves.get(mode, {}).items():
            ax.plot(th, [100.0 * np.mean(err <= t) if len(err) else np.nan for t in th], label=label)
        ax.axvline(threshold, color="grey", ls=":")
        ax.set_title(mode)
        ax.set_xlabel("distance threshold (m)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("Recall@1 (%)")
    axes[0].set_ylim(0, 100)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
