"""`make bench`: per-stage timings of what the package does, as a table and as JSON.

Every benchmark reports the median (and p95) over repeated runs on this machine, in milliseconds,
with the machine and date recorded beside the numbers. Benchmarks register with `@bench(name)`;
each returns a dict of named timings (ms) and optional extra values (printed after the timing as
key=value).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from radar_lidar_loc.atomic_files import write_json
from radar_lidar_loc.sample_data import OXFORD_SAMPLE

REPO = Path(__file__).resolve().parents[1]
OXFORD = OXFORD_SAMPLE / "radar"
BENCHES: list[tuple[str, Callable[[], dict]]] = []


def bench(name: str):
    def deco(fn):
        BENCHES.append((name, fn))
        return fn
    return deco


def timeit(fn: Callable[[], object], repeat: int = 20, warmup: int = 2) -> dict:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return {"median_ms": statistics.median(times), "p95_ms": float(np.percentile(times, 95)), "n": repeat}


@bench("radar")
def bench_radar() -> dict:
    from radar_lidar_loc.radar import PolarScan, decode_image

    paths = sorted(OXFORD.glob("*.png"))
    scan = PolarScan.from_oxford_png(paths[0])
    raw = scan.to_oxford_array()
    data = raw.tobytes()
    return {
        "decode Image bytes -> PolarScan": timeit(lambda: decode_image("mono8", raw.shape[0], raw.shape[1],
                                                                       raw.shape[1], data, "oxford")),
        "read Oxford PNG": timeit(lambda: PolarScan.from_oxford_png(paths[0]), repeat=10),
        "to_cartesian 501 px @ 0.25 m": timeit(lambda: scan.to_cartesian(0.25, 501)),
        "to_cartesian 256 px @ 0.5 m": timeit(lambda: scan.to_cartesian(0.5, 256)),
        "motion_compensated": timeit(lambda: scan.motion_compensated(10.0, 0.0, 0.1), repeat=5),
        "to_ring_sector 40x120 @ 80 m": timeit(lambda: scan.to_ring_sector()),
    }


def _load_extra_benches() -> None:
    """Benchmarks of later stages live beside their code as `bench_*` functions in scripts/benches/."""
    extra = REPO / "scripts" / "benches"
    if not extra.is_dir():
        return
    sys.path.insert(0, str(extra.parent))
    for f in sorted(extra.glob("bench_*.py")):
        mod = __import__(f"benches.{f.stem}", fromlist=["register"])
        mod.register(bench, timeit)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--json", default="runs/bench.json")
    ap.add_argument("--only", nargs="*", help="run only these benchmark groups")
    args = ap.parse_args()
    from radar_lidar_loc.nn.weights import set_threads

    set_threads()
    _load_extra_benches()
    results: dict = {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.processor() or platform.platform()}",
        "python": platform.python_version(),
        "groups": {},
    }
    print(f"benchmarks on {results['machine']} at {results['date']}")
    print(f"{'group':<18} {'stage':<52} {'median ms':>10} {'p95 ms':>10}")
    for name, fn in BENCHES:
        if args.only and name not in args.only:
            continue
        out = fn()
        results["groups"][name] = out
        for stage, r in out.items():
            if isinstance(r, dict) and "median_ms" in r:
                # Figures beside the timings (recall, memory, build time) follow them as key=value.
                extra = "  ".join(f"{k}={v}" for k, v in r.items() if k not in ("median_ms", "p95_ms", "n"))
                print(f"{name:<18} {stage:<52} {r['median_ms']:>10.2f} {r['p95_ms']:>10.2f}  {extra}".rstrip())
            else:
                print(f"{name:<18} {stage:<52} {json.dumps(r):>21}")
    path = Path(args.json)
    write_json(path, results)
    print(f"saved {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
