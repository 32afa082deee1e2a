"""`rll eval place-recognition --map MAP --query SESSION --json FILE` (docs/contracts.md §3).

Recall@1 at `--threshold` (3 m) for L2L, R2R and R2L, Scan Context and the shared embedding in one
run, plus the sequence (`--sequence`) and verification (`--verify-every`) rows: the pipeline is
`evaluation.place_recognition.PlaceRecognitionPipeline` (its docstring defines every row). Prints
a table like the paper's Table I and per-query latency, optionally the descriptor search time on
synthetic databases (`--scaling-km`, exact and approximate); `--search` picks the keyframe
descriptor search (auto, exact, approximate); writes the JSON and a recall-vs-distance-threshold PNG.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from radar_lidar_loc.errors import BadInputError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--map", required=True, type=Path, help="map store directory (rll build-map)")
    p.add_argument("--query", required=True, type=Path, help="query session bag (another drive of the same place)")
    p.add_argument("--json", required=True, type=Path, help="results JSON to write")
    p.add_argument("--weights", type=Path, default=None, help="place-recognition weights (default: shipped)")
    p.add_argument("--threshold", type=float, default=3.0, help="hit distance (m), default 3")
    p.add_argument("--plot", type=Path, default=None, help="recall-vs-threshold PNG (default: next to --json)")
    p.add_argument("--max-queries", type=int, default=0, help="use at most this many radar queries (0 = all)")
    p.add_argument("--scaling-km", type=float, default=100.0,
                   help="also time the descriptor search (exact, and approximate when FAISS is installed) on "
                        "synthetic databases of 1, 10 and this many km of keyframes (0 = skip)")
    p.add_argument("--search", choices=("auto", "exact", "approximate"), default="auto",
                   help="keyframe descriptor search: auto (approximate from localizer.approximate_min_keyframes "
                        "keyframes on, when FAISS is installed), exact, or approximate (FAISS)")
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


def run(args: argparse.Namespace) -> int:
    from radar_lidar_loc.datasets import Session
    from radar_lidar_loc.evaluation.place_recognition import (
        PlaceRecognitionEvalConfig,
        PlaceRecognitionPipeline,
        search_scaling,
    )
    from radar_lidar_loc.mapping import MapStore

    out: Path = args.json
    plot = args.plot or out.with_name(out.stem + "_recall.png")
    for p in (out, plot):
        if p.exists() and not args.force:
            raise BadInputError(f"{p} exists: pass --force to overwrite it")
    cfg = PlaceRecognitionEvalConfig(threshold_m=args.threshold, max_queries=args.max_queries,
                                     verify_every=args.verify_every, sequence=args.sequence,
                                     sequence_step=args.sequence_step, weights=str(args.weights or ""),
                                     tracking_weights=str(args.tracking_weights or ""), search=args.search)
    if not args.query.exists():
        raise BadInputError(f"query session {args.query} does not exist")
    result = PlaceRecognitionPipeline(MapStore(args.map), Session(args.query), cfg).run()
    print(result.summary_line(), file=sys.stderr)
    result.write(out, plot)
    print(result.table())
    if args.scaling_km > 0:
        for km, b in search_scaling(result.descriptor_dim, args.scaling_km, cfg.lidar_query_spacing_m):
            e = b["exact"]
            line = (f"descriptor search, synthetic {km:g} km database ({b['n_database']} keyframes, "
                    f"{e['memory_mb']:.0f} MB): exact median {e['median_ms']:.2f} ms, p95 {e['p95_ms']:.2f} ms")
            if "approximate" in b:
                a = b["approximate"]
                line += (f"; approximate median {a['median_ms']:.2f} ms, p95 {a['p95_ms']:.2f} ms, top-1 as exact "
                         f"{a['top1_agree_pct']:.1f} %, {a['bytes_per_keyframe']:.0f} B/keyframe, built in "
                         f"{a['build_s']:.1f} s")
            print(line)
    print(f"wrote {out} and {plot}")
    return 0
