"""`make bench`: per-stage timings of what the package does, as a table and as JSON.

Every benchmark reports the median (and p95) over repeated runs on this machine, in milliseconds,
with the machine and date recorded beside the numbers. Benchmarks register with `@bench(name)`;
each returns a dict of named timings (ms) and optional extra values (printed after the timing as
key=value).

`--baseline REV` first runs the groups that use only the public API (`BASELINE_GROUPS`) on the
package as it was at git revision REV (a temporary worktree put first on PYTHONPATH, these same
benchmark scripts), then everything on the current code, and reports each figure of those groups
as a ratio current / REV: the previous implementation measured in the same run (`make bench`
passes the Makefile's BENCH_BASELINE). The JSON gets both; `--table` writes the README's speed
table (markdown) from the result.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from radar_lidar_loc.atomic_files import write_json
from radar_lidar_loc.sample_data import OXFORD_SAMPLE

REPO = Path(__file__).resolve().parents[1]
OXFORD = OXFORD_SAMPLE / "radar"
BENCHES: list[tuple[str, Callable[[], dict]]] = []
# Groups written against the public API only (Localizer, MapStore, Session, the node processes):
# they run unchanged on an earlier revision of the package (`--baseline`).
BASELINE_GROUPS = ("pipeline", "node_latency")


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


def _run_baseline(rev: str, groups: list[str]) -> dict:
    """Run `groups` of these benchmarks on the package at git revision `rev` -> their results."""
    with tempfile.TemporaryDirectory(prefix="rll-bench-baseline-") as tmp:
        tree = Path(tmp) / "tree"
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(tree), rev], check=True,
                       stdout=subprocess.DEVNULL)
        try:
            env = dict(os.environ)
            env["PYTHONPATH"] = os.pathsep.join([str(tree), *filter(None, [env.get("PYTHONPATH")])])
            out = Path(tmp) / "baseline.json"
            # cwd = the worktree: node processes started with `python -m` put their cwd first on
            # sys.path, so there they import the worktree's package too.
            subprocess.run([sys.executable, str(Path(__file__).resolve()), "--only", *groups, "--json", str(out)],
                           env=env, check=True, cwd=tree)
            return json.loads(out.read_text())
        finally:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(tree)], check=False,
                           stdout=subprocess.DEVNULL)


def _ratios(current: dict, baseline: dict) -> dict:
    """{group: {stage: {"median": new/old, "p95": new/old}}} for the stages timed in both runs."""
    out: dict = {}
    for g, stages in baseline.get("groups", {}).items():
        for stage, old in stages.items():
            new = current["groups"].get(g, {}).get(stage)
            if isinstance(old, dict) and isinstance(new, dict) and old.get("median_ms") and new.get("median_ms"):
                out.setdefault(g, {})[stage] = {"median": round(new["median_ms"] / old["median_ms"], 3),
                                                "p95": round(new["p95_ms"] / old["p95_ms"], 3)}
    return out


def _cell(r) -> str:
    if isinstance(r, dict) and "median_ms" in r:
        return f"{r['median_ms']:.1f} / {r['p95_ms']:.1f} ms"
    if isinstance(r, dict) and "resident_mb" in r:
        return f"{r['resident_mb']} MB (peak {r['peak_mb']} MB)"
    return json.dumps(r)


def speed_table(results: dict) -> str:
    """The README's speed table (markdown) from a bench result with a baseline."""
    base = results.get("baseline", {})
    lines = [f"`make bench`, {results['machine']}, {results['date']}; previous implementation: "
             f"`{base.get('rev', '-')}`, measured in the same run.", "",
             "| group | figure | previous (median / p95) | now (median / p95) | now / previous |",
             "| --- | --- | --- | --- | --- |"]
    for g in BASELINE_GROUPS:
        for stage, r in results["groups"].get(g, {}).items():
            old = base.get("groups", {}).get(g, {}).get(stage)
            ratio = base.get("ratios", {}).get(g, {}).get(stage)
            if not (isinstance(r, dict) and ("resident_mb" in r or "median_ms" in r)):
                continue  # figures beside the timings (the drive, a build report) stay in the JSON
            rtext = f"{ratio['median']:.2f} / {ratio['p95']:.2f}" if ratio else ""
            if isinstance(r, dict) and isinstance(old, dict) and "resident_mb" in r and old.get("resident_mb"):
                rtext = f"{r['resident_mb'] / old['resident_mb']:.2f}"
            lines.append(f"| {g} | {stage} | {_cell(old) if old is not None else '-'} | {_cell(r)} | {rtext} |")
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--json", default="runs/bench.json")
    ap.add_argument("--only", nargs="*", help="run only these benchmark groups")
    ap.add_argument("--baseline", metavar="REV", help="also run BASELINE_GROUPS on git revision REV (docstring)")
    ap.add_argument("--table", metavar="MD", help="write the README speed table (markdown) here")
    args = ap.parse_args()
    from radar_lidar_loc.nn.weights import set_threads

    baseline = None
    if args.baseline:
        groups = [g for g in BASELINE_GROUPS if not args.only or g in args.only]
        print(f"previous implementation ({args.baseline}) first: groups {', '.join(groups)}")
        baseline = _run_baseline(args.baseline, groups)
    set_threads()
    _load_extra_benches()
    import radar_lidar_loc

    results: dict = {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.processor() or platform.platform()}",
        "python": platform.python_version(),
        "package": str(Path(radar_lidar_loc.__file__).parent),
        "groups": {},
    }
    print(f"benchmarks on {results['machine']} at {results['date']} ({results['package']})")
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
    if baseline is not None:
        results["baseline"] = {"rev": args.baseline, "package": baseline.get("package"), "date": baseline["date"],
                               "groups": baseline["groups"], "ratios": _ratios(results, baseline)}
        print(f"\nnow / previous implementation ({args.baseline}), median and p95:")
        for g, stages in results["baseline"]["ratios"].items():
            for stage, r in stages.items():
                print(f"{g:<18} {stage:<52} {r['median']:>10.2f} {r['p95']:>10.2f}")
    path = Path(args.json)
    write_json(path, results)
    print(f"saved {path}")
    if args.table:
        Path(args.table).parent.mkdir(parents=True, exist_ok=True)
        Path(args.table).write_text(speed_table(results))
        print(f"saved {args.table}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
