"""Endurance benchmark: many kilometres of simulated driving streamed into the `Localizer`.

Per world (`urban`, `riverside`, `campus`, evaluation seed >= 1000):

1. Map: one mapping drive (day 0) along a closed tour that covers the town's streets
   (`sim.drives.covering_route`), its simulated lidar sweeps fed in memory to
   `mapping.build.build_map_from_frames` (what `rll build-map` does with a session's sweeps and
   ground truth). The map store is kept in `cache_dir` and reused by later runs. No radar goes into
   it: the map's keyframes are lidar submaps (radar-to-lidar place recognition and tracking use
   nothing else), so its R2R keyframe images stay empty.
2. Query drives on other days (day 1, 2, ...): each goes round the map's tour from another
   intersection, either way round, as many laps as its length needs (`sim.drives.loop_route`),
   with the detours into unmapped streets `rll simulate` gives its query drive
   (`sim.drives.query_route`), and that day's lane offsets, speeds, stops, odometry errors,
   parked cars and traffic (`sim.sessions.plan_drive`, as `rll simulate` writes its drives).
3. Each radar scan (4 Hz) is rendered at the true pose and passed straight to
   `Localizer.process(frame)` with the wheel odometry interpolated at the scan's
   stamp: no bag is written. Global localization gives the first pose and every relocalization,
   as in `rll eval tracking`.

The scoring (definitions of a loss, a confident wrong pose, segments) is in
`evaluation.endurance_scoring`; the simulated town, its map and the streamed drives in
`evaluation.endurance_world`; this module holds the configuration, the drive records that make a
run resumable, and the workers (`evaluation.endurance_worker`) that drive in parallel.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import math
import os
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from radar_lidar_loc.atomic_files import json_safe, write_json
from radar_lidar_loc.errors import BadInputError, RllError
from radar_lidar_loc.evaluation.endurance_scoring import (
    DriveFrames,
    drive_totals,
    frames_from_json,
    frames_to_json,
    run_totals,
    score_drive,
)
from radar_lidar_loc.evaluation.endurance_world import (
    WorldRun,
    build_town_map,
    map_tour,
    query_nodes,
    stream_drive,
    town,
)
from radar_lidar_loc.provenance import git_commit
from radar_lidar_loc.sim.presets import PRESETS
from radar_lidar_loc.tracking.localizer import LocalizerConfig

MIN_EVAL_SEED = 1000  # world seeds below are training / validation seeds (the trainers refuse these)
DEFAULT_CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "radar_lidar_loc" / "endurance"


@dataclass
class EnduranceConfig:
    """What to drive and how to score it (lengths in km or m as named).

    km: total query driving over all worlds; drives of `drive_km` are dealt round-robin to
      `worlds` in order (100 km, 10 km drives, three worlds: 4 urban, 3 riverside, 3 campus).
    seed: world seed (one per run, every world; >= 1000, the evaluation seeds).
    segment_km: length of a scoring segment within a drive.
    map_coverage: fraction (0..1] of the town's street length the mapping drive covers.
    map_max_km: stop the mapping drive's covering walk after this many km (0 = no limit; tests);
      the way back to its start comes on top.
    world_size_m: override of the presets' town size (0 = the preset's 1.5 km; tests use small towns).
    detour_prob: per intersection, chance that a query turns into a street off its tour (as
      `rll simulate`; only unmapped streets qualify, so with full coverage there are none).
    recovery_m, wrong_m, confident_std_m: thresholds of the module docstring's definitions.
    localizer: the Localizer's configuration; global_weights: place-recognition weights ("" = shipped).
    cache_dir: where map stores are kept between runs; progress: tqdm bars.
    """

    km: float = 100.0
    worlds: list[str] = field(default_factory=lambda: list(PRESETS))
    seed: int = 1010
    drive_km: float = 10.0
    segment_km: float = 10.0
    map_coverage: float = 1.0
    map_max_km: float = 0.0
    world_size_m: float = 0.0
    detour_prob: float = 0.25
    recovery_m: float = 2.0
    wrong_m: float = 3.0
    confident_std_m: float = 1.0
    localizer: LocalizerConfig = field(default_factory=LocalizerConfig)
    global_weights: str = ""
    cache_dir: str = str(DEFAULT_CACHE)
    progress: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.km) and self.km > 0):
            raise BadInputError(f"km must be a positive number of kilometres, got {self.km}")
        if not self.worlds:
            raise BadInputError("worlds must name at least one world")
        for w in self.worlds:
            if w not in PRESETS:
                raise BadInputError(f"unknown world '{w}': use one of {', '.join(PRESETS)}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < MIN_EVAL_SEED:
            raise BadInputError(f"seed must be an integer >= {MIN_EVAL_SEED} (evaluation seeds; lower ones are "
                                f"used in training), got {self.seed!r}")
        if not (self.drive_km > 0 and self.segment_km > 0):
            raise BadInputError("drive_km and segment_km must be positive")
        if not 0.0 < self.map_coverage <= 1.0 or self.map_max_km < 0 or not 0.0 <= self.detour_prob <= 1.0:
            raise BadInputError("need map_coverage in (0, 1], map_max_km >= 0 and detour_prob in [0, 1]")
        if self.world_size_m and not 100.0 <= self.world_size_m <= 5000.0:
            raise BadInputError(f"world_size_m must be 0 (preset) or within 100..5000 m, got {self.world_size_m}")
        if min(self.recovery_m, self.wrong_m, self.confident_std_m) <= 0:
            raise BadInputError("recovery_m, wrong_m and confident_std_m must be positive")


def plan_drives(cfg: EnduranceConfig) -> list[tuple[str, float]]:
    """(world, length m) of every query drive, in the round-robin order of `cfg.worlds`."""
    out, left, i = [], cfg.km, 0
    while left > 1e-9:
        length = min(cfg.drive_km, left)
        out.append((cfg.worlds[i % len(cfg.worlds)], length * 1000.0))
        left -= length
        i += 1
    return out


# ------------------------------------------------------------------------------ drives as records
@dataclass(frozen=True)
class DriveTask:
    """One query drive of a run: `world`, its `day` (1, 2, ... per world) and its length (m)."""

    world: str
    day: int
    length_m: float

    @property
    def name(self) -> str:
        return f"{self.world}-day{self.day:02d}"


def drive_tasks(cfg: EnduranceConfig) -> list[DriveTask]:
    """Every query drive of `cfg`, world by world (in `cfg.worlds` order), days in order."""
    days: dict[str, int] = {}
    tasks = []
    for world, length in plan_drives(cfg):
        days[world] = days.get(world, 0) + 1
        tasks.append(DriveTask(world, days[world], length))
    order = list(dict.fromkeys(cfg.worlds))
    return sorted(tasks, key=lambda t: (order.index(t.world), t.day))


def config_key(cfg: EnduranceConfig) -> str:
    """Hash of what decides a drive's outcome: everything in `cfg` but the total length (a longer
    run repeats a shorter one's drives, then adds more), the cache folder and the progress bars."""
    plain = {k: v for k, v in json_safe(asdict(cfg)).items() if k not in ("km", "cache_dir", "progress")}
    return hashlib.sha256(json.dumps(plain, sort_keys=True).encode()).hexdigest()[:16]


def records_dir(out_json: str | Path) -> Path:
    """Where a run keeps one JSON record per finished drive: `<out stem>.drives/` beside `out_json`."""
    out = Path(out_json)
    return out.with_name(out.stem + ".drives")


def _write_record(path: Path, data: dict) -> None:
    """Strict JSON (NaN as null), one space per level: records are large and read by machines."""
    write_json(path, data, indent=1, nan_as_null=True)


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        raise BadInputError(f"{path} is not a readable endurance record ({exc}): delete it and run again") from exc


# ------------------------------------------------------------------------------------ the workers
def prepare_map(world_name: str, cfg: EnduranceConfig, directory: Path) -> dict:
    """Build (or take from the cache) `world_name`'s map; its account goes to
    `directory/map-<world>.json` the first time (so a cached rebuild does not hide its cost)."""
    world = town(world_name, cfg)
    from radar_lidar_loc.sim.samples import SampleGenerator

    gen = SampleGenerator(world.preset, cfg.seed, world=world)
    map_dir, account = build_town_map(gen, map_tour(world, cfg), cfg)
    path = directory / f"map-{world_name}.json"
    if not path.is_file():
        _write_record(path, {**account, "map_dir": str(map_dir)})
    return account


def run_drive(wr: WorldRun, task: DriveTask, cfg: EnduranceConfig, commit: str, bar=None) -> dict:
    """Drive `task` in `wr`'s world and score it -> its record (plain JSON values); `commit` is the
    code the worker started with (`git_commit()` then: the checkout may move on during a run)."""
    nodes = query_nodes(wr.world, wr.tour, task.day, task.length_m, cfg)
    frames, account = stream_drive(wr.gen, wr.localizer, nodes, task.day, task.length_m, cfg, bar)
    segments, losses = score_drive(frames, cfg, task.world, task.day)
    account.update(drive_totals(frames, cfg, segments, losses))
    return {"config_key": config_key(cfg), "world": task.world, "day": task.day, "length_m": task.length_m,
            "commit": commit, "finished_utc": _now(), "world_setup": wr.setup, "account": account,
            "segments": segments, "losses": losses, "frames": frames_to_json(frames)}


def work_on_drives(cfg: EnduranceConfig, directory: Path, start: int = 0, bar=None, on_record=None) -> None:
    """Drive every task of `cfg` that has no record in `directory` yet and that no other worker has
    claimed, going round the task list from index `start` (two workers start apart, so each keeps
    to its worlds). A drive is claimed by creating `<name>.claim` exclusively, and its record is
    written atomically to `<name>.json`; `on_record(record)` is called after each."""
    tasks, commit = drive_tasks(cfg), git_commit()
    wr: WorldRun | None = None
    for i in range(len(tasks)):
        task = tasks[(start + i) % len(tasks)]
        record_file, claim = directory / f"{task.name}.json", directory / f"{task.name}.claim"
        if record_file.is_file():
            continue
        try:
            os.close(os.open(claim, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        except FileExistsError:
            continue  # another worker drives it
        if wr is None or wr.name != task.world:
            wr = None  # one world in memory at a time
            wr = WorldRun(task.world, cfg)
        record = run_drive(wr, task, cfg, commit, bar)
        _write_record(record_file, record)
        claim.unlink(missing_ok=True)
        if on_record is not None:
            on_record(record)


# ---------------------------------------------------------------------------------------- the run
def run_endurance(cfg: EnduranceConfig, out_json: str | Path, jobs: int = 1) -> dict:
    """Drive, localize and score everything `cfg` asks for with `jobs` worker processes (1: in this
    process) and write `out_json`, also after every drive; return the same dict (`format_table`
    prints it). Each finished drive is kept as a record in `records_dir(out_json)`: a run that was
    stopped goes on where it stopped when started again with the same configuration."""
    if isinstance(jobs, bool) or not isinstance(jobs, int) or not 1 <= jobs <= 16:
        raise BadInputError(f"jobs must be an integer within 1..16 (worker processes), got {jobs!r}")
    from tqdm import tqdm

    from radar_lidar_loc.nn.weights import set_threads

    run = {"t_start": time.perf_counter(), "started_utc": _now(), "load": os.getloadavg(), "jobs": jobs}
    directory = records_dir(out_json)
    _open_records(directory, cfg)
    tasks = drive_tasks(cfg)
    pending = [t for t in tasks if not (directory / f"{t.name}.json").is_file()]
    total_km = sum(t.length_m for t in tasks) / 1e3
    bar = tqdm(total=round(total_km, 3), unit="km", desc="endurance", disable=not cfg.progress, mininterval=1.0,
               bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} km [{elapsed}<{remaining}{postfix}]")
    bar.update(round(total_km - sum(t.length_m for t in pending) / 1e3, 3))
    try:
        worlds = list(dict.fromkeys(t.world for t in tasks))
        if jobs == 1:
            set_threads()
            for w in worlds:
                prepare_map(w, cfg, directory)
            work_on_drives(cfg, directory, 0, bar,
                           on_record=lambda _: _aggregate(cfg, directory, tasks, run, out_json))
        else:
            _run_workers([["map", w] for w in worlds], jobs, directory, cfg, tasks, run, out_json, bar)
            _run_workers([["drives", "--start", str(round(k * len(tasks) / jobs))] for k in range(jobs)], jobs,
                         directory, cfg, tasks, run, out_json, bar)
    finally:
        bar.close()
    return _aggregate(cfg, directory, tasks, run, out_json)


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def _open_records(directory: Path, cfg: EnduranceConfig) -> None:
    """Make `directory` the records of `cfg`'s run: new, or one of the same configuration (its
    drives are kept); claims left by a stopped run are cleared."""
    directory.mkdir(parents=True, exist_ok=True)
    key, meta_file = config_key(cfg), directory / "config.json"
    meta = _read_json(meta_file)
    if meta is not None and meta.get("config_key") != key:
        raise BadInputError(f"{directory} holds the drives of a run with another configuration: delete it, or "
                            f"pass another --out to keep both")
    _write_record(meta_file, {"config_key": key, "config": json_safe(asdict(cfg))})
    for claim in directory.glob("*.claim"):
        claim.unlink()


def load_config_record(directory: Path) -> EnduranceConfig:
    """The configuration `_open_records` wrote into `directory` (how a worker process gets it)."""
    from radar_lidar_loc.config import load_config

    meta = _read_json(directory / "config.json")
    if meta is None:
        raise BadInputError(f"{directory} has no config.json: it is not the records folder of an endurance run")
    return load_config(EnduranceConfig, {**meta["config"], "progress": False})


def _run_workers(commands: list[list[str]], jobs: int, directory: Path, cfg: EnduranceConfig,
                 tasks: list[DriveTask], run: dict, out_json: str | Path, bar) -> None:
    """Run `radar_lidar_loc.evaluation.endurance_worker` with each of `commands`, at most `jobs` at
    a time, each with one torch thread (two cores, two workers); rewrite `out_json` as records come."""
    import subprocess
    import sys

    env = {**os.environ, "RLL_TORCH_THREADS": "1"}
    waiting, seen = list(commands), {p.name for p in directory.glob("*-day*.json")}
    running: list[tuple[subprocess.Popen[bytes], Path, list[str]]] = []  # (worker, its log, its arguments)
    try:
        while waiting or running:
            while waiting and len(running) < jobs:
                args = waiting.pop(0)
                log = directory / f"worker-{'-'.join(args)}.log"
                with open(log, "ab") as fh:
                    proc = subprocess.Popen([sys.executable, "-m", "radar_lidar_loc.evaluation.endurance_worker",
                                             *args, "--dir", str(directory)], stdout=fh, stderr=subprocess.STDOUT,
                                            env=env)
                running.append((proc, log, args))
            time.sleep(2.0)
            for proc, log, args in list(running):
                if proc.poll() is None:
                    continue
                running.remove((proc, log, args))
                if proc.returncode != 0:
                    tail = log.read_text(errors="replace").strip().splitlines()[-1:] or ["(no output)"]
                    raise RllError(f"endurance worker '{' '.join(args)}' exited with {proc.returncode}: "
                                   f"{tail[0]} (log: {log}); run again to go on from the drives already done")
            new = {p.name for p in directory.glob("*-day*.json")} - seen
            if new:
                seen |= new
                result = _aggregate(cfg, directory, tasks, run, out_json)
                bar.n = round(result["totals"]["km_planned_done"], 3)
                bar.refresh()
    finally:
        for proc, _, _ in running:
            proc.terminate()
        for proc, _, _ in running:
            proc.wait(timeout=30)


def _aggregate(cfg: EnduranceConfig, directory: Path, tasks: list[DriveTask], run: dict,
               out_json: str | Path) -> dict:
    """The run's result from the drive records in `directory` (in task order), written to `out_json`."""
    records = [r for t in tasks if (r := _read_json(directory / f"{t.name}.json")) is not None]
    frames_by_world: dict[str, list[DriveFrames]] = {}
    for r in records:
        frames_by_world.setdefault(r["world"], []).append(frames_from_json(r["frames"]))
    maps = []
    for w in dict.fromkeys(t.world for t in tasks):
        account = _read_json(directory / f"map-{w}.json")
        if account is None:
            continue
        first = next((r for r in records if r["world"] == w), None)
        maps.append({**account, **(first["world_setup"] if first else {})})
    result = {
        "benchmark": "endurance", "complete": len(records) == len(tasks),
        "started_utc": run["started_utc"], "updated_utc": _now(),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "jobs": run["jobs"],
                    "torch_threads": "1" if run["jobs"] > 1 else os.environ.get("RLL_TORCH_THREADS", "1"),
                    "load_average_at_start": [round(x, 2) for x in run["load"]],
                    "load_average_now": [round(x, 2) for x in os.getloadavg()]},
        "config": json_safe(asdict(cfg)), "config_key": config_key(cfg), "records": str(directory),
        "drives_from_earlier_runs": sum(r["finished_utc"] < run["started_utc"] for r in records),
        "commits": sorted({r["commit"] for r in records}),
        "maps": maps, "drives": [r["account"] for r in records],
        "segments": [s for r in records for s in r["segments"]], "losses": [x for r in records for x in r["losses"]],
    }
    everything = [f for fs in frames_by_world.values() for f in fs]
    t = result["totals"] = run_totals(result["drives"], maps, everything)
    t["segments"] = len(result["segments"])
    t["km_planned_done"] = round(sum(r["length_m"] for r in records) / 1e3, 3)
    t["wall_s"] = round(time.perf_counter() - run["t_start"], 1)  # this run's (a resumed run: since it resumed)
    t["wall_s_per_km_query"] = round(t["query_wall_s"] / t["km_driven"], 1) if t["km_driven"] > 0 else None
    result["per_world"] = {w: run_totals([r["account"] for r in records if r["world"] == w],
                                          [m for m in maps if m["world"] == w], fs)
                           for w, fs in frames_by_world.items()}
    _write_record(Path(out_json), result)
    return result


