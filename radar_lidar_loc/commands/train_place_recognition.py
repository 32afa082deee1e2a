"""`rll train place-recognition`: train the shared-embedding place recognizer on simulated worlds.

Samples come from the simulator's sample API for every (preset, training seed); they are rendered
once into an NPZ cache (default: a folder under the system temp dir, reused across runs with the
same sampling settings). Training seeds must be < 1000: worlds with seeds >= 1000 are kept for
evaluation. Writes the weights (atomically), a YAML record of the command, seeds, commit,
per-epoch results, ranks and devices beside them, a loss-curve PNG, and after every epoch a
checkpoint `<out>.ckpt` that `--resume` continues. Data-parallel under torchrun
(`radar_lidar_loc.training.runtime`; README "Training at scale").
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import yaml

from radar_lidar_loc.atomic_files import write_text
from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.provenance import git_commit, simulator_provenance

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "nn" / "weights" / "place_recognition.pt"


def _seeds(text: str) -> tuple[int, ...]:
    """'1-8' or '1,2,5' -> tuple of ints."""
    out: list[int] = []
    try:
        for part in text.split(","):
            if "-" in part:
                a, b = part.split("-")
                out.extend(range(int(a), int(b) + 1))
            elif part.strip():
                out.append(int(part))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"seeds must look like '1-8' or '1,3,5', got {text!r}") from exc
    return tuple(out)


def _extra_worlds(text: str) -> tuple[tuple[str, int], ...]:
    """'urban:5-8;campus:9' -> (('urban', 5), ..., ('campus', 9))."""
    out: list[tuple[str, int]] = []
    for part in text.split(";"):
        if not part.strip():
            continue
        preset, sep, seeds = part.partition(":")
        if not sep or not preset.strip():
            raise argparse.ArgumentTypeError(f"extra worlds must look like 'urban:5-8', got {part!r}")
        out.extend((preset.strip(), s) for s in _seeds(seeds))
    return tuple(out)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="weights file to write (default: the shipped one)")
    p.add_argument("--presets", default=None, help="comma-separated world presets (default urban,riverside,campus)")
    p.add_argument("--seeds", type=_seeds, default=None, help="training world seeds, e.g. 1-8 (all < 1000)")
    p.add_argument("--extra-worlds", type=_extra_worlds, default=(),
                   help="more training worlds for some presets, e.g. 'urban:5-8' or 'urban:5-8;campus:9' "
                        "(weights the data toward hard presets; all seeds < 1000)")
    p.add_argument("--val-seed", type=int, default=None, help="validation world seed (< 1000, not a training seed)")
    p.add_argument("--routes-per-world", type=int, default=None, help="training routes (~30 places each) per world")
    p.add_argument("--workers", type=int, default=None,
                   help="world-rendering DataLoader worker processes per rank (default 2, niced; 0 = in the training "
                        "process)")
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--batch-places", type=int, default=None)
    p.add_argument("--routes-per-batch", type=int, default=None,
                   help="routes each batch draws its places from (default 2; more = more varied negatives)")
    p.add_argument("--lr", type=float, default=None)
    p.add_argument("--margin", type=float, default=None)
    p.add_argument("--hard-negative-fraction", type=float, default=None,
                   help="share of batch-hard negatives (the rest random valid ones), default 1")
    p.add_argument("--base-channels", type=int, default=None,
                   help="U-Net width of a new network (default 16; not with --init, which keeps its own)")
    p.add_argument("--init", type=Path, default=None,
                   help="start from these place-recognition weights (fine-tuning) instead of random ones")
    p.add_argument("--cache", type=Path, default=None, help="sample cache folder (default: under the temp dir)")
    p.add_argument("--plot", type=Path, default=None, help="loss-curve PNG (default: next to --out)")
    p.add_argument("--device", default="auto",
                   help="auto (CUDA when available, else the CPU), cpu, cuda or cuda:N; mixed precision on CUDA; under "
                        "torchrun each process takes cuda:LOCAL_RANK")
    p.add_argument("--resume", type=Path, default=None, metavar="CHECKPOINT",
                   help="continue the run of this checkpoint (<out>.ckpt, written after every epoch) with its settings; "
                        "--epochs may raise the epoch count")
    p.add_argument("--force", action="store_true", help="overwrite an existing weights file")


def _config(args, named: set[str] | None = None):
    """The training config from the options; `named` gets the names of the fields they set."""
    from radar_lidar_loc.training.place_recognition import TrainConfig

    named = set() if named is None else named

    cfg = TrainConfig()
    over: dict = {}
    if args.presets is not None:
        presets = tuple(s.strip() for s in args.presets.split(",") if s.strip())
        if not presets:
            raise BadInputError("--presets is empty: name at least one of urban, riverside, campus")
        over["presets"] = presets
    for name, attr in (("seeds", "train_seeds"), ("val_seed", "val_seed"), ("routes_per_world", "routes_per_world"),
                       ("workers", "workers"),
                       ("epochs", "epochs"), ("batch_places", "batch_places"), ("routes_per_batch", "routes_per_batch"),
                       ("lr", "lr"), ("margin", "margin"),
                       ("hard_negative_fraction", "hard_negative_fraction"), ("base_channels", "base_channels")):
        v = getattr(args, name)
        if v is not None:
            over[attr] = v
    cfg = replace(cfg, **over)
    named.update(over)
    if cfg.val_seed in cfg.train_seeds:
        raise BadInputError(f"--val-seed {cfg.val_seed} is also a training seed: pick another")
    for preset, seed in args.extra_worlds:
        if seed >= 1000 or seed == cfg.val_seed:
            raise BadInputError(f"--extra-worlds seed {seed} of {preset}: training seeds must be < 1000 and "
                                f"differ from the validation seed {cfg.val_seed}")
    if args.init is not None and args.base_channels is not None:
        raise BadInputError("--base-channels sets the width of a new network; --init keeps the width of its "
                            "weights: pass one of them")
    if cfg.epochs < 1 or cfg.routes_per_world < 1 or cfg.routes_per_batch < 1:
        raise BadInputError("--epochs, --routes-per-world and --routes-per-batch must be >= 1")
    if cfg.workers < 0:
        raise BadInputError("--workers must be >= 0 (0 renders the worlds in the training process)")
    return cfg




def _cache_file(cache_dir: Path, preset: str, seed: int, routes: int, cfg) -> Path:
    from dataclasses import asdict

    from radar_lidar_loc.sim.radar_model import radar_model_fingerprint

    # The radar model's fingerprint: samples rendered before a recalibration are not reused.
    blob = json.dumps([preset, seed, routes, asdict(cfg.samples), 2, radar_model_fingerprint()], sort_keys=True).encode()
    return cache_dir / f"places_{preset}_{seed}_{routes}_{hashlib.sha256(blob).hexdigest()[:12]}.npz"


def _load_worlds(jobs, cfg, cache_dir: Path, progress=None):
    """Place samples of every (world id, preset, seed, routes) job: from the cache, or rendered by
    `cfg.workers` DataLoader workers (`runtime.render_in_workers`)."""
    from radar_lidar_loc.training.place_recognition import PlaceSamples, render_world
    from radar_lidar_loc.training.runtime import render_in_workers

    paths = [_cache_file(cache_dir, p, s, r, cfg) for _, p, s, r in jobs]
    todo = [(p, s, r, cfg.samples, str(path)) for (_, p, s, r), path in zip(jobs, paths, strict=True)
            if not path.is_file()]
    if progress is not None:
        progress.update(len(jobs) - len(todo))
    render_in_workers(todo, render_world, cfg.workers, progress)
    out = []
    for (wid, *_), path in zip(jobs, paths, strict=True):
        s = PlaceSamples.load(path)
        s.world[:] = wid
        s.route[:] = wid * 100 + (s.route % 100)
        out.append(s)
    return out


def _init_model(path: Path):
    """(network with the weights at `path`, the parent's record) for fine-tuning.

    The record is the YAML beside the weights (what `rll train place-recognition` writes), else the
    weights' own meta; it travels into the new record, so the chain stays reproducible even when
    the parent file is later overwritten (as the shipped one is).
    """
    from radar_lidar_loc.errors import BadWeightsError
    from radar_lidar_loc.nn import weights as weight_io
    from radar_lidar_loc.nn.place_recognition_net import PlaceRecognitionNet

    _, meta = weight_io.load_weights(path)
    model = PlaceRecognitionNet.from_meta(meta)
    weight_io.load_into(model, path)
    rec_path = Path(path).with_suffix(".yaml")
    if rec_path.is_file():
        try:
            record = yaml.safe_load(rec_path.read_text())
        except yaml.YAMLError as exc:
            raise BadWeightsError(f"the record {rec_path} of --init is not valid YAML: {exc}") from exc
    else:
        record = meta.get("training")
    return model, record


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from radar_lidar_loc.nn import weights as weight_io
    from radar_lidar_loc.nn.place_recognition_net import PlaceRecognitionNet
    from radar_lidar_loc.training import place_recognition as tp
    from radar_lidar_loc.training import runtime as rtm

    named: set[str] = set()
    cfg = _config(args, named)
    if args.resume is not None and args.init is not None:
        raise BadInputError("--init starts a new run from weights; --resume continues a checkpoint's run: pass one of them")
    out: Path = args.out
    weight_io.set_threads()
    rt = rtm.start(args.device)
    try:
        if rt.is_main and out.exists() and not args.force:
            raise BadInputError(f"{out} exists: pass --force to overwrite it")
        resume = rtm.read_checkpoint(rt, args.resume, "place-recognition") if args.resume is not None else None
        extra_worlds = [tuple(w) for w in args.extra_worlds]
        if resume is not None:
            from radar_lidar_loc.config import load_config

            cfg = rtm.resumed_config(load_config(tp.TrainConfig, resume["config"]), cfg, named)
            saved_extra = [(str(p), int(s)) for p, s in resume["extra_worlds"]]
            if extra_worlds and extra_worlds != saved_extra:
                raise BadInputError("--resume continues the checkpoint's run, whose --extra-worlds differ: leave "
                                    "--extra-worlds out (the checkpoint holds them) or start a new run")
            extra_worlds = saved_extra
        init_model, init_record = _init_model(args.init) if args.init else (None, None)
        init = {"path": str(args.init), "weights_sha256_16": weight_io.weights_hash(args.init)} if args.init else None
        if resume is not None:
            init_model, init_record, init = PlaceRecognitionNet.from_meta(resume["model_meta"]), resume["init_record"], \
                resume["init"]
        cache_dir = args.cache or Path(tempfile.gettempdir()) / "rll_place_recognition_cache"
        cache_dir.mkdir(parents=True, exist_ok=True)
        t_start = time.perf_counter()
        commit = git_commit() if rt.is_main else ""  # the code that trains, not what HEAD is when training ends
        worlds = [(p, s) for p in cfg.presets for s in cfg.train_seeds]
        worlds += [w for w in extra_worlds if w not in worlds]
        if len(worlds) < rt.world_size:
            raise BadInputError(f"{len(worlds)} training worlds for {rt.world_size} ranks: each rank trains on worlds "
                                "of its own; add seeds or start fewer processes")
        # World ids are global (job order): training world i is rank i % ranks's; rank 0 renders the validation worlds.
        jobs = [(i, p, s, cfg.routes_per_world) for i, (p, s) in enumerate(worlds) if i % rt.world_size == rt.rank]
        val_jobs = [(len(worlds) + k, p, cfg.val_seed, cfg.val_routes_per_world) for k, p in enumerate(cfg.presets)]
        val_jobs = val_jobs if rt.is_main else []
        with tqdm(total=len(jobs) + len(val_jobs), desc="rendering worlds", unit="world", file=sys.stderr,
                  disable=not rt.is_main) as bar:
            parts = _load_worlds(jobs + val_jobs, cfg, cache_dir, bar)
        train_set = tp.PlaceSamples.concat(parts[:len(jobs)])
        val_set = tp.PlaceSamples.concat(parts[len(jobs):]) if rt.is_main else None
        t_samples = time.perf_counter() - t_start
        if rt.is_main:
            assert val_set is not None
            print(f"samples: {len(train_set)} training places from {len(jobs)} worlds on rank 0 ({len(worlds)} in all), "
                  f"{len(val_set)} validation places ({t_samples:.0f} s)", file=sys.stderr)

        def bar_factory(total, desc):
            return tqdm(total=total, desc=desc, unit="step", file=sys.stderr, leave=False)

        def log(message):
            print(message, file=sys.stderr)

        where = rt.describe()
        command = "rll " + " ".join(sys.argv[1:]) if Path(sys.argv[0]).name in ("rll", "cli.py") else " ".join(sys.argv)
        runs = list(resume.get("runs", [])) if resume is not None else []
        runs.append({"command": command, "git_commit": commit, "first_epoch": int(resume["epoch"]) + 1 if resume else 1,
                     "distributed": where})
        extra = {"extra_worlds": [list(w) for w in extra_worlds], "init": init, "init_record": init_record, "runs": runs}
        model, history = tp.train(cfg, train_set, val_set, progress_factory=bar_factory if rt.is_main else None,
                                  log=log if rt.is_main else (lambda m: None), model=init_model, runtime=rt,
                                  checkpoint=out.with_suffix(".ckpt"), resume=resume, checkpoint_extra=extra)
        if not rt.is_main:
            return 0
        t_total = time.perf_counter() - t_start
        record = {
            "command": command,
            "git_commit": commit,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "training_seconds": round(t_total, 1),
            "sample_seconds": round(t_samples, 1),
            "train_worlds": [{"preset": p, "seed": s} for p, s in worlds],
            "validation_worlds": [{"preset": p, "seed": cfg.val_seed} for p in cfg.presets],
            "evaluation_seeds": "1000 and above (never used in training)",
            "simulator": simulator_provenance(),
            "config": tp.config_record(cfg),
            "init": init,
            "init_record": init_record,
            "epochs": [{"epoch": i + 1, "loss": round(history["epoch_loss"][i], 5),
                        "val_recall_at_1": {k: round(v, 2) for k, v in history["val"][i].items() if k != "n"},
                        "seconds": round(history["epoch_s"][i], 1),
                        "training_places_per_s": history["samples_per_s"][i]} for i in range(len(history["epoch_loss"]))],
            "torch_threads": int(os.environ.get("RLL_TORCH_THREADS", "1")),
            "distributed": {**where, "batch_places_per_rank": cfg.batch_places,
                            "global_batch_places": cfg.batch_places * rt.world_size,
                            "shards": "training world i on rank i % ranks; rank 0 renders the validation worlds"},
            "checkpoint": str(out.with_suffix(".ckpt")),
        }
        if len(runs) > 1:
            record["runs"] = runs  # resumed: every part of the run, from its first epoch
        model.cpu()
        meta = {**model.meta(), "training": {k: record[k] for k in ("command", "git_commit", "created")},
                "train_seeds": list(cfg.train_seeds), "presets": list(cfg.presets),
                "extra_worlds": [f"{p}:{s}" for p, s in extra_worlds]}
        weight_io.save_weights(model.state_dict(), out, meta)  # and its ONNX twin, what inference runs
        record["weights_sha256_16"] = weight_io.weights_hash(out)
        rec_path = out.with_suffix(".yaml")
        write_text(rec_path, yaml.safe_dump(record, sort_keys=False))
        plot = args.plot or out.with_name(out.stem + "_training.png")
        tp.plot_history(history, plot)
        last = history["val"][-1]
        print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB), {rec_path}, {plot}; total {t_total / 60:.1f} min; "
              f"final val Recall@1 R2L {last['R2L']:.1f}% L2L {last['L2L']:.1f}% R2R {last['R2R']:.1f}%")
        return 0
    finally:
        rt.close()
