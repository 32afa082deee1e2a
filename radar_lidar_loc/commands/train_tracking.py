"""`rll train tracking`: train the shared-embedding tracking net on simulated pairs.

Writes the weights (`--out`, default the shipped `nn/weights/tracking.pt`), a YAML record beside
them (command, config, seeds, git commit, validation RMSE per epoch, time, ranks and devices), a
loss-curve PNG, and after every epoch a checkpoint `<out>.ckpt` that `--resume` continues.
Data-parallel under torchrun (`radar_lidar_loc.training.runtime`; README "Training at scale").
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from radar_lidar_loc.atomic_files import save_figure, write_text
from radar_lidar_loc.errors import BadInputError, BadWeightsError
from radar_lidar_loc.provenance import git_commit, simulator_provenance


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from radar_lidar_loc.nn.specs import DEFAULT_TRACKING_WEIGHTS

    parser.add_argument("--out", type=Path, default=DEFAULT_TRACKING_WEIGHTS,
                        help="weights file to write (its ONNX twin is written beside it)")
    parser.add_argument("--config", type=Path, help="YAML with TrackingTrainConfig fields")
    parser.add_argument("--presets", nargs="+", help="world presets (default: urban riverside campus)")
    parser.add_argument("--seeds", type=int, nargs="+", help="training world seeds (< 1000)")
    parser.add_argument("--pairs", type=int, help="training pairs")
    parser.add_argument("--val-pairs", type=int, help="validation pairs")
    parser.add_argument("--epochs", type=int, help="epochs")
    parser.add_argument("--init", type=Path, help="start from these weights (fine-tuning) instead of random")
    parser.add_argument("--lr", type=float, help="learning rate")
    parser.add_argument("--sample-seed", type=int, help="seed of the pair sampling (places, offsets)")
    parser.add_argument("--map-store", action="append", metavar="PRESET:SEED=DIR",
                        help="map windows of that training world from this map store (rll build-map of one of "
                             "its drives) instead of the simulator's raster; repeatable")
    parser.add_argument("--workers", type=int, help="pair-rendering DataLoader worker processes per rank (default 2, "
                                                    "niced; 0 = in the training process)")
    parser.add_argument("--device", default="auto",
                        help="auto (CUDA when available, else the CPU), cpu, cuda or cuda:N; mixed precision on CUDA; "
                             "under torchrun each process takes cuda:LOCAL_RANK")
    parser.add_argument("--resume", type=Path, metavar="CHECKPOINT",
                        help="continue the run of this checkpoint (<out>.ckpt, written after every epoch) with its "
                             "settings; --epochs may raise the epoch count")
    parser.add_argument("--force", action="store_true", help="overwrite an existing weights file")




def _plot_losses(history: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    for key, label in (("step_loss", "total"), ("step_l1", "L1 cross entropy"), ("step_l2", "L2 (m^2 + deg^2)")):
        v = np.asarray(history[key])
        k = max(1, len(v) // 50)
        a.plot(np.convolve(v, np.ones(k) / k, mode="valid"), label=label)
    a.set_yscale("log")
    a.set_xlabel("step")
    a.set_title("training loss (running mean)")
    a.legend()
    ep = np.arange(len(history["val"]))
    b.plot(ep, [v["rmse_translation_m"] for v in history["val"]], "o-", label="translation RMSE (m)")
    b.plot(ep, [v["rmse_rotation_deg"] for v in history["val"]], "s-", label="rotation RMSE (deg)")
    b.set_xlabel("epoch")
    b.set_title("validation")
    b.legend()
    fig.tight_layout()
    save_figure(fig, path, dpi=90)


def _config(args: argparse.Namespace):
    """(config from --config and the options, the names of the fields they set)."""
    import dataclasses

    from radar_lidar_loc.config import load_config, read_yaml_mapping
    from radar_lidar_loc.training.tracking import TrackingTrainConfig

    cfg = load_config(TrackingTrainConfig, args.config) if args.config else TrackingTrainConfig()
    named = set(read_yaml_mapping(args.config)) if args.config else set()
    overrides = {"presets": args.presets, "train_seeds": args.seeds, "train_pairs": args.pairs,
                 "val_pairs": args.val_pairs, "epochs": args.epochs, "lr": args.lr, "sample_seed": args.sample_seed,
                 "map_stores": args.map_store, "workers": args.workers}
    overrides = {k: v for k, v in overrides.items() if v is not None}
    return dataclasses.replace(cfg, **overrides), named | set(overrides)


def run(args: argparse.Namespace) -> int:
    import torch
    import yaml
    from tqdm import tqdm

    from radar_lidar_loc.config import config_to_dict, load_config
    from radar_lidar_loc.mapping.store import MapStore
    from radar_lidar_loc.nn.tracking_net import TrackingNet, save_tracking_net
    from radar_lidar_loc.nn.weights import set_threads
    from radar_lidar_loc.training import runtime as rtm
    from radar_lidar_loc.training.tracking import TrackingTrainConfig, pair_chunks, parse_map_stores, render_pairs, train

    out: Path = args.out
    cfg, named = _config(args)
    if args.resume is not None and args.init is not None:
        raise BadInputError("--init starts a new run from weights; --resume continues a checkpoint's run: pass one of them")
    set_threads()
    rt = rtm.start(args.device)
    try:
        if rt.is_main and out.exists() and not args.force:
            raise BadInputError(f"{out} exists: pass --force to overwrite it")
        resume = rtm.read_checkpoint(rt, args.resume, "tracking") if args.resume is not None else None
        if resume is not None:
            cfg = rtm.resumed_config(load_config(TrackingTrainConfig, resume["config"]), cfg, named)
        t_start = time.time()
        stores = parse_map_stores(cfg.map_stores)
        unknown = [k for k in stores if k[0] not in cfg.presets or k[1] not in cfg.train_seeds]
        if unknown:
            raise BadInputError(f"map stores {unknown} are not training worlds (presets x train_seeds)")
        for path in stores.values():
            MapStore(path)  # a bad store is named here, not in a rendering worker
        if cfg.train_pairs // rt.world_size < cfg.batch:
            raise BadInputError(f"{cfg.train_pairs} training pairs over {rt.world_size} ranks leave fewer than a batch "
                                f"({cfg.batch}) per rank: raise --pairs")
        chunks = len(pair_chunks(cfg, "train", rt.rank, rt.world_size)) + (len(pair_chunks(cfg, "val")) if rt.is_main else 0)
        with tqdm(total=chunks, desc="simulating pairs", unit="world", disable=not rt.is_main) as bar:
            train_set, val_set = render_pairs(cfg, rt.rank, rt.world_size, validation=rt.is_main, progress=bar)
        t_samples = time.time() - t_start
        torch.manual_seed(cfg.sample_seed)
        net = TrackingNet(cfg.spec)
        init_record = resume.get("init_record") if resume is not None else None
        if args.init:
            from radar_lidar_loc.nn.weights import load_into

            # The parent's record travels with the fine-tuned weights: the chain stays reproducible
            # even when the parent file is later overwritten (as the shipped one is).
            try:
                init_record = yaml.safe_load(load_into(net, args.init).get("record", "") or "null")
            except yaml.YAMLError as exc:
                raise BadWeightsError(f"weights file {args.init} has an unreadable record: {exc}") from exc
        init = resume.get("init") if resume is not None else (str(args.init) if args.init else None)

        def bar_factory(total, desc):
            return tqdm(total=total, desc=desc, unit="batch")

        def log(message):
            print(message, file=sys.stderr)

        git_head = git_commit() if rt.is_main else ""  # the code that trains, not what HEAD is when training ends
        where = rt.describe()
        command = "rll train tracking " + " ".join(sys.argv[3:] if sys.argv[1:3] == ["train", "tracking"] else sys.argv[1:])
        runs = list(resume.get("runs", [])) if resume is not None else []
        runs.append({"command": command, "git_head": git_head, "first_epoch": int(resume["epoch"]) + 1 if resume else 1,
                     "distributed": where})
        history = train(net, train_set, val_set, cfg, bar_factory if rt.is_main else None,
                        log=log if rt.is_main else (lambda m: None), runtime=rt, checkpoint=out.with_suffix(".ckpt"),
                        resume=resume, checkpoint_extra={"init": init, "init_record": init_record, "runs": runs})
        if not rt.is_main:
            return 0
        record = {
            "command": command,
            "git_head": git_head,
            "config": config_to_dict(cfg),
            "init": init,
            "init_record": init_record,
            "train_seeds": list(cfg.train_seeds),
            "val_seeds": list(cfg.val_seeds),
            "eval_seeds_excluded": ">= 1000",
            "simulator": simulator_provenance(),
            "validation": history["val"],
            "temperature": float(net.temperature.detach()),
            "wall_time_s": round(time.time() - t_start, 1),
            "sample_seconds": round(t_samples, 1),
            "epoch_seconds": history["epoch_s"],
            "training_samples_per_s": history["samples_per_s"],
            "torch_threads": int(torch.get_num_threads()),
            "distributed": {**where, "batch_per_rank": cfg.batch, "global_batch": cfg.batch * rt.world_size,
                            "shards": "each rank renders train_pairs / ranks pairs of its own, seeded by "
                                      "(sample_seed, rank, world); rank 0 the validation pairs"},
            "checkpoint": str(out.with_suffix(".ckpt")),
        }
        if len(runs) > 1:
            record["runs"] = runs  # resumed: every part of the run, from its first epoch
        net.cpu()
        save_tracking_net(net, out, {"record": yaml.safe_dump(record, sort_keys=False)})
        yml = out.with_suffix(".yaml")
        write_text(yml, yaml.safe_dump(record, sort_keys=False))
        _plot_losses(history, out.with_name(out.stem + "_loss.png"))
        print(f"wrote {out}, {yml} and {out.with_name(out.stem + '_loss.png')}; validation {history['val'][-1]}")
        return 0
    finally:
        rt.close()
