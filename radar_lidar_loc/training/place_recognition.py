"""Training the shared-embedding place recognizer: samples, the 8-combination triplet loss, the loop.

Data: "places" drawn from the simulator's sample API (`radar_lidar_loc.sim.samples.SampleGenerator`):
per place an anchor pose on a road, a positive pose within `positive_radius_m` (1.5 m) and a hard
negative `hard_negative_range_m` (6-15 m) along the road, each rendered as a radar ring x sector
image and a lidar-submap occupancy ring x sector image. Samples are generated once per (preset,
seed) into an NPZ cache, so epochs only run the network.

Loss (the paper's eq. 1): for each triplet and every one of the 2^3 modality choices F = (anchor,
positive, negative) in {radar, lidar}^3, ``max(0, m + |a_F - p_F| - |a_F - n_F|)`` averaged over
the 8 choices and the batch. Each place's negative is mined in the batch: the hardest (closest in
descriptor space) of the other places' images that lie beyond `negative_min_m` (5 m) or in another
world, the place's own hard negative included.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from radar_lidar_loc.errors import BadInputError

RADAR, LIDAR = 0, 1
MODALITIES = ("radar", "lidar")
COMBINATIONS = tuple(itertools.product(range(2), repeat=3))  # (anchor, positive, negative) modality


# ------------------------------------------------------------------------------------------ loss


def triplet_loss_all_combinations(anchor, positive, negative, margin: float):
    """The paper's triplet loss over all 8 modality combinations.

    Args:
        anchor, positive, negative: (B, 2, D) torch descriptors; index 1 is the modality
            (0 = radar, 1 = lidar), so every triplet has both modalities of each of its places.
        margin: m of the hinge (descriptor units; descriptors are unit-norm here).
    Returns:
        (loss, per_combination): the mean over batch and combinations, and (8,) means per
        combination in `COMBINATIONS` order.
    """
    import torch

    if anchor.shape != positive.shape or anchor.shape != negative.shape or anchor.dim() != 3 or anchor.shape[1] != 2:
        raise BadInputError(f"triplet loss needs three (B, 2, D) tensors, got {tuple(anchor.shape)}, "
                            f"{tuple(positive.shape)}, {tuple(negative.shape)}")
    terms = []
    for ma, mp, mn in COMBINATIONS:
        a = anchor[:, ma]
        d_pos = torch.linalg.vector_norm(a - positive[:, mp], dim=-1)
        d_neg = torch.linalg.vector_norm(a - negative[:, mn], dim=-1)
        terms.append(torch.relu(margin + d_pos - d_neg))
    per = torch.stack(terms, dim=0)  # (8, B)
    return per.mean(), per.mean(dim=1)


def mine_negatives(anchor, candidates, anchor_xy: np.ndarray, anchor_world: np.ndarray,
                   cand_xy: np.ndarray, cand_world: np.ndarray, negative_min_m: float) -> np.ndarray:
    """Index of the hardest valid negative candidate per anchor (batch-hard mining).

    Args:
        anchor: (B, 2, D) descriptors; candidates: (C, 2, D).
        anchor_xy (B, 2), cand_xy (C, 2): world positions (m); *_world: integer world ids.
        negative_min_m: a candidate in the same world must be at least this far away.
    Returns:
        (B,) candidate indices; the hardness is the mean over the 4 (anchor, negative) modality
        pairs of the descriptor distance.
    """
    import torch

    with torch.no_grad():
        d = torch.cdist(anchor.reshape(-1, anchor.shape[-1]), candidates.reshape(-1, candidates.shape[-1]))
        d = d.reshape(anchor.shape[0], 2, candidates.shape[0], 2).mean(dim=(1, 3)).cpu().numpy()
    sep = np.linalg.norm(anchor_xy[:, None, :] - cand_xy[None, :, :], axis=-1)
    valid = (anchor_world[:, None] != cand_world[None, :]) | (sep >= negative_min_m)
    if not valid.any(axis=1).all():
        raise BadInputError("a batch anchor has no valid negative: use more places per batch")
    d = np.where(valid, d, np.inf)
    return np.argmin(d, axis=1)


# ------------------------------------------------------------------------------------------ data


@dataclass
class SampleConfig:
    """How training places are drawn (distances in metres, angles in degrees)."""

    rings: int = 40
    sectors: int = 120
    max_range_m: float = 80.0
    positive_radius_m: float = 1.5
    positive_yaw_deg: float = 15.0
    reverse_fraction: float = 0.25       # positives seen driving the other way
    hard_negative_range_m: tuple[float, float] = (6.0, 15.0)
    negative_min_m: float = 5.0
    voxel_m: float = 0.5                 # lidar submap voxel before counting points per cell
    height_band_m: tuple[float, float] = (0.3, 3.0)  # above ground; the map builder's band (radar height + -1.0..1.5)
    min_points: int = 3
    inner_rings_zeroed: int = 2


@dataclass
class PlaceSamples:
    """Places of one or more worlds: 3 poses each (anchor, positive, hard negative).

    poses (N, 3, 3) map frame (x, y, yaw); radar, lidar (N, 3, rings, sectors) float32; world (N,).
    """

    poses: np.ndarray
    radar: np.ndarray
    lidar: np.ndarray
    world: np.ndarray

    def __len__(self) -> int:
        return len(self.poses)

    @staticmethod
    def concat(parts: list[PlaceSamples]) -> PlaceSamples:
        names = ("poses", "radar", "lidar", "world")
        return PlaceSamples(*(np.concatenate([getattr(p, f) for p in parts]) for f in names))

    def save(self, path: Path) -> None:
        tmp = path.with_name(path.stem + ".tmp.npz")
        np.savez(tmp, poses=self.poses, radar=self.radar, lidar=self.lidar, world=self.world)
        tmp.replace(path)

    @staticmethod
    def load(path: Path) -> PlaceSamples:
        with np.load(path, allow_pickle=False) as z:
            return PlaceSamples(z["poses"], z["radar"], z["lidar"], z["world"])


def lidar_ring_sector(points: np.ndarray, cfg: SampleConfig) -> np.ndarray:
    """Lidar submap (N, >=3) base frame -> occupancy ring x sector image, as the map keyframes are built."""
    from radar_lidar_loc import lidar

    pts = np.asarray(points, dtype=np.float32)
    pts = lidar.height_band(pts, cfg.height_band_m[0], cfg.height_band_m[1])
    pts = lidar.voxel_downsample(pts, cfg.voxel_m) if cfg.voxel_m > 0 and len(pts) else pts
    return lidar.ring_sector_occupancy(pts[:, :2], cfg.rings, cfg.sectors, cfg.max_range_m, cfg.min_points,
                                       cfg.inner_rings_zeroed)


def _offset_pose(pose: np.ndarray, forward: float, left: float, dyaw: float) -> np.ndarray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    yaw = (pose[2] + dyaw + math.pi) % (2 * math.pi) - math.pi
    return np.array([pose[0] + c * forward - s * left, pose[1] + s * forward + c * left, yaw])


def generate_places(preset: str, seed: int, n_places: int, cfg: SampleConfig, world_id: int,
                    progress=None) -> PlaceSamples:
    """Render `n_places` places of the world (preset, seed) with the simulator's sample API."""
    from radar_lidar_loc.geometry import Pose2
    from radar_lidar_loc.place_recognition.descriptors import radar_ring_sector
    from radar_lidar_loc.sim.samples import SampleGenerator

    gen = SampleGenerator(preset, seed)
    rng = np.random.default_rng(seed * 7919 + 17)
    poses = np.zeros((n_places, 3, 3))
    radar = np.zeros((n_places, 3, cfg.rings, cfg.sectors), dtype=np.float32)
    lid = np.zeros_like(radar)
    for i in range(n_places):
        p0 = gen.random_road_pose(rng)
        a = np.array([p0.x, p0.y, p0.yaw]) if isinstance(p0, Pose2) else np.asarray(p0, dtype=float)[:3]
        r = cfg.positive_radius_m * math.sqrt(rng.uniform())
        th = rng.uniform(0, 2 * math.pi)
        dyaw = math.radians(rng.normal(0.0, cfg.positive_yaw_deg))
        if rng.uniform() < cfg.reverse_fraction:
            dyaw += math.pi
        pos = _offset_pose(a, r * math.cos(th), r * math.sin(th), dyaw)
        dist = rng.uniform(*cfg.hard_negative_range_m) * rng.choice([-1.0, 1.0])
        neg = _offset_pose(a, dist, rng.normal(0.0, 0.5), math.radians(rng.normal(0.0, cfg.positive_yaw_deg)))
        poses[i] = (a, pos, neg)
        for j in range(3):
            pose = Pose2.from_array(poses[i, j])
            radar[i, j] = radar_ring_sector(gen.radar_scan(pose), cfg.rings, cfg.sectors, cfg.max_range_m)
            lid[i, j] = lidar_ring_sector(np.asarray(gen.lidar_submap(pose)), cfg)
        if progress is not None:
            progress.update(1)
    return PlaceSamples(poses, radar, lid, np.full(n_places, world_id, dtype=np.int64))


# ------------------------------------------------------------------------------------------ loop


@dataclass
class TrainConfig:
    """Training recipe (written into the weights' meta and the YAML record)."""

    presets: tuple[str, ...] = ("urban", "riverside", "campus")
    train_seeds: tuple[int, ...] = tuple(range(1, 9))       # evaluation uses seeds >= 1000
    val_seed: int = 900
    places_per_world: int = 60
    val_places_per_world: int = 40
    epochs: int = 12
    batch_places: int = 12
    lr: float = 2e-3
    lr_decay: float = 0.9
    margin: float = 0.5
    seed: int = 0
    samples: SampleConfig = field(default_factory=SampleConfig)

    def __post_init__(self) -> None:
        if any(s >= 1000 for s in self.train_seeds) or self.val_seed >= 1000:
            raise BadInputError("training and validation seeds must be < 1000: seeds >= 1000 are evaluation worlds")
        if self.batch_places < 2:
            raise BadInputError("batch_places must be >= 2 (negatives are mined in the batch)")


def recall_at_1(db_desc: np.ndarray, db_xy: np.ndarray, q_desc: np.ndarray, q_xy: np.ndarray,
                db_world: np.ndarray, q_world: np.ndarray, threshold_m: float = 3.0) -> float:
    """Percentage of queries whose nearest database descriptor (same world) lies within threshold_m."""
    hits = 0
    for w in np.unique(q_world):
        dsel, qsel = db_world == w, q_world == w
        d = np.linalg.norm(q_desc[qsel][:, None] - db_desc[dsel][None], axis=-1)
        nn = d.argmin(axis=1)
        hits += int((np.linalg.norm(q_xy[qsel] - db_xy[dsel][nn], axis=1) <= threshold_m).sum())
    return 100.0 * hits / max(1, len(q_world))


def describe(model, images: np.ndarray, batch: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """(embeddings (N, R, S), descriptors (N, D)) of (N, R, S) images, eval mode, no grad."""
    import torch

    model.eval()
    embs, descs = [], []
    with torch.no_grad():
        for i in range(0, len(images), batch):
            e, d = model(torch.from_numpy(np.ascontiguousarray(images[i:i + batch], dtype=np.float32)))
            embs.append(e.numpy())
            descs.append(d.numpy())
    return np.concatenate(embs), np.concatenate(descs)


def validate(model, val: PlaceSamples) -> dict[str, float]:
    """Recall@1 (3 m) on validation places: database = anchors, queries = positives."""
    out = {}
    n = len(val)
    _, ra = describe(model, val.radar[:, 0])
    _, la = describe(model, val.lidar[:, 0])
    _, rp = describe(model, val.radar[:, 1])
    _, lp = describe(model, val.lidar[:, 1])
    a_xy, p_xy = val.poses[:, 0, :2], val.poses[:, 1, :2]
    w = val.world
    out["R2L"] = recall_at_1(la, a_xy, rp, p_xy, w, w)
    out["L2L"] = recall_at_1(la, a_xy, lp, p_xy, w, w)
    out["R2R"] = recall_at_1(ra, a_xy, rp, p_xy, w, w)
    out["n"] = float(n)
    return out


def train(cfg: TrainConfig, train_set: PlaceSamples, val_set: PlaceSamples, progress_factory=None,
          log=print) -> tuple[object, dict]:
    """Train a PlaceRecognitionNet; returns (model, history with per-epoch loss and validation recall)."""
    import torch

    from radar_lidar_loc.nn.place_recognition_net import PlaceRecognitionNet, PlaceRecognitionNetConfig

    sc = cfg.samples
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    net_cfg = PlaceRecognitionNetConfig(rings=sc.rings, sectors=sc.sectors, max_range_m=sc.max_range_m)
    model = PlaceRecognitionNet(net_cfg)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=cfg.lr_decay)
    history: dict = {"step_loss": [], "epoch_loss": [], "val": [], "per_combination": [], "epoch_s": []}
    n = len(train_set)
    steps = n // cfg.batch_places
    for epoch in range(cfg.epochs):
        t0 = time.perf_counter()
        model.train()
        order = rng.permutation(n)
        bar = progress_factory(total=steps, desc=f"epoch {epoch + 1}/{cfg.epochs}") if progress_factory else None
        losses, per_sum = [], np.zeros(len(COMBINATIONS))
        for s in range(steps):
            idx = order[s * cfg.batch_places:(s + 1) * cfg.batch_places]
            b = len(idx)
            # images: (B, 3 poses, 2 modalities, R, S), random circular yaw roll per image as augmentation
            imgs = np.stack([train_set.radar[idx], train_set.lidar[idx]], axis=2)
            shifts = rng.integers(0, sc.sectors, size=imgs.shape[:3])
            for i, j, m in np.ndindex(*imgs.shape[:3]):
                imgs[i, j, m] = np.roll(imgs[i, j, m], shifts[i, j, m], axis=-1)
            x = torch.from_numpy(np.ascontiguousarray(imgs.reshape(-1, sc.rings, sc.sectors), dtype=np.float32))
            _, desc = model(x)
            desc = desc.reshape(b, 3, 2, -1)
            anchor, positive = desc[:, 0], desc[:, 1]
            cands = desc.reshape(b * 3, 2, -1)
            pos_xy = train_set.poses[idx, :, :2].reshape(b * 3, 2)
            worlds = np.repeat(train_set.world[idx], 3)
            # A place's own anchor and positive are never its negatives (within 1.5 m).
            neg_idx = mine_negatives(anchor, cands, train_set.poses[idx, 0, :2], train_set.world[idx], pos_xy, worlds,
                                     sc.negative_min_m)
            loss, per = triplet_loss_all_combinations(anchor, positive, cands[neg_idx], cfg.margin)
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
            per_sum += per.detach().numpy()
            history["step_loss"].append(losses[-1])
            if bar is not None:
                bar.set_postfix(loss=f"{losses[-1]:.3f}")
                bar.update(1)
        if bar is not None:
            bar.close()
        sched.step()
        val = validate(model, val_set)
        history["epoch_loss"].append(float(np.mean(losses)) if losses else float("nan"))
        history["per_combination"].append((per_sum / max(1, steps)).tolist())
        history["val"].append(val)
        history["epoch_s"].append(time.perf_counter() - t0)
        log(f"epoch {epoch + 1}: loss {history['epoch_loss'][-1]:.4f}  val Recall@1 R2L {val['R2L']:.1f}%  "
            f"L2L {val['L2L']:.1f}%  R2R {val['R2R']:.1f}%  ({history['epoch_s'][-1]:.0f} s)")
    return model, history


def plot_history(history: dict, path: Path) -> None:
    """Loss curve (per step and per epoch) and validation Recall@1 per epoch, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    ax1.plot(history["step_loss"], alpha=0.4, label="step")
    steps_per_epoch = max(1, len(history["step_loss"]) // max(1, len(history["epoch_loss"])))
    ax1.plot([(i + 1) * steps_per_epoch for i in range(len(history["epoch_loss"]))], history["epoch_loss"], "o-",
             label="epoch mean")
    ax1.set_xlabel("step")
    ax1.set_ylabel("triplet loss (8 combinations)")
    ax1.legend()
    ax1.grid(alpha=0.3)
    ep = np.arange(1, len(history["val"]) + 1)
    for key in ("R2L", "L2L", "R2R"):
        ax2.plot(ep, [v[key] for v in history["val"]], "o-", label=key)
    ax2.set_xlabel("epoch")
    ax2.set_ylabel("validation Recall@1 at 3 m (%)")
    ax2.set_ylim(0, 100)
    ax2.legend()
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(path)


def config_record(cfg: TrainConfig) -> dict:
    d = asdict(cfg)
    d["presets"] = list(cfg.presets)
    d["train_seeds"] = list(cfg.train_seeds)
    d["samples"]["hard_negative_range_m"] = list(cfg.samples.hard_negative_range_m)
    d["samples"]["height_band_m"] = list(cfg.samples.height_band_m)
    return d
