"""The live system under faults: the nodes as separate processes, a replay with faults, a score.

`run_live` starts `map_server`, `global_localizer` and `tracker` as a user does (shipped
parameters; only the map server and the global localizer get `map_dir`, the tracker takes its map
from the map server), optionally CPU-bound processes beside them, then `ros.fault_replay` with
the session (a kidnap, loops), and meanwhile samples each node's resident memory and, when asked,
SIGKILLs the map server and starts it again later. `score_live` turns the recording into figures.
Used by the fault tests, `make soak` and `python -m radar_lidar_loc.evaluation.live_faults`.

Definitions (map frame, metres):
- a *confident wrong pose*: position error > 3 m while the claimed position standard deviation
  sqrt(max(cov_xx, cov_yy)) < 1 m;
- *frames lost*: scans sent that got no `/radar_pose`; the longest stretch of them is measured in
  drive seconds between answered scans;
- kidnap: *loss declared* = scans from the first scan after the jump to the first one the tracker
  reports `lost` for (its /diagnostics status, stamped per scan); *back* = scans from the jump to
  the first answer within 2 m of the truth that the next 4 answers also keep;
- loops (soak): a loop's time jump is *recovered* when an answer within 2 m of the truth follows
  it in the same loop.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from radar_lidar_loc.atomic_files import write_json
from radar_lidar_loc.errors import RllError
from radar_lidar_loc.geometry import wrap_angle

NODES = ("map_server", "global_localizer", "tracker")
WRONG_M, CONFIDENT_STD_M = 3.0, 1.0


@dataclass
class LiveRunConfig:
    """One live run. rate: replay speed; loops: the session this many times; kidnap: (at s, skip s)
    of the drive; cpu_hogs: CPU-bound processes beside the nodes; kill_map_server_at_s: wall s after
    the replay starts to SIGKILL map_server (None = never), restarted map_server_down_s later;
    rss_period_s: how often resident memory is sampled (wall s); node_args: extra `--ros-args`
    for the tracker (e.g. `-p key:=value`); initial_pose: the replay gives `/initialpose` at the
    first scan's ground truth; global_localizer: start the global_localizer node (False: the
    tracker starts from `initial_pose` alone)."""

    rate: float = 1.0
    loops: int = 1
    kidnap: tuple[float, float] | None = None
    cpu_hogs: int = 0
    kill_map_server_at_s: float | None = None
    map_server_down_s: float = 10.0
    rss_period_s: float = 5.0
    node_args: list[str] = field(default_factory=list)
    initial_pose: bool = False
    global_localizer: bool = True
    domain_id: int | None = None  # ROS_DOMAIN_ID of the run (None: the caller's, else a random one)


def rss_mb(pid: int) -> float | None:
    """Resident memory (MB) of a process, or None when it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def run_live(session: Path, map_dir: Path, out_dir: Path, cfg: LiveRunConfig) -> dict:
    """Run the nodes and the faulted replay (module docstring); returns `score_live`'s figures,
    also written to `out_dir/live.json` (the recording to `out_dir/replay.json`, logs to
    `out_dir/logs`)."""
    from radar_lidar_loc.datasets.session import Session
    from radar_lidar_loc.ros.launching import READY_LOGS, ProcessGroup, ros_environment

    out_dir.mkdir(parents=True, exist_ok=True)
    ext = Session(session).info.base_to_radar
    sim_time = ["-p", "use_sim_time:=true"]
    extrinsic = ["-p", f"base_to_radar_x:={ext.x}", "-p", f"base_to_radar_y:={ext.y}",
                 "-p", f"base_to_radar_yaw:={ext.yaw}"]
    args = {"map_server": ["--ros-args", *sim_time, "-p", f"map_dir:={map_dir}"],
            "global_localizer": ["--ros-args", *sim_time, "-p", f"map_dir:={map_dir}", *extrinsic],
            "tracker": ["--ros-args", *sim_time, *extrinsic, *cfg.node_args]}
    nodes = [n for n in NODES if cfg.global_localizer or n != "global_localizer"]
    modules = {n: f"radar_lidar_loc.ros.{n}_node" for n in nodes}
    replay_json = out_dir / "replay.json"
    rss: dict[str, list[tuple[float, float]]] = {n: [] for n in nodes}
    events: list[str] = []
    with ProcessGroup(out_dir / "logs", ros_environment(cfg.domain_id)) as group:
        for n in nodes:
            group.start_module(n, modules[n], args[n])
        for n in nodes:
            group.wait_for_log(n, READY_LOGS[n], timeout_s=180)
        for k in range(cfg.cpu_hogs):
            group.start(f"cpu_hog{k}", [sys.executable, "-c", "while True: pass"])
        replay_args = [str(session), str(replay_json), "--rate", str(cfg.rate), "--loops", str(cfg.loops)]
        if cfg.kidnap is not None:
            replay_args += ["--kidnap", str(cfg.kidnap[0]), str(cfg.kidnap[1])]
        if cfg.initial_pose:
            replay_args.append("--initial-pose")
        t0 = time.monotonic()
        replay = group.start_module("fault_replay", "radar_lidar_loc.ros.fault_replay", replay_args)
        killed_at = restarted = None
        next_rss = t0
        while replay.poll() is None:
            now = time.monotonic()
            if now >= next_rss:
                for n in nodes:
                    if n in group.procs and group.procs[n].poll() is None and (m := rss_mb(group.procs[n].pid)):
                        rss[n].append((round(now - t0, 1), round(m, 1)))
                next_rss = now + cfg.rss_period_s
            if cfg.kill_map_server_at_s is not None and killed_at is None and now - t0 >= cfg.kill_map_server_at_s:
                group.procs["map_server"].send_signal(signal.SIGKILL)
                group.procs["map_server"].wait()
                killed_at = now - t0
                events.append(f"map_server SIGKILLed at {killed_at:.1f} s")
            if killed_at is not None and restarted is None and now - t0 >= killed_at + cfg.map_server_down_s:
                group.start_module("map_server", modules["map_server"], args["map_server"])
                restarted = now - t0
                events.append(f"map_server restarted at {restarted:.1f} s")
            for n in nodes[1:]:  # the map server may be down on purpose
                if group.procs[n].poll() is not None:
                    raise RllError(f"{n} died with code {group.procs[n].returncode} during the run; see "
                                   f"{out_dir / 'logs' / (n + '.log')}")
            time.sleep(0.2)
        if replay.returncode != 0:
            raise RllError(f"fault_replay failed ({replay.returncode}); see {out_dir / 'logs' / 'fault_replay.log'}")
        alive = {n: group.procs[n].poll() is None for n in nodes}
    recording = json.loads(replay_json.read_text())
    figures = score_live(recording, cfg)
    figures.update({"alive_at_end": alive, "rss_mb": rss, "rss_growth": rss_growth(rss), "events": events,
                    "wall_s": round(time.monotonic() - t0, 1)})
    write_json(out_dir / "live.json", figures)
    return figures


def rss_growth(rss: dict[str, list[tuple[float, float]]], warm_up: int = 3) -> dict[str, float | None]:
    """Per node: resident memory at the end over after warm-up (the median of the samples
    `warm_up`..2*warm_up vs the median of the last `warm_up`), minus 1; None with too few samples."""
    out: dict[str, float | None] = {}
    for n, samples in rss.items():
        v = [m for _, m in samples]
        if len(v) < 3 * warm_up:
            out[n] = None
            continue
        base = float(np.median(v[warm_up:2 * warm_up]))
        out[n] = round(float(np.median(v[-warm_up:])) / base - 1.0, 4)
    return out


def _std_m(cov: list[float]) -> float:
    return math.sqrt(max(cov[0], cov[4]))


def score_live(rec: dict, cfg: LiveRunConfig) -> dict:
    """Figures of one recording (module docstring for the definitions)."""
    poses = [p for p in rec["poses"] if p.get("gt") is not None]
    scans = rec["scans"]
    out: dict = {"sent_scans": len(scans), "answered": len(poses)}
    if not poses:
        out.update({"confident_wrong_poses": 0, "rmse_translation_m": float("nan")})
        return out
    err = np.array([p["error_m"] for p in poses])
    yaw_err = np.degrees(np.abs([float(wrap_angle(p["yaw"] - p["gt"][2])) for p in poses]))
    std = np.array([_std_m(p["cov"]) for p in poses])
    wrong = (err > WRONG_M) & (std < CONFIDENT_STD_M)
    out.update({"rmse_translation_m": round(float(np.sqrt(np.mean(err ** 2))), 4),
                "rmse_rotation_deg": round(float(np.sqrt(np.mean(yaw_err ** 2))), 4),
                "max_translation_error_m": round(float(err.max()), 3),
                "confident_wrong_poses": int(wrong.sum()),
                "nees_mean": round(float(np.mean([_nees(p) for p in poses])), 3)})
    # Frames lost: sent scans without an answer, and the longest run of them in drive seconds.
    answered = {(p["loop"], p["stamp_ns"]) for p in poses}
    out["frames_lost"] = sum((s["loop"], s["stamp_ns"]) not in answered for s in scans)
    gap, last = 0.0, None
    for s in scans:
        key = (s["loop"], s["stamp_ns"])
        if last is not None and s["loop"] != last[0]:
            last = None
        if key in answered:
            if last is not None:
                gap = max(gap, (s["stamp_ns"] - last[1]) * 1e-9)
            last = key
    out["longest_gap_s"] = round(gap, 2)
    if cfg.kidnap is not None:
        out["kidnap"] = _kidnap_figures(rec, poses, cfg)
    if cfg.loops > 1:
        rec_loops = []
        for loop in range(1, cfg.loops):
            mine = [p for p in poses if p["loop"] == loop]
            rec_loops.append(any(p["error_m"] < 2.0 for p in mine))
        out["loop_jumps"] = cfg.loops - 1
        out["loop_jumps_recovered"] = int(sum(rec_loops))
    return out


def _nees(p: dict) -> float:
    c = np.asarray(p["cov"], dtype=np.float64).reshape(3, 3)
    e = np.array([p["x"] - p["gt"][0], p["y"] - p["gt"][1], float(wrap_angle(p["yaw"] - p["gt"][2]))])
    return float(e @ np.linalg.solve(c, e))


def _kidnap_figures(rec: dict, poses: list[dict], cfg: LiveRunConfig) -> dict:
    scans = [s for s in rec["scans"] if s["loop"] == 0]
    jump = next((i for i, s in enumerate(scans) if s["src_ns"] != s["stamp_ns"]), None)
    if jump is None:
        return {"error": "no kidnap in the recording"}
    jump_ns = scans[jump]["stamp_ns"]
    index = {s["stamp_ns"]: i for i, s in enumerate(scans)}
    lost = next((r for r in rec["tracker_status"] if r["loop"] == 0 and r["scan_stamp_ns"] >= jump_ns
                 and r["message"].startswith("lost")), None)
    after = [p for p in poses if p["loop"] == 0 and p["stamp_ns"] >= jump_ns]
    back = None
    for k, p in enumerate(after):
        nxt = after[k:k + 5]
        if len(nxt) == 5 and all(q["error_m"] < 2.0 for q in nxt):
            back = index[p["stamp_ns"]] - jump
            break
    before = [p["error_m"] for p in poses if p["loop"] == 0 and p["stamp_ns"] < jump_ns]
    settled = [p["error_m"] for p in after if back is not None and index[p["stamp_ns"]] - jump >= back]
    last_before = [p for p in poses if p["loop"] == 0 and p["stamp_ns"] < jump_ns]
    jump_m = (math.hypot(after[0]["gt"][0] - last_before[-1]["gt"][0], after[0]["gt"][1] - last_before[-1]["gt"][1])
              if after and last_before else float("nan"))
    return {"jump_scan": jump, "loss_declared_after_scans": (index.get(lost["scan_stamp_ns"], jump) - jump)
            if lost else None, "back_within_2m_after_scans": back,
            "rmse_before_m": round(float(np.sqrt(np.mean(np.square(before)))), 4) if before else None,
            "rmse_after_recovery_m": round(float(np.sqrt(np.mean(np.square(settled)))), 4) if settled else None,
            "confident_wrong_after_jump": int(sum(p["error_m"] > WRONG_M and _std_m(p["cov"]) < CONFIDENT_STD_M
                                                  for p in after)),
            "first_pose_after_jump_error_m": round(after[0]["error_m"], 2) if after else None,
            "jump_m": round(jump_m, 1)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="live_faults", description=__doc__.splitlines()[0])
    ap.add_argument("--session", type=Path, help="query session (default: the demo's drive, simulated if needed)")
    ap.add_argument("--map", type=Path, help="map store (default: the demo's)")
    ap.add_argument("--out", type=Path, default=Path("runs/live_faults"))
    ap.add_argument("--rate", type=float, default=1.0)
    ap.add_argument("--loops", type=int, default=1)
    ap.add_argument("--minutes", type=float, help="loop the drive for this many minutes of drive time (soak; "
                                                   "at --rate R it takes 1/R of that)")
    ap.add_argument("--kidnap", type=float, nargs=2, metavar=("AT_S", "SKIP_S"))
    ap.add_argument("--cpu-hogs", type=int, default=0)
    ap.add_argument("--kill-map-server-at", type=float, help="wall s after the replay starts")
    ap.add_argument("--map-server-down", type=float, default=10.0, help="wall s until map_server is started again")
    ap.add_argument("--check", action="store_true",
                    help="exit 1 unless every node lived, no pose was confidently wrong, every loop's time jump "
                         "was recovered and no node's resident memory grew more than 5 %% after warm-up")
    args = ap.parse_args(argv)
    session, map_dir = args.session, args.map
    if session is None or map_dir is None:
        from radar_lidar_loc.commands.demo import DEFAULT_CACHE, _cached_data

        ns = argparse.Namespace(world="urban", seed=1001, length_m=500.0, cache_dir=DEFAULT_CACHE)
        _, session, map_dir = _cached_data(ns)
    loops = args.loops
    if args.minutes:
        from radar_lidar_loc.commands.demo import info_duration_s

        loops = max(1, math.ceil(args.minutes * 60.0 / max(info_duration_s(session), 1.0)))
    cfg = LiveRunConfig(rate=args.rate, loops=loops, kidnap=tuple(args.kidnap) if args.kidnap else None,
                        cpu_hogs=args.cpu_hogs, kill_map_server_at_s=args.kill_map_server_at,
                        map_server_down_s=args.map_server_down)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = args.out / stamp
    print(f"[live_faults] {loops} loop(s) of {session} at {args.rate}x, {args.cpu_hogs} CPU hog(s); outputs in {out}",
          flush=True)
    figures = run_live(session, map_dir, out, cfg)
    shown = {k: v for k, v in figures.items() if k != "rss_mb"}
    print(json.dumps(shown, indent=2))
    if args.check:
        problems = soak_problems(figures)
        for text in problems:
            print(f"[live_faults] FAILED: {text}", flush=True)
        if problems:
            return 1
        print("[live_faults] passed: every node lived, no confident wrong pose, every time jump recovered, "
              "memory flat", flush=True)
    return 0


def soak_problems(figures: dict, max_growth: float = 0.05) -> list[str]:
    """What a soak run's figures break of its targets (empty = none)."""
    out = []
    dead = [n for n, ok in figures["alive_at_end"].items() if not ok]
    if dead:
        out.append(f"node(s) not running at the end: {', '.join(dead)}")
    if figures["confident_wrong_poses"]:
        out.append(f"{figures['confident_wrong_poses']} confident wrong pose(s)")
    if figures.get("loop_jumps_recovered", 0) != figures.get("loop_jumps", 0):
        out.append(f"{figures['loop_jumps_recovered']} of {figures['loop_jumps']} loop time jumps recovered")
    for n, g in figures["rss_growth"].items():
        if g is not None and g > max_growth:
            out.append(f"{n} resident memory grew {100 * g:.1f} % after warm-up (> {100 * max_growth:.0f} %)")
    return out


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
