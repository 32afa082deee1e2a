"""One network for both jobs (issue 18, item 5): the joint place-recognition head's samples and
training.

The tracking net (`nn.tracking_net`, the shipped weights, frozen) embeds radar BEVs and map
windows for the matcher. The joint head (`nn.joint_head`) describes places from that same
embedding, so global localization needs one network: the scan's embedding the verification
matches with also gives its descriptor, and the map's keyframes are described from the windows
the matcher fetches (`place_recognition.joint_model`). Since the tracking net is not changed,
tracking is unchanged by construction.

Samples (per training world: the simulator's `SampleGenerator` for radar, a map store built by
`rll build-map` from a drive of that world for the lidar side, as `rll train tracking
--map-store` uses them): places every `place_spacing_m` along the mapping drive's keyframes,
each an anchor pose near a keyframe and a positive pose within `positive_radius_m` of it (yaw
jitter, a share driving the other way); per pose the radar scan of another day (at a random
speed; its BEV de-skewed with a slightly wrong velocity for a share of them, raw as the global
localizer sees it without odometry for the rest) and the map window there (`binary_window`, the
matcher's), both embedded by the tracking net and resampled to rings x sectors
(`polar_features`). Features are cached per world (NPZ), so epochs run only the head.

Loss and batches: the place-recognition trainer's (`training.place_recognition`: the triplet loss
over the 8 radar/lidar combinations, in-batch hardest negatives, batches from two routes).

The comparison with the separate network on held-out drives and the real sample is
`evaluation.joint_place_recognition`.

    python -m radar_lidar_loc.training.joint_place_recognition --world urban:1=MAP ... \\
        --val-world urban:900=MAP ... --out HEAD.pt
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from radar_lidar_loc.errors import BadInputError, RllError
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.nn.specs import JointHeadConfig
from radar_lidar_loc.training.place_recognition import (
    PlaceSamples,
    batch_triplet_loss,
    make_batches,
    random_yaw_rolls,
    validation_recalls,
)

RESOLUTION_M = 0.5     # the tracking matcher's pixel (its default MatcherConfig)
IMAGE_PX = 256         # radar BEV and keyframe window side: the matcher's radar_px


@dataclass
class JointSampleConfig:
    """How places are drawn along a map store's keyframes (m, deg; module docstring)."""

    place_spacing_m: float = 4.0
    route_length_m: float = 150.0       # consecutive places form a route (batches mine negatives in two)
    anchor_lateral_m: float = 0.3       # anchor jitter about the keyframe (sigma)
    anchor_yaw_deg: float = 2.0
    positive_radius_m: float = 1.5
    positive_yaw_deg: float = 10.0
    reverse_fraction: float = 0.2
    negative_min_m: float = 5.0
    max_speed_mps: float = 12.0
    deskew_fraction: float = 0.5        # radar BEVs de-skewed (with odometry); the rest raw


@dataclass
class JointTrainConfig:
    """The head's training recipe (recorded in the weights' meta)."""

    epochs: int = 30
    batch_places: int = 16
    routes_per_batch: int = 2
    lr: float = 2e-3
    lr_decay: float = 0.93
    margin: float = 0.5
    hard_negative_fraction: float = 1.0
    seed: int = 0
    samples: JointSampleConfig = field(default_factory=JointSampleConfig)


def tracking_embedder():
    """The shipped tracking net under OpenCV, as the tracker loads it (the joint head's frozen
    backbone)."""
    from radar_lidar_loc.tracking.localizer import LocalizerConfig
    from radar_lidar_loc.tracking.scan_matching import make_embedder

    return make_embedder(LocalizerConfig())


def _offset(pose: np.ndarray, forward: float, left: float, dyaw: float) -> np.ndarray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.array([pose[0] + c * forward - s * left, pose[1] + s * forward + c * left,
                     math.remainder(pose[2] + dyaw, 2 * math.pi)])


def generate_places(preset: str, seed: int, store_dir: str | Path, cfg: JointSampleConfig, world_id: int,
                    head_cfg: JointHeadConfig = JointHeadConfig(), progress: bool = True) -> PlaceSamples:
    """Places of one world (module docstring): radar and lidar (N, 2, C, rings, sectors) float16
    features on `head_cfg`'s polar grid (C: its U-Net's channels)."""
    from tqdm import tqdm

    from radar_lidar_loc.mapping.store import MapStore
    from radar_lidar_loc.nn.specs import training_doppler_beta
    from radar_lidar_loc.place_recognition.polar_features import polar_features
    from radar_lidar_loc.sim.samples import SampleGenerator
    from radar_lidar_loc.tracking.bev import radar_bev
    from radar_lidar_loc.training.tracking import BuiltMapSampler

    if seed >= 1000:
        raise BadInputError(f"seed {seed} is an evaluation seed (>= 1000): never train on it")
    hc = head_cfg
    gen = SampleGenerator(preset, seed)
    store = MapStore(store_dir)
    sampler = BuiltMapSampler(gen, store)
    emb = tracking_embedder()
    beta = training_doppler_beta(emb.net.meta)  # the Doppler shift undone as the tracker undoes it
    rng = np.random.default_rng([seed, 5151, world_id])
    kf = store.keyframe_data().poses  # (K, 3) base_link, in drive order
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(kf[:, :2], axis=0).T))])
    idx = np.unique(np.searchsorted(arc, np.arange(0.0, arc[-1], cfg.place_spacing_m)).clip(0, len(kf) - 1))

    def features(image: np.ndarray, kind: str) -> np.ndarray:
        e = emb.embed(image, kind)
        if hc.image_channel:
            e = np.concatenate([e, image[None]])
        return polar_features(e, RESOLUTION_M, hc.rings, hc.sectors, hc.max_range_m, hc.supersample)

    n = len(idx)
    shape = (n, 2, hc.unet_channels, hc.rings, hc.sectors)
    radar, lidar = np.zeros(shape, np.float16), np.zeros(shape, np.float16)
    poses = np.zeros((n, 2, 3))
    for i, k in enumerate(tqdm(idx, desc=f"{preset} {seed} places", file=sys.stderr, disable=not progress)):
        a = _offset(kf[k], 0.0, rng.normal(0, cfg.anchor_lateral_m), math.radians(rng.normal(0, cfg.anchor_yaw_deg)))
        r, th = cfg.positive_radius_m * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
        dyaw = math.radians(rng.normal(0, cfg.positive_yaw_deg)) + (math.pi if rng.uniform() < cfg.reverse_fraction
                                                                    else 0.0)
        poses[i] = (a, _offset(a, r * math.cos(th), r * math.sin(th), dyaw))
        for j in range(2):
            base = Pose2.from_array(poses[i, j])
            speed = rng.uniform(0.0, cfg.max_speed_mps)
            velocity = (speed, 0.0, rng.normal(0.0, 0.1) * min(1.0, speed / 3.0))
            scan = gen.radar_scan(base, velocity, day=1 + int(rng.integers(1000)), rng=rng)
            if rng.uniform() < cfg.deskew_fraction:
                est = (velocity[0] + rng.normal(0, 0.3), rng.normal(0, 0.1), velocity[2] + rng.normal(0, 0.01))
                bev = radar_bev(scan, RESOLUTION_M, IMAGE_PX, est, beta)
            else:
                bev = radar_bev(scan, RESOLUTION_M, IMAGE_PX)
            radar[i, j] = features(bev, "radar")
            lidar[i, j] = features(sampler.map_window(base @ gen.base_to_radar, IMAGE_PX, RESOLUTION_M), "map")
    route = world_id * 1000 + (arc[idx] // cfg.route_length_m).astype(np.int64)
    return PlaceSamples(poses, radar, lidar, np.full(n, world_id, np.int64), route)


def world_places(entries: list[str], cfg: JointSampleConfig, head_cfg: JointHeadConfig, cache: Path,
                 first_id: int = 0, progress: bool = True) -> PlaceSamples:
    """Places of the worlds "PRESET:SEED=MAP_DIR", read from or written to `cache`/PRESET_SEED.npz
    (one cache per polar grid and channel layout: the caller names it)."""
    from radar_lidar_loc.training.tracking import parse_map_stores

    parts = []
    cache.mkdir(parents=True, exist_ok=True)
    for wid, ((preset, seed), store) in enumerate(parse_map_stores(entries).items(), start=first_id):
        path = cache / f"{preset}_{seed}.npz"
        if not path.is_file():
            generate_places(preset, seed, store, cfg, wid, head_cfg, progress).save(path)
        part = PlaceSamples.load(path)
        if part.radar.shape[2] != head_cfg.unet_channels:
            raise BadInputError(f"cached places {path} have {part.radar.shape[2]} channels, the head takes "
                                f"{head_cfg.unet_channels}: pass another --cache")
        parts.append(part)
    return PlaceSamples.concat(parts)


def describe(head, features: np.ndarray, batch: int = 256) -> np.ndarray:
    """(N, C, R, S) features -> (N, D) descriptors with the torch head (eval mode, no grad)."""
    import torch

    head.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(features), batch):
            out.append(head(torch.from_numpy(features[i:i + batch].astype(np.float32)))[1].numpy())
    return np.concatenate(out)


def train(cfg: JointTrainConfig, train_set: PlaceSamples, val_set: PlaceSamples, head_cfg: JointHeadConfig,
          log=print):
    """Train a `JointPlaceHead` of `head_cfg` (its polar grid the samples'); returns (the head of
    the best validation R2L epoch, history)."""
    import copy

    import torch

    from radar_lidar_loc.nn.joint_head import JointPlaceHead

    torch.manual_seed(cfg.seed)
    head = JointPlaceHead(head_cfg)
    opt = torch.optim.Adam(head.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=cfg.lr_decay)
    history: dict = {"epoch_loss": [], "val": [], "epoch_s": []}
    best, best_r2l = copy.deepcopy(head), -1.0
    for epoch in range(cfg.epochs):
        t0 = time.perf_counter()
        head.train()
        rng = np.random.default_rng([cfg.seed, epoch])
        losses = []
        for idx in make_batches(train_set, cfg, rng):
            feats = np.stack([train_set.radar[idx], train_set.lidar[idx]], axis=2).astype(np.float32)
            feats = random_yaw_rolls(feats, rng)
            _, desc = head(torch.from_numpy(feats.reshape(-1, *feats.shape[3:])))
            loss, _ = batch_triplet_loss(desc.reshape(len(idx), 2, 2, -1), train_set, idx, cfg.samples.negative_min_m,
                                         cfg.hard_negative_fraction, cfg.margin, rng)
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
        sched.step()
        val = validation_recalls(lambda features: describe(head, features), val_set)
        history["epoch_loss"].append(float(np.mean(losses)))
        history["val"].append(val)
        history["epoch_s"].append(time.perf_counter() - t0)
        if val["R2L"] > best_r2l:
            best, best_r2l = copy.deepcopy(head), val["R2L"]
        log(f"epoch {epoch + 1}: loss {history['epoch_loss'][-1]:.4f}  val Recall@1 R2L {val['R2L']:.1f}%  "
            f"L2L {val['L2L']:.1f}%  R2R {val['R2R']:.1f}%  ({history['epoch_s'][-1]:.0f} s)")
    history["best_epoch"] = 1 + int(np.argmax([v["R2L"] for v in history["val"]]))
    return best.eval(), history


# ----------------------------------------------------------------------------------- command line


def _train_main(args) -> int:
    import torch
    import yaml

    from radar_lidar_loc.nn.weights import WEIGHTS_DIR, save_weights, set_threads, weights_hash
    from radar_lidar_loc.provenance import git_commit

    set_threads()
    cfg = JointTrainConfig(epochs=args.epochs, lr=args.lr, seed=args.seed)
    t0 = time.perf_counter()
    head_cfg = JointHeadConfig(base_channels=args.base_channels, levels=args.levels, image_channel=args.image_channel)
    tr = world_places(args.world, cfg.samples, head_cfg, Path(args.cache))
    val = world_places(args.val_world, cfg.samples, head_cfg, Path(args.cache), first_id=len(args.world))
    sample_s = time.perf_counter() - t0
    print(f"{len(tr)} training places, {len(val)} validation places ({sample_s:.0f} s)")
    head, history = train(cfg, tr, val, head_cfg)
    record = {"command": "python -m radar_lidar_loc.training.joint_place_recognition " + " ".join(sys.argv[1:]),
              "git_commit": git_commit(), "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
              "train_worlds": list(args.world), "validation_worlds": list(args.val_world),
              "evaluation_seeds": "1000 and above (never used in training)", "config": asdict(cfg),
              "tracking_weights_sha256_16": weights_hash(WEIGHTS_DIR / "tracking.pt"),
              "places": {"train": len(tr), "validation": len(val)}, "sample_seconds": round(sample_s, 1),
              "torch_threads": torch.get_num_threads(),
              "history": history}
    save_weights(head.state_dict(), args.out, {**head.meta(), "record": yaml.safe_dump(record, sort_keys=False)})
    Path(args.out).with_suffix(".yaml").write_text(yaml.safe_dump(record, sort_keys=False))
    print(f"best epoch {history['best_epoch']}: wrote {args.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    t = argparse.ArgumentParser(prog="python -m radar_lidar_loc.training.joint_place_recognition",
                                description="train the joint place-recognition head on the tracking net's "
                                            "embedding (compare it: python -m "
                                            "radar_lidar_loc.evaluation.joint_place_recognition)")
    t.add_argument("--world", action="append", required=True, help="PRESET:SEED=MAP_DIR of a training world")
    t.add_argument("--val-world", action="append", required=True, help="PRESET:SEED=MAP_DIR of a validation world")
    t.add_argument("--out", required=True)
    t.add_argument("--cache", default="runs/joint_places")
    t.add_argument("--epochs", type=int, default=JointTrainConfig.epochs)
    t.add_argument("--lr", type=float, default=JointTrainConfig.lr)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--base-channels", type=int, default=JointHeadConfig.base_channels, help="the head U-Net's width")
    t.add_argument("--levels", type=int, default=JointHeadConfig.levels, help="the head U-Net's resolution levels")
    t.add_argument("--image-channel", action="store_true", help="the embedded image as one more channel")
    args = t.parse_args(argv)
    try:
        return _train_main(args)
    except RllError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
