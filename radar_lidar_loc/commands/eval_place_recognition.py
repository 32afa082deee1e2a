"""`rll eval place-recognition --map MAP --query SESSION --json FILE` (DESIGN.md contract 3).

Database: the map drive's keyframes (lidar submap images for L2L and R2L, the map drive's radar
ring x sector images for R2R). Queries: the query drive's radar scans (R2R, R2L) and its lidar
submaps at keyframe spacing (L2L). A query is a hit when its top-1 database entry lies within
`--threshold` (3 m) of the query's ground-truth position; queries with no database entry within
the threshold are left out (and counted). Scan Context and the shared embedding run on the same
queries in the same run. Prints a table like the paper's Table I and per-query latency; writes
the JSON of contract 3 and a recall-vs-distance-threshold PNG.

Sequences (`--sequence N`, default 12, every `--sequence-step` 3rd scan): each radar query is also
localized from itself and the N - 1 earlier scans, linked by the query drive's wheel odometry
(`place_recognition.sequence.SequenceLocalizer`); its top-1 counts as for R2L, and the JSON's
additional `sequence` key holds it with the share of confident answers and their precision. With
`--verify-every N` too, every N-th sequence query is also answered as the global_localizer node
answers when odometry flows: the sequence's answer checked by the tracking matcher, which
de-skews the scan with the odometry's velocity (`SequenceLocalizer.localize(scan=..., velocity=...)`),
in `sequence.verified` (row `R2L+sv`).

Verification (`--verify-every N`): every N-th radar query is also localized the way the
global_localizer node does by default: the embedding's top candidates are checked with the tracking
matcher against the map (`GlobalLocalizer` with a tracking `Localizer` as verifier) and only a
verified place is an answer. Its Recall@1 counts refusals as misses; it is reported with the share
of queries answered and the precision of the answers, in the JSON's additional `verification` key.

Scan Context images: lidar = max point height per cell (the original); radar = mean intensity
per cell. For R2L the table also shows Scan Context on the lidar occupancy image (the variant with
the same input as the network); the JSON's `scan_context` holds the max-height numbers.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from radar_lidar_loc.errors import BadInputError

MODES = ("L2L", "R2R", "R2L")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--map", required=True, type=Path, help="map store directory (rll build-map)")
    p.add_argument("--query", required=True, type=Path, help="query session bag (another drive of the same place)")
    p.add_argument("--json", required=True, type=Path, help="results JSON to write")
    p.add_argument("--weights", type=Path, default=None, help="place-recognition weights (default: shipped)")
    p.add_argument("--threshold", type=float, default=3.0, help="hit distance (m), default 3")
    p.add_argument("--plot", type=Path, default=None, help="recall-vs-threshold PNG (default: next to --json)")
    p.add_argument("--max-queries", type=int, default=0, help="use at most this many radar queries (0 = all)")
    p.add_argument("--scaling-km", type=float, default=100.0,
                   help="also time the exact descriptor search on a synthetic database of this many km of "
                        "keyframes (0 = skip)")
    p.add_argument("--verify-every", type=int, default=4,
                   help="also run R2L with verification by the tracking matcher on every N-th radar query "
                        "(0 = skip; ~1 s per query)")
    p.add_argument("--sequence", type=int, default=12,
                   help="also run R2L on sequences of this many radar scans linked by the query drive's "
                        "odometry (0 = skip; place_recognition/sequence.py)")
    p.add_argument("--sequence-step", type=int, default=3, help="scans between two used scans of a sequence")
    p.add_argument("--tracking-weights", type=Path, default=None,
                   help="tracking weights for the verification (default: shipped)")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")


def _radar_queries(session, max_queries: int, rings: int, sectors: int, max_range_m: float):
    """(positions (Q, 2), images (Q, R, S), scans' conversion ms, stamps ns (Q,)) of the query drive's
    radar scans with ground truth."""
    from tqdm import tqdm


    xy, imgs, conv_ms, stamps = [], [], [], []
    n = len(session)
    step = max(1, math.ceil(n / max_queries)) if max_queries > 0 else 1
    for i, frame in enumerate(tqdm(session.radar_frames(), total=n, desc="query radar scans", file=sys.stderr)):
        if i % step or frame.gt is None:
            continue
        t0 = time.perf_counter()
        img = frame.scan.to_ring_sector(rings, sectors, max_range_m)
        conv_ms.append((time.perf_counter() - t0) * 1e3)
        # The query's position is the radar's; the map keyframes are base_link poses.
        b2r = session.info.base_to_radar
        pr = frame.gt @ b2r
        xy.append((pr.x, pr.y))
        imgs.append(img)
        stamps.append(frame.stamp_ns)
    return (np.asarray(xy, dtype=np.float64).reshape(-1, 2), np.asarray(imgs, dtype=np.float32), np.asarray(conv_ms),
            np.asarray(stamps, dtype=np.int64))


def _lidar_queries(session_path: Path, spacing_m: float):
    """(positions (Q, 2), occupancy (Q, R, S), max height (Q, R, S)) of the query drive's lidar submaps.

    The query drive is put through the same map builder as the database (into a temporary
    directory), so its submaps are made exactly as the keyframes were.
    """
    import tempfile

    from radar_lidar_loc.mapping import MapBuildConfig, MapStore, build_map

    with tempfile.TemporaryDirectory(prefix="rll_eval_pr_") as tmp:
        qmap = Path(tmp) / "query_map"
        build_map(session_path, qmap, MapBuildConfig(keyframe_spacing_m=spacing_m), progress=True)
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


def _embedding(model, db_desc: np.ndarray, q_imgs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Top-1 index per query and per-query ms (network + descriptor + exact search)."""
    from radar_lidar_loc.place_recognition.index import DescriptorIndex

    index = DescriptorIndex(db_desc)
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


def _verification(gl, session, args, db_xy: np.ndarray) -> dict:
    """R2L with verification on every `args.verify_every`-th radar query (module docstring);
    `gl` has the tracking verifier."""
    from scipy.spatial import cKDTree
    from tqdm import tqdm

    e = session.info.base_to_radar
    th = args.threshold
    db_tree = cKDTree(db_xy)
    hits = answered = n = 0
    ms = []
    frames = session.radar_frames()
    for i, frame in enumerate(tqdm(frames, total=len(session), desc="R2L with verification", file=sys.stderr)):
        if i % args.verify_every or frame.gt is None:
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
    return {**_verified_summary(hits, answered, n, args.verify_every, ms),
            "candidates": gl.verifier.cfg.verify_candidates}


def _sequence(gl, session, args, stamps: np.ndarray, imgs: np.ndarray, xy: np.ndarray, keep: np.ndarray) -> dict:
    """R2L from sequences of radar scans linked by the query drive's odometry (module docstring).

    Every radar scan (in drive order) enters the sequence; the queries are the scans with a
    keyframe within the threshold once a whole sequence lies behind them. When `gl` has a verifier,
    every `args.verify_every`-th query is also answered with the verification (key `verified`).
    """
    from radar_lidar_loc.datasets.session import TOPIC_ODOM
    from radar_lidar_loc.geometry import Pose2, interpolate_poses, velocity_around
    from radar_lidar_loc.place_recognition.sequence import VELOCITY_WINDOW_S, SequenceConfig, SequenceLocalizer

    if not session.has(TOPIC_ODOM):
        raise BadInputError(f"query session {args.query} has no /odom for the sequence evaluation: pass --sequence 0")
    o_st, o_poses, _ = session.odometry()
    odo = interpolate_poses(o_st, o_poses, stamps)

    def odom_at(stamp_ns: int) -> Pose2:
        return Pose2.from_array(interpolate_poses(o_st, o_poses, np.array([stamp_ns]))[0])

    seq = SequenceLocalizer(gl, SequenceConfig(scans=args.sequence, step=args.sequence_step))
    e = session.info.base_to_radar
    verify_every = args.verify_every if gl.verifier is not None else 0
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
        hit = _hit(gp.pose @ e, xy[i], args.threshold)
        hits += hit
        if gp.confident:
            answered += 1
            right += hit
        if verify_every and (n - 1) % verify_every == 0:
            if frame.stamp_ns != stamps[i]:
                raise BadInputError(f"query session {args.query}: radar frames changed while being read")
            velocity = velocity_around(odom_at, int(stamps[i]), VELOCITY_WINDOW_S)
            vp = seq.localize(e, scan=frame.scan, velocity=velocity)
            v_ms.append(vp.query_ms)
            if vp.confident:
                v_answered += 1
                v_hits += _hit(vp.pose @ e, xy[i], args.threshold)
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
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, path)


def run(args: argparse.Namespace) -> int:
    from radar_lidar_loc.datasets import Session
    from radar_lidar_loc.mapping import MapStore
    from radar_lidar_loc.place_recognition.localizer import EmbeddingModel, GlobalLocalizer

    out: Path = args.json
    plot = args.plot or out.with_name(out.stem + "_recall.png")
    for p in (out, plot):
        if p.exists() and not args.force:
            raise BadInputError(f"{p} exists: pass --force to overwrite it")
    if args.verify_every < 0:
        raise BadInputError(f"--verify-every must be >= 0, got {args.verify_every}")
    if not args.threshold > 0:
        raise BadInputError(f"--threshold must be positive, got {args.threshold}")
    if args.sequence and args.max_queries:
        raise BadInputError("the sequence evaluation needs every radar scan: drop --max-queries or pass --sequence 0")
    if args.sequence < 0 or args.sequence == 1 or args.sequence_step < 1:
        raise BadInputError(f"--sequence must be 0 or >= 2 and --sequence-step >= 1, got {args.sequence} and "
                            f"{args.sequence_step}")
    if not args.query.exists():
        raise BadInputError(f"query session {args.query} does not exist")
    store = MapStore(args.map)
    kd = store.keyframe_data()
    db_xy = kd.poses[:, :2]
    spacing = 2.0

    session = Session(args.query)
    # The lidar database's descriptors come through the map store's cache (keyed by weights hash);
    # the verifier (a tracking Localizer on the map) is used only by the verified rows.
    verifier = None
    if args.verify_every:
        from radar_lidar_loc.tracking.localizer import Localizer, LocalizerConfig

        verifier = Localizer(store, LocalizerConfig(weights=str(args.tracking_weights or "")),
                             base_to_radar=session.info.base_to_radar)
    gl = GlobalLocalizer(store, args.weights, verifier=verifier)
    model: EmbeddingModel = gl.model
    cfg = model.config
    if kd.occupancy.shape[1:] != (cfg.rings, cfg.sectors):
        raise BadInputError(f"map keyframe images are {kd.occupancy.shape[1:]}, the weights expect "
                            f"{(cfg.rings, cfg.sectors)}")
    _, radar_db_desc = model.describe(kd.radar)

    r_xy, r_img, conv_ms, r_stamps = _radar_queries(session, args.max_queries, cfg.rings, cfg.sectors, cfg.max_range_m)
    l_xy, l_occ, l_mh = _lidar_queries(args.query, spacing)
    if len(r_xy) == 0:
        raise BadInputError(f"query session {args.query} has no radar scans with ground truth")

    th = args.threshold
    r_keep = _nearest_db_distance(r_xy, db_xy) <= th
    l_keep = _nearest_db_distance(l_xy, db_xy) <= th if len(l_xy) else np.zeros(0, bool)
    sequence = _sequence(gl, session, args, r_stamps, r_img, r_xy, r_keep) if args.sequence else None
    r_xy, r_img, conv_ms = r_xy[r_keep], r_img[r_keep], conv_ms[r_keep]
    l_xy, l_occ, l_mh = l_xy[l_keep], l_occ[l_keep], l_mh[l_keep]
    print(f"database {len(db_xy)} keyframes; queries: {len(r_xy)} radar ({int((~r_keep).sum())} without a "
          f"keyframe within {th} m left out), {len(l_xy)} lidar submaps", file=sys.stderr)

    def err(idx, q_xy):
        return np.linalg.norm(db_xy[idx] - q_xy, axis=1)

    results: dict = {"scan_context": {}, "shared_embedding": {}}
    curves: dict = {m: {} for m in MODES}
    latency: dict = {}
    sc_r2l_occ = None
    # Scan Context
    if len(l_xy):
        i, _ = _scan_context(kd.max_height, l_mh)
        curves["L2L"]["Scan Context"] = err(i, l_xy)
    i, ms_sc_r2r = _scan_context(kd.radar, r_img)
    curves["R2R"]["Scan Context"] = err(i, r_xy)
    i, ms_sc = _scan_context(kd.max_height, r_img)
    curves["R2L"]["Scan Context"] = err(i, r_xy)
    i, _ = _scan_context(kd.occupancy, r_img)
    curves["R2L"]["Scan Context (occupancy)"] = sc_r2l_occ = err(i, r_xy)
    latency["scan_context"] = ms_sc + conv_ms
    # Shared embedding
    if len(l_xy):
        i, _ = _embedding(model, gl.index.descriptors, l_occ)
        curves["L2L"]["Shared embedding"] = err(i, l_xy)
    i, _ = _embedding(model, radar_db_desc, r_img)
    curves["R2R"]["Shared embedding"] = err(i, r_xy)
    i, ms_se = _embedding(model, gl.index.descriptors, r_img)
    curves["R2L"]["Shared embedding"] = err(i, r_xy)
    latency["shared_embedding"] = ms_se + conv_ms

    for mode in MODES:
        results["scan_context"][mode] = round(_recall(curves[mode].get("Scan Context", np.zeros(0)), th), 2)
        results["shared_embedding"][mode] = round(_recall(curves[mode].get("Shared embedding", np.zeros(0)), th), 2)
    doc = {
        "threshold_m": float(th),
        "n_database": int(len(db_xy)),
        "n_queries": int(len(r_xy)),
        "methods": results,
        "query_ms": {k: round(float(np.median(v)), 3) for k, v in latency.items()},
    }
    if sequence is not None:
        doc["sequence"] = sequence
    verification = _verification(gl, session, args, db_xy) if args.verify_every else None
    if verification is not None:
        doc["verification"] = verification
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n")
    os.replace(tmp, out)
    _plot(curves, plot, th)

    name = session.info.provenance.get("world", args.query.name) if isinstance(session.info.provenance, dict) else ""
    print(f"\nRecall@1 (%) at {th:g} m, multi-session place recognition ({name})")
    print(f"{'':6}{'Scan Context':>14}{'Shared Embedding':>18}   queries")
    counts = {"L2L": len(l_xy), "R2R": len(r_xy), "R2L": len(r_xy)}
    for mode in MODES:
        print(f"{mode:6}{results['scan_context'][mode]:>14.2f}{results['shared_embedding'][mode]:>18.2f}   "
              f"{counts[mode]}")
    print(f"{'R2L*':6}{_recall(sc_r2l_occ, th):>14.2f}{'':>18}   (* Scan Context on lidar occupancy)")
    if sequence is not None:
        q = sequence
        print(f"{'R2L+s':6}{'':>14}{q['R2L']:>18.2f}   {q['queries']} (+s: sequences of {q['scans']} scans every "
              f"{q['step']}, {q['span_s']:.1f} s, linked by odometry; confident {q['answered_pct']:.1f}%, precision "
              f"{q['precision_pct']:.1f}%, median {q['query_ms']:.1f} ms)")
        if "verified" in q:
            v = q["verified"]
            print(f"{'R2L+sv':6}{'':>14}{v['R2L']:>18.2f}   {v['queries']} (+sv: every {v['every']}th sequence answer "
                  f"checked by the tracking matcher, as the node does; answered {v['answered_pct']:.1f}%, precision "
                  f"{v['precision_pct']:.1f}%, median {v['query_ms']:.0f} ms)")
    if verification is not None:
        v = verification
        print(f"{'R2L+v':6}{'':>14}{v['R2L']:>18.2f}   {v['queries']} (+v: top {v['candidates']} verified by the "
              f"tracking matcher; answered {v['answered_pct']:.1f}%, precision {v['precision_pct']:.1f}%, "
              f"median {v['query_ms']:.0f} ms)")
    for k, v in latency.items():
        print(f"query latency {k}: median {np.median(v):.2f} ms, p95 {np.percentile(v, 95):.2f} ms "
              f"(incl. radar ring x sector {np.median(conv_ms):.2f} ms)")
    if args.scaling_km > 0:
        from radar_lidar_loc.place_recognition.index import benchmark_search

        dim = gl.index.dim
        for km in sorted({1.0, 10.0, float(args.scaling_km)}):
            b = benchmark_search(int(km * 1000.0 / spacing), dim)
            print(f"descriptor search, synthetic {km:g} km database ({int(b['n_database'])} keyframes, "
                  f"{b['memory_mb']:.0f} MB): median {b['median_ms']:.2f} ms, p95 {b['p95_ms']:.2f} ms")
    print(f"wrote {out} and {plot}")
    return 0
