"""Maps from many drives: `build_maps` builds one map store from several sessions, or extends one.

The sessions' ground truth is in one `map` frame (docs/contracts.md §2, `sessions`). Each session
is built on its own, as `build_map` builds one (`--jobs` worker processes, each an ordinary
single-drive build with its bounded memory), into a part store; the parts are then merged:

- **tiles**: the builder's evidence per pixel is a saturating scan-hit count (`tiles.py`), stored
  exactly below saturation; the merged pixel holds min(sum of the parts' counts, saturation_hits),
  the count one build over all the drives' sweeps would have made. A tile only one part holds is
  copied unchanged. One tile is in memory at a time.
- **keyframes**: every part's, in the order the sessions were given (an extended store's own
  first), ids renumbered to follow on (part k's id + the ids used before it); rows are streamed
  from each part's `ring_sector.npz` in blocks, so memory does not grow with the map.
- **metadata**: `map.yaml`'s `sessions` lists every drive the store holds (path, provenance,
  its ground truth's fingerprint, its keyframe id range); `source_session`, `height_band` and the
  keyframe parameters are the first drive's. Parts built with other map parameters (resolution,
  tile size, saturation, height band, keyframe spacing, submap) are refused.
- **extending** (`add=True`): the existing store is the first part; a session it already holds
  (same path, or same ground-truth fingerprint) is refused. The place-recognition descriptor
  caches (`keyframes/descriptors_<hash>.npz`) describe the old keyframe set: they are left out of
  the extended store, and the first `GlobalLocalizer` on it recomputes and rewrites them.

Everything is written beside the output (`.MAP.merging-PID/`) and renamed into place once
complete; a failure leaves the output as it was.
"""

from __future__ import annotations

import csv
import math
import os
import shutil
import subprocess
import sys
import time
import zipfile
from collections.abc import Iterator, Sequence
from dataclasses import asdict
from pathlib import Path

import numpy as np
import yaml

from radar_lidar_loc.atomic_files import json_safe, replace_directory
from radar_lidar_loc.errors import BadInputError, BadMapError
from radar_lidar_loc.mapping.build import BuildReport, MapBuildConfig, build_map, peak_rss_mb
from radar_lidar_loc.mapping.keyframes import ARRAYS, KeyframeWriter
from radar_lidar_loc.mapping.metadata import map_metadata, write_map_yaml
from radar_lidar_loc.mapping.store import MapStore
from radar_lidar_loc.mapping.tiles import TileGrid, decode_hits, encode_hits, read_tile_png, write_png

# keyframes.* of map.yaml that describe the store as a whole rather than the map parameters.
_KEYFRAME_COUNTS = ("count", "radar", "dir", "frame")
ROWS_PER_BLOCK = 2048  # keyframe rows copied at a time: 2048 x 40 x 120 float32 = 39 MB per array


def store_sessions(meta: dict, store_path: Path) -> list[dict]:
    """The drives a store's `map.yaml` says it holds; a store from before `sessions` existed holds
    its `source_session` (fingerprint unknown) with all its keyframes."""
    sessions = meta.get("sessions")
    if sessions is None:
        src = meta.get("source_session") or {}
        count = int((meta.get("keyframes") or {}).get("count", 0))
        return [{"fingerprint": None, "path": src.get("path"), "provenance": src.get("provenance"),
                 "keyframes": {"first_id": 0, "count": count}}]
    if not isinstance(sessions, list) or not all(isinstance(s, dict) for s in sessions):
        raise BadMapError(f"{store_path / 'map.yaml'}: sessions must be a list of mappings")
    return sessions


def map_parameters(meta: dict) -> dict:
    """What must agree between stores to merge them: grid, encoding, height band, keyframe parameters."""
    band = meta.get("height_band") or {}
    kf = meta.get("keyframes") or {}
    return {
        "resolution_m": float(meta["resolution_m"]), "tile_size_m": float(meta["tile_size_m"]),
        "saturation_hits": int(meta["occupancy_encoding"]["saturation_hits"]),
        "band": {"z_min_m": band.get("z_min_m"), "z_max_m": band.get("z_max_m")},
        "keyframes": {k: v for k, v in kf.items() if k not in _KEYFRAME_COUNTS},
    }


def config_from_store(store_path: str | Path, base: MapBuildConfig | None = None) -> MapBuildConfig:
    """`base` (default: the defaults) with the map parameters of an existing store, so sessions
    added to it are built as its own were (resolution, tile size, saturation, band, keyframes)."""
    from radar_lidar_loc.config import load_config
    from radar_lidar_loc.mapping.submaps import SubmapConfig

    meta = MapStore(store_path).meta
    p = map_parameters(meta)
    cfg = json_safe(asdict(base or MapBuildConfig()))
    cfg.update(resolution_m=p["resolution_m"], tile_size_m=p["tile_size_m"], saturation_hits=p["saturation_hits"])
    if p["band"]["z_min_m"] is not None and p["band"]["z_max_m"] is not None:
        cfg["band"] = {"z_min_m": float(p["band"]["z_min_m"]), "z_max_m": float(p["band"]["z_max_m"])}
    kf = p["keyframes"]
    if "spacing_m" in kf:
        cfg["keyframe_spacing_m"] = float(kf["spacing_m"])
    cfg["submap"].update({k: kf[k] for k in SubmapConfig.__dataclass_fields__ if k in kf})
    return load_config(MapBuildConfig, cfg)


def build_maps(sessions: Sequence[str | Path], out_dir: str | Path, config: MapBuildConfig | None = None, *,
               add: bool = False, jobs: int | None = None, force: bool = False,
               progress: bool = True) -> BuildReport:
    """One map store from `sessions` (their ground truth in one map frame), or, with `add`, the
    store `out_dir` extended by them (replaced once the new one is complete).

    jobs: worker processes building sessions at once (default: as many as sessions, at most the
    CPUs); each is a single-drive build with its bounded memory. One session without `add` is
    exactly `build_map`. Raises `BadInputError` for a session given twice or already in the
    store, an existing output without `force` (or a missing one with `add`), parts that disagree
    on the map parameters, or a session that does not build (naming it).
    """
    paths = [Path(s) for s in sessions]
    out_dir = Path(out_dir)
    if not paths:
        raise BadInputError("no session given: name at least one session bag directory")
    n_jobs = jobs if jobs is not None else min(len(paths), os.cpu_count() or 1)
    if isinstance(n_jobs, bool) or not isinstance(n_jobs, int) or not 1 <= n_jobs <= 64:
        raise BadInputError(f"jobs must be an integer within 1..64 (worker processes), got {jobs!r}")
    if add:
        if not (out_dir / "map.yaml").is_file():
            raise BadInputError(f"--add: {out_dir} is not a map store (no map.yaml): build it first with "
                                f"rll build-map SESSION --out {out_dir}")
        existing = MapStore(out_dir)  # validates the store before anything is built
        config = config or config_from_store(out_dir)
        _refuse_known_paths(paths, store_sessions(existing.meta, out_dir), out_dir)
    else:
        _refuse_known_paths(paths, [], out_dir)
        if len(paths) == 1:
            return build_map(paths[0], out_dir, config, force=force, progress=progress)
        if out_dir.exists() and not force:
            raise BadInputError(f"output {out_dir} already exists: pass --force to replace it")
        if out_dir.exists() and not (out_dir / "map.yaml").is_file() and any(out_dir.iterdir()):
            raise BadInputError(f"output {out_dir} exists and is not a map store: refusing to replace it")
    config = config or MapBuildConfig()
    t0 = time.perf_counter()
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_dir.parent / f".{out_dir.name}.merging-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        parts = _build_parts(paths, tmp / "parts", config, n_jobs, progress)
        report = merge_stores(([out_dir] if add else []) + parts, tmp / "map", config=config, jobs=n_jobs,
                              started=t0)
        replace_directory(tmp / "map", out_dir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return report


def _refuse_known_paths(sessions: list[Path], held: list[dict], store: Path) -> None:
    """A session named twice, or one the store already holds (by path): refused before building."""
    seen: dict[str, Path] = {}
    for s in sessions:
        key = str(s.resolve())
        if key in seen:
            raise BadInputError(f"session {s} is given twice ({seen[key]} and {s}): each drive once")
        seen[key] = s
    known = {str(Path(h["path"]).resolve()) for h in held if h.get("path")}
    for s in sessions:
        if str(s.resolve()) in known:
            raise BadInputError(f"session {s} is already in map {store} (map.yaml sessions): adding a drive "
                                "twice would count its evidence twice; refusing")


def _build_parts(sessions: list[Path], parts_dir: Path, config: MapBuildConfig, jobs: int,
                 progress: bool) -> list[Path]:
    """Build each session into `parts_dir/<k>`: in this process with one job, else `jobs` worker
    processes (`python -m radar_lidar_loc.mapping.merge`) at a time."""
    parts_dir.mkdir(parents=True)
    outs = [parts_dir / f"{k:04d}" for k in range(len(sessions))]
    if jobs == 1:
        for k, (s, out) in enumerate(zip(sessions, outs, strict=True)):
            try:
                rep = build_map(s, out, config, progress=progress)
            except BadInputError as exc:
                raise BadInputError(f"session {s}: {exc}") from exc
            if progress:
                print(f"[{k + 1}/{len(sessions)}] {s}: {rep.summary()}", flush=True)
        return outs
    cfg_path = parts_dir / "config.yaml"
    cfg_path.write_text(yaml.safe_dump(json_safe(asdict(config)), sort_keys=False))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "RLL_TORCH_THREADS": "1"}
    waiting = list(range(len(sessions)))
    running: dict[int, tuple[subprocess.Popen, Path]] = {}
    done = 0
    try:
        while waiting or running:
            while waiting and len(running) < jobs:
                k = waiting.pop(0)
                log = parts_dir / f"{k:04d}.log"
                with log.open("w") as fh:
                    proc = subprocess.Popen([sys.executable, "-m", "radar_lidar_loc.mapping.merge", str(sessions[k]),
                                             str(outs[k]), str(cfg_path)], stdout=fh, stderr=subprocess.STDOUT,
                                            env=env)
                running[k] = (proc, log)
            for k, (proc, log) in list(running.items()):
                if proc.poll() is None:
                    continue
                del running[k]
                text = log.read_text(errors="replace").strip()
                if proc.returncode != 0:
                    last = text.splitlines()[-1] if text else f"exit code {proc.returncode}"
                    raise BadInputError(f"session {sessions[k]}: {last.removeprefix('error: ')}")
                done += 1
                if progress:
                    print(f"[{done}/{len(sessions)}] {sessions[k]}: {text.splitlines()[-1] if text else 'built'}",
                          flush=True)
            time.sleep(0.1)
    finally:
        for proc, _ in running.values():
            proc.terminate()
        for proc, _ in running.values():
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
    return outs


def merge_stores(parts: Sequence[str | Path], out_dir: str | Path, *, config: MapBuildConfig | None = None,
                 jobs: int = 1, started: float | None = None) -> BuildReport:
    """Merge the map stores `parts` (the first gives the metadata of reference) into the new
    directory `out_dir` (written in place: `build_maps` writes into a temporary directory and
    renames it). Writes `map.yaml`, `tiles/`, `keyframes/` and `build_report.yaml` (the totals,
    each part's own report, `config`, `jobs`); returns the totals (`seconds` from `started`, a
    `time.perf_counter()` value, else from the merge's start)."""
    t_merge = time.perf_counter()
    t0 = t_merge if started is None else started
    paths = [Path(p) for p in parts]
    if not paths:
        raise BadInputError("nothing to merge")
    stores = [MapStore(p, cache_tiles=1) for p in paths]
    ref = map_parameters(stores[0].meta)
    for p, st in zip(paths[1:], stores[1:], strict=True):
        got = map_parameters(st.meta)
        if got != ref:
            diff = sorted(k for k in ref if ref[k] != got[k])
            raise BadInputError(f"map {p} was built with other map parameters than {paths[0]} ({', '.join(diff)}: "
                                f"{[got[k] for k in diff]} vs {[ref[k] for k in diff]}); build every session "
                                "with the same config")
    sessions: list[dict] = []
    fingerprints: dict[str, str] = {}
    part_reports: list[dict] = []
    report = BuildReport()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True)
    grid = TileGrid(ref["resolution_m"], ref["tile_size_m"])
    kf_params = ref["keyframes"]
    writer = KeyframeWriter(out_dir / "keyframes", int(kf_params.get("rings", 40)), int(kf_params.get("sectors", 120)))
    next_id = 0
    for p, st in zip(paths, stores, strict=True):
        ids, rows = _keyframe_table(p)
        offset = next_id - (int(ids.min()) if len(ids) else 0)
        for entry in store_sessions(st.meta, p):
            fp = entry.get("fingerprint")
            if fp is not None and fp in fingerprints:
                raise BadInputError(f"session {entry.get('path')} is the same drive as {fingerprints[fp]} "
                                    f"(the same ground truth, fingerprint {fp}): adding a drive twice would "
                                    "count its evidence twice; refusing")
            if fp is not None:
                fingerprints[fp] = str(entry.get("path"))
            kf = dict(entry.get("keyframes") or {})
            kf["first_id"] = int(kf.get("first_id", 0)) + offset
            sessions.append({**entry, "keyframes": kf})
        npz = p / "keyframes" / "ring_sector.npz"
        blocks = zip(*(_npz_blocks(npz, name, len(ids), ROWS_PER_BLOCK) for name in ARRAYS), strict=True)
        for a, arrays in zip(range(0, len(ids), ROWS_PER_BLOCK), blocks, strict=True):
            block = slice(a, a + ROWS_PER_BLOCK)
            writer.add_rows(ids[block] + offset, rows[block], *arrays)
        if len(ids):
            next_id = int(ids.max()) + offset + 1
        part_reports.append(_add_counts(report, p))
    report.keyframes = writer.close()
    written = _merge_tiles(stores, out_dir / "tiles", grid, ref["saturation_hits"])
    report.tiles = len(written)
    report.radar_keyframes = any(bool((st.meta.get("keyframes") or {}).get("radar")) for st in stores)
    first = stores[0].meta
    keyframes = dict(first.get("keyframes") or {})
    keyframes.update(count=report.keyframes, radar=report.radar_keyframes)
    write_map_yaml(out_dir, map_metadata(grid, written, ref["saturation_hits"], first["height_band"],
                                         first["source_session"], keyframes, sessions))
    report.peak_rss_mb = max(report.peak_rss_mb, peak_rss_mb())
    report.seconds = time.perf_counter() - t0
    report.bytes_on_disk = sum(f.stat().st_size for f in out_dir.rglob("*") if f.is_file())
    rep: dict = asdict(report)
    rep["scans_per_s"] = report.scans_per_s
    rep["jobs"] = int(jobs)
    rep["merge_seconds"] = time.perf_counter() - t_merge
    rep["parts"] = part_reports
    rep["config"] = json_safe(asdict(config)) if config is not None else None
    (out_dir / "build_report.yaml").write_text(yaml.safe_dump(json_safe(rep), sort_keys=False))
    return report


def _keyframe_table(store: Path) -> tuple[np.ndarray, list[list[str]]]:
    """(ids (K,), poses.csv rows' [x, y, yaw] text) of a store, checked against ring_sector.npz's ids."""
    kdir = store / "keyframes"
    try:
        with (kdir / "poses.csv").open(newline="") as fh:
            rows = list(csv.DictReader(fh))
        ids = np.array([int(r["id"]) for r in rows], dtype=np.int64)
        text = [[r["x"], r["y"], r["yaw"]] for r in rows]
        with np.load(kdir / "ring_sector.npz", allow_pickle=False) as z:
            npz_ids = z["ids"]
    except (OSError, KeyError, ValueError, TypeError) as exc:
        raise BadMapError(f"map {store}: keyframes/poses.csv or ring_sector.npz is missing or corrupt: {exc}") from exc
    if not np.array_equal(ids, npz_ids):
        raise BadMapError(f"map {store}: keyframes/ring_sector.npz ids do not match poses.csv")
    if len(ids) and len(np.unique(ids)) != len(ids):
        raise BadMapError(f"map {store}: keyframes/poses.csv repeats an id")
    return ids, text


def _npz_blocks(path: Path, name: str, rows: int, block: int) -> Iterator[np.ndarray]:
    """The (K, ...) array `name` of an NPZ in consecutive blocks of `block` rows, streamed from the
    archive member (never the whole array in memory); it must hold `rows` rows. Object arrays
    (which would need pickle) are refused."""
    fmt = np.lib.format
    try:
        with zipfile.ZipFile(path) as zf, zf.open(f"{name}.npy") as fh:
            version = fmt.read_magic(fh)
            if version == (1, 0):
                shape, fortran, dtype = fmt.read_array_header_1_0(fh)
            elif version == (2, 0):
                shape, fortran, dtype = fmt.read_array_header_2_0(fh)
            else:
                raise ValueError(f"unsupported .npy version {version}")
            if fortran or dtype.hasobject or len(shape) < 1 or shape[0] != rows:
                raise ValueError(f"'{name}' is {dtype} {shape} (fortran order {fortran}), expected {rows} rows")
            row = int(math.prod(shape[1:])) * dtype.itemsize
            for a in range(0, rows, block):
                n = min(block, rows - a)
                buf = fh.read(n * row)
                if len(buf) != n * row:
                    raise ValueError("the array is truncated")
                yield np.frombuffer(buf, dtype=dtype).reshape(n, *shape[1:]).astype("<f4")
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
        raise BadMapError(f"{path}: cannot read keyframe array '{name}': {exc}; rebuild that map") from exc


def _merge_tiles(stores: list[MapStore], tiles_dir: Path, grid: TileGrid, saturation: int) -> list[tuple[int, int]]:
    """Write the union of the stores' tiles: per pixel min(sum of scan-hit counts, saturation)."""
    from radar_lidar_loc.mapping.tiles import parse_tile_id

    tiles_dir.mkdir(parents=True)
    holders: dict[str, list[MapStore]] = {}
    for st in stores:
        for tid in st.tile_ids:
            holders.setdefault(tid, []).append(st)
    written = []
    for tid in sorted(holders, key=parse_tile_id):
        have = holders[tid]
        images = [read_tile_png(st.tile_path(tid), tid, grid.tile_px) for st in have]  # checks each
        if len(have) == 1:
            shutil.copyfile(have[0].tile_path(tid), tiles_dir / f"{tid}.png")
        else:
            hits = np.zeros((grid.tile_px, grid.tile_px), dtype=np.uint16)
            for img in images:
                hits += decode_hits(img, saturation)
            write_png(tiles_dir / f"{tid}.png", encode_hits(np.minimum(hits, saturation), saturation))
        written.append(parse_tile_id(tid))
    return written


def _add_counts(report: BuildReport, store: Path) -> dict:
    """Add a part's `build_report.yaml` counts (frames, distance, ...) to `report`; returns that
    report without its config (empty if the part has none)."""
    path = store / "build_report.yaml"
    try:
        rep = yaml.safe_load(path.read_text()) if path.is_file() else None
    except yaml.YAMLError:
        rep = None
    if not isinstance(rep, dict):
        return {}
    for key in ("frames", "frames_without_pose", "tile_reloads"):
        setattr(report, key, getattr(report, key) + int(rep.get(key) or 0))
    report.distance_m += float(rep.get("distance_m") or 0.0)
    report.peak_resident_tiles = max(report.peak_resident_tiles, int(rep.get("peak_resident_tiles") or 0))
    report.peak_rss_mb = max(report.peak_rss_mb, float(rep.get("peak_rss_mb") or 0.0))
    return {k: v for k, v in rep.items() if k != "config"}


def _worker_main(argv: list[str]) -> int:
    """`python -m radar_lidar_loc.mapping.merge SESSION OUT CONFIG_YAML`: one part of `build_maps`."""
    import cv2

    from radar_lidar_loc.config import load_config

    cv2.setNumThreads(1)
    if len(argv) != 3:
        print("error: usage: python -m radar_lidar_loc.mapping.merge SESSION OUT CONFIG_YAML", file=sys.stderr)
        return 2
    session, out, cfg = argv
    try:
        report = build_map(session, out, load_config(MapBuildConfig, cfg), progress=False)
    except (BadInputError, BadMapError) as exc:
        print(f"error: {exc}", file=sys.stderr, flush=True)
        return 2
    print(report.summary(), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(_worker_main(sys.argv[1:]))
