"""`rll train tracking`: train the shared-embedding tracking net on simulated pairs.

Writes the weights (`--out`, default the shipped `nn/weights/tracking.pt`), a YAML record beside
them (command, config, seeds, git commit, validation RMSE per epoch, time) and a loss-curve PNG.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from radar_lidar_loc.atomic_files import save_figure, write_text
from radar_lidar_loc.errors import BadInputError, BadWeightsError
from radar_lidar_loc.provenance import git_commit


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # The default path without importing torch (keeps `rll --help` fast); equals
    # nn.tracking_net.DEFAULT_TRACKING_WEIGHTS.
    from radar_lidar_loc.nn.weights import WEIGHTS_DIR

    parser.add_argument("--out", type=Path, default=WEIGHTS_DIR / "tracking.pt", help="weights file to write")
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


def run(args: argparse.Namespace) -> int:
    import dataclasses

    import numpy as np
    import yaml
    from tqdm import tqdm

    from radar_lidar_loc.config import config_to_dict, load_config
    from radar_lidar_loc.mapping.store import MapStore
    from radar_lidar_loc.nn.tracking_net import TrackingNet, save_tracking_net
    from radar_lidar_loc.nn.weights import set_threads
    from radar_lidar_loc.training.tracking import BuiltMapSampler, TrackingTrainConfig, make_pairs, parse_map_stores, train

    out: Path = args.out
    if out.exists() and not args.force:
        raise BadInputError(f"{out} exists: pass --force to overwrite it")
    cfg = load_config(TrackingTrainConfig, args.config) if args.config else TrackingTrainConfig()
    overrides = {"presets": args.presets, "train_seeds": args.seeds, "train_pairs": args.pairs,
                 "val_pairs": args.val_pairs, "epochs": args.epochs, "lr": args.lr, "sample_seed": args.sample_seed,
                 "map_stores": args.map_store}
    cfg = dataclasses.replace(cfg, **{k: v for k, v in overrides.items() if v is not None})
    set_threads()
    from radar_lidar_loc.sim.samples import SampleGenerator

    t_start = time.time()
    rng = np.random.default_rng(cfg.sample_seed)
    stores = parse_map_stores(cfg.map_stores)
    unknown = [k for k in stores if k[0] not in cfg.presets or k[1] not in cfg.train_seeds]
    if unknown:
        raise BadInputError(f"map stores {unknown} are not training worlds (presets x train_seeds)")
    train_gens = []
    for s in cfg.train_seeds:
        for p in cfg.presets:
            gen = SampleGenerator(p, s)
            train_gens.append(BuiltMapSampler(gen, MapStore(stores[(p, s)])) if (p, s) in stores else gen)
    val_gens = [SampleGenerator(p, s) for s in cfg.val_seeds for p in cfg.presets]
    with tqdm(total=cfg.train_pairs + cfg.val_pairs, desc="simulating pairs", unit="pair") as bar:
        train_set = make_pairs(train_gens, cfg.train_pairs, cfg, rng, bar)
        val_set = make_pairs(val_gens, cfg.val_pairs, cfg, rng, bar)
    net = TrackingNet(cfg.spec)
    init_record = None
    if args.init:
        from radar_lidar_loc.nn.weights import load_into

        # The parent's record travels with the fine-tuned weights: the chain stays reproducible
        # even when the parent file is later overwritten (as the shipped one is).
        try:
            init_record = yaml.safe_load(load_into(net, args.init).get("record", "") or "null")
        except yaml.YAMLError as exc:
            raise BadWeightsError(f"weights file {args.init} has an unreadable record: {exc}") from exc

    def bar_factory(total, desc):
        return tqdm(total=total, desc=desc, unit="batch")

    git_head = git_commit()  # the code that trains, not what HEAD is when training ends
    history = train(net, train_set, val_set, cfg, bar_factory, log=lambda m: print(m, file=sys.stderr))
    record = {
        "command": "rll train tracking " + " ".join(sys.argv[3:] if sys.argv[1:3] == ["train", "tracking"] else sys.argv[1:]),
        "git_head": git_head,
        "config": config_to_dict(cfg),
        "init": str(args.init) if args.init else None,
        "init_record": init_record,
        "train_seeds": list(cfg.train_seeds),
        "val_seeds": list(cfg.val_seeds),
        "eval_seeds_excluded": ">= 1000",
        "validation": history["val"],
        "temperature": float(net.temperature.detach()),
        "wall_time_s": round(time.time() - t_start, 1),
        "torch_threads": int(__import__("torch").get_num_threads()),
    }
    save_tracking_net(net, out, {"record": yaml.safe_dump(record, sort_keys=False)})
    yml = out.with_suffix(".yaml")
    write_text(yml, yaml.safe_dump(record, sort_keys=False))
    _plot_losses(history, out.with_name(out.stem + "_loss.png"))
    print(f"wrote {out}, {yml} and {out.with_name(out.stem + '_loss.png')}; validation {history['val'][-1]}")
    return 0
