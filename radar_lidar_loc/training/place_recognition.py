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

Devices, mixed precision, data-parallel ranks and checkpoints: `runtime`. Worlds are rendered in
DataLoader workers (`render_world`); in a data-parallel run training world i is rank i % ranks's
(its own places, its own batches and mining; the global batch is ranks x batch_places), and rank 0
renders the validation worlds, validates and writes.

One module, over 400 lines: samples, loss, batches, validation and the loop of one trainer, used
only together (`rll train place-recognition`).
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

from radar_lidar_loc.atomic_files import atomic_path, save_figure
from radar_lidar_loc.errors import BadInputError

if TYPE_CHECKING:
    from radar_lidar_loc.nn.place_recognition_net import PlaceRecognitionNet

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
                   cand_xy: np.ndarray, cand_world: np.ndarray, negative_min_m: float,
                   hard_fraction: float = 1.0, rng: np.random.Generator | None = None) -> np.ndarray:
    """Index of a valid negative candidate per anchor: the hardest (batch-hard mining) for a
    `hard_fraction` of the anchors, a uniformly random valid one for the others.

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
        pairs = torch.cdist(anchor.reshape(-1, anchor.shape[-1]), candidates.reshape(-1, candidates.shape[-1]))
        d = pairs.reshape(anchor.shape[0], 2, candidates.shape[0], 2).mean(dim=(1, 3)).cpu().numpy()
    sep = np.linalg.norm(anchor_xy[:, None, :] - cand_xy[None, :, :], axis=-1)
    valid = (anchor_world[:, None] != cand_world[None, :]) | (sep >= negative_min_m)
    if not valid.any(axis=1).all():
        raise BadInputError("a batch anchor has no valid negative: use more places per batch")
    d = np.where(valid, d, np.inf)
    out = np.argmin(d, axis=1)
    if hard_fraction < 1.0:
        rng = rng or np.random.default_rng()
        for i in np.nonzero(rng.uniform(size=len(out)) >= hard_fraction)[0]:
            out[i] = rng.choice(np.nonzero(valid[i])[0])
    return out


# ------------------------------------------------------------------------------------------ data


@dataclass
class SampleConfig:
    """How training places are drawn (distances in metres, angles in degrees).

    Places lie along "routes": a stretch of road through a random road pose, followed both ways
    (`SampleGenerator.road_poses_near`). Lidar scans are simulated every `scan_spacing_m` along the
    route twice, on the mapping day (anchors) and on another day (positives: other parked cars,
    other noise), and accumulated into submaps as the map builder does (scans within
    `submap_radius_m` and < 90 deg heading change, height band, 0.5 m voxels, >= 3 points per
    cell, inner rings zeroed). Anchors every `place_spacing_m` on the central part of the route;
    each positive within `positive_radius_m` of its anchor, with a yaw jitter, sometimes driving
    the other way. Places of the same route `negative_min_m` or more apart are hard negatives.
    """

    rings: int = 40
    sectors: int = 120
    max_range_m: float = 80.0
    route_radius_m: float = 155.0
    scan_spacing_m: float = 5.0
    submap_radius_m: float = 80.0
    place_spacing_m: float = 5.0
    places_span_m: float = 75.0          # anchors within this distance of the route's centre (along it)
    positive_radius_m: float = 1.5
    positive_yaw_deg: float = 10.0
    reverse_fraction: float = 0.2        # positives seen driving the other way
    negative_min_m: float = 5.0
    voxel_m: float = 0.5                 # lidar submap voxel before counting points per cell
    height_band_m: tuple[float, float] = (0.3, 3.0)  # above ground; the map builder's band (radar height + -1.0..1.5)
    min_points: int = 3
    inner_rings_zeroed: int = 2
    radar_range_bins: int = 1900         # bins rendered: just over max_range_m (2x faster than 3768)


@dataclass
class PlaceSamples:
    """Places of one or more worlds: 2 poses each (anchor, positive).

    poses (N, 2, 3) map frame (x, y, yaw) of base_link; radar, lidar (N, 2, rings, sectors)
    float32; world (N,) and route (N,) integer ids.
    """

    poses: np.ndarray
    radar: np.ndarray
    lidar: np.ndarray
    world: np.ndarray
    route: np.ndarray

    FIELDS = ("poses", "radar", "lidar", "world", "route")

    def __len__(self) -> int:
        return len(self.poses)

    @staticmethod
    def concat(parts: list[PlaceSamples]) -> PlaceSamples:
        return PlaceSamples(*(np.concatenate([getattr(p, f) for p in parts]) for f in PlaceSamples.FIELDS))

    def save(self, path: Path) -> None:
        with atomic_path(path) as tmp:
            np.savez(tmp, **{f: getattr(self, f) for f in self.FIELDS})

    @staticmethod
    def load(path: Path) -> PlaceSamples:
        with np.load(path, allow_pickle=False) as z:
            return PlaceSamples(*(z[f] for f in PlaceSamples.FIELDS))


def render_world(job: tuple[str, int, int, SampleConfig, str]) -> str:
    """Render one world's places into its cache file unless it is there (`runtime.render_in_workers`
    job: (preset, seed, routes, sample config, path)); returns the path."""
    preset, seed, routes, cfg, path = job
    if not Path(path).is_file():
        generate_places(preset, seed, routes, cfg, 0).save(Path(path))
    return str(path)


def lidar_ring_sector(points: np.ndarray, cfg: SampleConfig) -> np.ndarray:
    """Lidar submap (N, >=3) in base_link, z above ground -> occupancy ring x sector image."""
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


class _RouteScans:
    """Lidar scans along a route on one day: in-band points in the map frame, voxelized per scan."""

    def __init__(self, gen, poses: list, day: int, cfg: SampleConfig, rng: np.random.Generator) -> None:
        from radar_lidar_loc import lidar

        self.poses = np.array([[p.x, p.y, p.yaw] for p in poses])
        self.points = []
        mount = gen.lidar_params.mount_height_m
        boxes = gen.cars(day, t_s=float(rng.uniform(0, 3600)), near=poses[len(poses) // 2])
        for p in poses:
            pts = gen.lidar_scan(p, cars=boxes, rng=rng)
            world = np.empty((len(pts), 3), dtype=np.float32)
            world[:, :2] = (p @ gen.base_to_lidar).transform_points(pts[:, :2])
            world[:, 2] = pts[:, 2] + mount
            world = lidar.height_band(world, cfg.height_band_m[0], cfg.height_band_m[1])
            self.points.append(lidar.voxel_downsample(world, cfg.voxel_m))

    def ring_sector(self, pose: np.ndarray, cfg: SampleConfig) -> np.ndarray:
        from radar_lidar_loc import lidar
        from radar_lidar_loc.geometry import Pose2

        d = np.hypot(self.poses[:, 0] - pose[0], self.poses[:, 1] - pose[1])
        turn = np.abs((self.poses[:, 2] - pose[2] + math.pi) % (2 * math.pi) - math.pi)
        # Heading change is judged along the drive's direction (a reversed positive sees the same drive).
        turn = np.minimum(turn, math.pi - turn)
        sel = np.nonzero((d <= cfg.submap_radius_m) & (turn < math.pi / 2))[0]
        if len(sel) == 0:
            return np.zeros((cfg.rings, cfg.sectors), np.float32)
        pts = lidar.voxel_downsample(np.concatenate([self.points[i] for i in sel]), cfg.voxel_m)
        xy = Pose2.from_array(pose).inverse().transform_points(pts[:, :2])
        return lidar.ring_sector_occupancy(xy, cfg.rings, cfg.sectors, cfg.max_range_m, cfg.min_points,
                                           cfg.inner_rings_zeroed)


def generate_places(preset: str, seed: int, n_routes: int, cfg: SampleConfig, world_id: int,
                    progress=None) -> PlaceSamples:
    """Render places along `n_routes` routes of the world (preset, seed) with the simulator's sample API."""
    from radar_lidar_loc.geometry import Pose2
    from radar_lidar_loc.radar import RadarParams
    from radar_lidar_loc.sim.samples import SampleGenerator

    gen = SampleGenerator(preset, seed, radar_params=RadarParams(range_bins=cfg.radar_range_bins))
    rng = np.random.default_rng([seed, 4242, world_id])
    parts = []
    for r in range(n_routes):
        start = gen.random_road_pose(rng)
        route = gen.road_poses_near(start, cfg.route_radius_m, cfg.scan_spacing_m, math.pi / 2)
        # road_poses_near gives the pose, then one way, then the other: order along the road.
        fwd = [p for p in route[1:] if math.cos(math.atan2(p.y - start.y, p.x - start.x) - start.yaw) >= 0]
        back = [p for p in route[1:] if p not in fwd]
        ordered = back[::-1] + [start] + fwd
        day0 = _RouteScans(gen, ordered, 0, cfg, rng)
        day1 = _RouteScans(gen, ordered, 1 + int(rng.integers(0, 1000)), cfg, rng)
        arc = np.concatenate([[0.0], np.cumsum([a.distance(b) for a, b in zip(ordered[:-1], ordered[1:], strict=True)])])
        centre = arc[len(back)]
        anchors = []
        for s in np.arange(centre - cfg.places_span_m, centre + cfg.places_span_m + 1e-6, cfg.place_spacing_m):
            if s < arc[0] or s > arc[-1]:
                continue
            k = int(np.clip(np.searchsorted(arc, s) - 1, 0, len(ordered) - 2))
            t = (s - arc[k]) / max(arc[k + 1] - arc[k], 1e-9)
            p = ordered[k].interpolate(ordered[k + 1], float(t))
            anchors.append(_offset_pose(p.as_array(), 0.0, rng.normal(0, 0.3), math.radians(rng.normal(0, 2.0))))
        n = len(anchors)
        poses = np.zeros((n, 2, 3))
        radar = np.zeros((n, 2, cfg.rings, cfg.sectors), np.float32)
        lid = np.zeros_like(radar)
        for i, a in enumerate(anchors):
            rad = cfg.positive_radius_m * math.sqrt(rng.uniform())
            th = rng.uniform(0, 2 * math.pi)
            dyaw = math.radians(rng.normal(0.0, cfg.positive_yaw_deg)) + (math.pi if rng.uniform() < cfg.reverse_fraction
                                                                         else 0.0)
            pos = _offset_pose(a, rad * math.cos(th), rad * math.sin(th), dyaw)
            poses[i] = (a, pos)
            for j, (pose, scans, day) in enumerate(((a, day0, 0), (pos, day1, 1))):
                scan = gen.radar_scan(Pose2.from_array(pose), day=day, rng=rng)
                radar[i, j] = scan.to_ring_sector(cfg.rings, cfg.sectors, cfg.max_range_m)
                lid[i, j] = scans.ring_sector(pose, cfg)
            if progress is not None:
                progress.update(1)
        parts.append(PlaceSamples(poses, radar, lid, np.full(n, world_id, np.int64),
                                  np.full(n, world_id * 100 + r, np.int64)))
    return PlaceSamples.concat(parts)


# ------------------------------------------------------------------------------------------ loop


@dataclass
class TrainConfig:
    """Training recipe (written into the weights' meta and the YAML record)."""

    presets: tuple[str, ...] = ("urban", "riverside", "campus")
    train_seeds: tuple[int, ...] = tuple(range(1, 7))       # evaluation uses seeds >= 1000
    val_seed: int = 900
    routes_per_world: int = 2
    val_routes_per_world: int = 1
    epochs: int = 14
    batch_places: int = 16
    routes_per_batch: int = 2
    lr: float = 2e-3
    lr_decay: float = 0.88
    margin: float = 0.5
    hard_negative_fraction: float = 1.0                     # the rest of the negatives: random valid ones
    base_channels: int = 16                                 # U-Net width of a new network (fine-tuning keeps its own)
    seed: int = 0
    workers: int = 2                                        # sample-rendering DataLoader workers per rank (0 = in process)
    samples: SampleConfig = field(default_factory=SampleConfig)

    def __post_init__(self) -> None:
        if any(s >= 1000 for s in self.train_seeds) or self.val_seed >= 1000:
            raise BadInputError("training and validation seeds must be < 1000: seeds >= 1000 are evaluation worlds")
        if self.batch_places < 2:
            raise BadInputError("batch_places must be >= 2 (negatives are mined in the batch)")
        if self.base_channels < 1:
            raise BadInputError("base_channels must be >= 1")


class BatchShape(Protocol):
    """What `make_batches` reads of a training config (`TrainConfig`, the joint head's too)."""

    batch_places: int
    routes_per_batch: int


def make_batches(samples: PlaceSamples, cfg: BatchShape, rng: np.random.Generator) -> list[np.ndarray]:
    """One epoch of batches: each draws its places from `routes_per_batch` routes, so places of the
    same route (5 m and more apart, same kind of street) are there as hard negatives."""
    by_route = {r: rng.permutation(np.nonzero(samples.route == r)[0]).tolist() for r in np.unique(samples.route)}
    per_route = max(1, cfg.batch_places // cfg.routes_per_batch)
    batches = []
    while True:
        live = [r for r, v in by_route.items() if v]
        if len(live) < 1:
            break
        chosen = rng.choice(live, size=min(cfg.routes_per_batch, len(live)), replace=False)
        batch = []
        for r in chosen:
            batch += [by_route[r].pop() for _ in range(min(per_route, len(by_route[r])))]
        if len(batch) >= 2:
            batches.append(np.array(batch))
    return batches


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


def describe(model, images: np.ndarray, batch: int = 64, device="cpu") -> tuple[np.ndarray, np.ndarray]:
    """(embeddings (N, R, S), descriptors (N, D)) of (N, R, S) images, eval mode, no grad, float32."""
    import torch

    model.eval()
    embs, descs = [], []
    with torch.no_grad():
        for i in range(0, len(images), batch):
            e, d = model(torch.from_numpy(np.ascontiguousarray(images[i:i + batch], dtype=np.float32)).to(device))
            embs.append(e.float().cpu().numpy())
            descs.append(d.float().cpu().numpy())
    return np.concatenate(embs), np.concatenate(descs)


def validation_recalls(descriptors_of, val: PlaceSamples) -> dict[str, float]:
    """Recall@1 (3 m) on validation places, database = anchors, queries = positives, of a network
    whose `descriptors_of(images) -> (N, D)` describes (N, ...) images of `val`."""
    ra, la = descriptors_of(val.radar[:, 0]), descriptors_of(val.lidar[:, 0])
    rp, lp = descriptors_of(val.radar[:, 1]), descriptors_of(val.lidar[:, 1])
    a_xy, p_xy = val.poses[:, 0, :2], val.poses[:, 1, :2]
    w = val.world
    return {"R2L": recall_at_1(la, a_xy, rp, p_xy, w, w), "L2L": recall_at_1(la, a_xy, lp, p_xy, w, w),
            "R2R": recall_at_1(ra, a_xy, rp, p_xy, w, w)}


def validate(model, val: PlaceSamples, device="cpu") -> dict[str, float]:
    """Recall@1 (3 m) on validation places (`validation_recalls`) and their number."""
    return {**validation_recalls(lambda images: describe(model, images, device=device)[1], val), "n": float(len(val))}


def random_yaw_rolls(images: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Augmentation: each image of (B, 2 poses, 2 modalities, ..., sectors) shifted circularly along
    its sectors by a random amount (a yaw), in place; returns `images`."""
    shifts = rng.integers(0, images.shape[-1], size=images.shape[:3])
    for i, j, m in np.ndindex(*images.shape[:3]):
        images[i, j, m] = np.roll(images[i, j, m], shifts[i, j, m], axis=-1)
    return images


def batch_triplet_loss(desc, samples: PlaceSamples, idx: np.ndarray, negative_min_m: float, hard_fraction: float,
                       margin: float, rng: np.random.Generator):
    """The batch's loss from its descriptors (B, 2 poses, 2 modalities, D) (torch): negatives mined
    among the batch's images (a place's own anchor and positive never), then the triplet loss over
    the 8 combinations -> (loss, per-combination means)."""
    b = len(idx)
    anchor, positive = desc[:, 0], desc[:, 1]
    cands = desc.reshape(b * 2, 2, -1)
    neg_idx = mine_negatives(anchor, cands, samples.poses[idx, 0, :2], samples.world[idx],
                             samples.poses[idx, :, :2].reshape(b * 2, 2), np.repeat(samples.world[idx], 2),
                             negative_min_m, hard_fraction, rng)
    return triplet_loss_all_combinations(anchor, positive, cands[neg_idx], margin)


def train(cfg: TrainConfig, train_set: PlaceSamples, val_set: PlaceSamples | None, progress_factory=None,
          log=print, model: PlaceRecognitionNet | None = None, runtime=None, checkpoint: Path | None = None,
          resume: dict | None = None, checkpoint_extra: dict | None = None) -> tuple[PlaceRecognitionNet, dict]:
    """Train a PlaceRecognitionNet; returns (model, history with per-step and per-epoch loss, validation
    recall, seconds and samples per second per epoch).

    model: a PlaceRecognitionNet to fine-tune (its rings, sectors and range must be the samples');
    None = a new one with random weights. runtime: the device and ranks (`runtime.Runtime`; None =
    one process on the CPU); train_set: this rank's places; val_set: rank 0's validation places
    (None on the others). checkpoint: written after every epoch (with `checkpoint_extra`); resume: a
    checkpoint (`runtime.read_checkpoint`) to continue from its next epoch (`model` is then the
    network its weights fit).
    """
    import torch

    from radar_lidar_loc.nn.place_recognition_net import PlaceRecognitionNet, PlaceRecognitionNetConfig
    from radar_lidar_loc.training import runtime as rtm

    rt = runtime or rtm.Runtime()
    if rt.is_main and val_set is None:
        raise BadInputError("rank 0 validates: it needs the validation places")
    sc = cfg.samples
    torch.manual_seed(cfg.seed)
    if model is None:
        model = PlaceRecognitionNet(PlaceRecognitionNetConfig(rings=sc.rings, sectors=sc.sectors,
                                                              max_range_m=sc.max_range_m,
                                                              base_channels=cfg.base_channels))
    mc = model.config
    if (mc.rings, mc.sectors, mc.max_range_m) != (sc.rings, sc.sectors, sc.max_range_m):
        raise BadInputError(f"the network to fine-tune takes {mc.rings} x {mc.sectors} images to {mc.max_range_m} m, "
                            f"the samples are {sc.rings} x {sc.sectors} to {sc.max_range_m} m")
    if resume is not None:
        model.load_state_dict(resume["model"])
    net = rt.prepare(model)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=cfg.lr_decay)
    scaler = rt.grad_scaler()
    history: dict = {"step_loss": [], "epoch_loss": [], "val": [], "per_combination": [], "epoch_s": [],
                     "samples_per_s": []}
    first = 0
    if resume is not None:
        rtm.restore(rt, resume, opt, sched, scaler)
        history = resume["history"]
        first = int(resume["epoch"])
        log(f"resumed after epoch {first}")
    for epoch in range(first, cfg.epochs):
        t0 = time.perf_counter()
        model.train()
        # Seeded per (seed, rank, epoch): a resumed run draws the batches an uninterrupted one would.
        rng = np.random.default_rng([cfg.seed, rt.rank, epoch])
        batches = make_batches(train_set, cfg, rng)
        steps = rt.min_int(len(batches))  # every rank takes as many steps (its shard may hold more)
        batches = batches[:steps]
        bar = progress_factory(total=steps, desc=f"epoch {epoch + 1}/{cfg.epochs}") if progress_factory else None
        losses, per_sum, places = [], np.zeros(len(COMBINATIONS)), 0
        for idx in batches:
            b = len(idx)
            places += b
            # images: (B, 2 poses, 2 modalities, R, S)
            imgs = random_yaw_rolls(np.stack([train_set.radar[idx], train_set.lidar[idx]], axis=2), rng)
            x = torch.from_numpy(np.ascontiguousarray(imgs.reshape(-1, sc.rings, sc.sectors), dtype=np.float32))
            opt.zero_grad()
            with rt.autocast():
                _, desc = net(x.to(rt.device))
            loss, per = batch_triplet_loss(desc.float().reshape(b, 2, 2, -1), train_set, idx, sc.negative_min_m,
                                           cfg.hard_negative_fraction, cfg.margin, rng)
            rt.backward_and_step(loss, opt, scaler)
            both = rt.mean(torch.cat([loss.detach()[None], per.detach()])).numpy()  # the global batch's
            losses.append(float(both[0]))
            per_sum += both[1:]
            history["step_loss"].append(losses[-1])
            if bar is not None:
                bar.set_postfix(loss=f"{losses[-1]:.3f}")
                bar.update(1)
        if bar is not None:
            bar.close()
        sched.step()
        train_s = time.perf_counter() - t0
        history["epoch_loss"].append(float(np.mean(losses)) if losses else float("nan"))
        history["per_combination"].append((per_sum / max(1, steps)).tolist())
        all_places = float(rt.mean(torch.tensor([float(places)]))[0]) * rt.world_size
        history["samples_per_s"].append(round(all_places / max(train_s, 1e-9), 3))
        if rt.is_main:
            assert val_set is not None
            val = validate(model, val_set, rt.device)
            history["val"].append(val)
        history["epoch_s"].append(time.perf_counter() - t0)
        if rt.is_main:
            log(f"epoch {epoch + 1}: loss {history['epoch_loss'][-1]:.4f}  val Recall@1 R2L {val['R2L']:.1f}%  "
                f"L2L {val['L2L']:.1f}%  R2R {val['R2R']:.1f}%  ({history['epoch_s'][-1]:.0f} s, "
                f"{history['samples_per_s'][-1]:.1f} places/s)")
        if checkpoint is not None:
            rtm.save_checkpoint(rt, checkpoint, {"trainer": "place-recognition", "epoch": epoch + 1,
                                                 "config": config_record(cfg), "model_meta": model.meta(),
                                                 "history": history, **(checkpoint_extra or {})},
                                net, opt, sched, scaler)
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
    save_figure(fig, path, dpi=100)


def config_record(cfg: TrainConfig) -> dict:
    d = asdict(cfg)
    d["presets"] = list(cfg.presets)
    d["train_seeds"] = list(cfg.train_seeds)
    d["samples"]["height_band_m"] = list(cfg.samples.height_band_m)
    return d
