"""Training of the tracking net on simulated (radar scan, map window) pairs.

A pair: a road pose T from `SampleGenerator.random_road_pose`, the simulated radar scan there
(with a random speed, de-skewed with that velocity as the localizer does), and the map window
around a predicted pose P = T @ delta^-1 with delta drawn uniformly over the candidate range. As
in the online matcher, the window is fetched at an anchor A whose relative pose G = A^-1 P has a
random yaw phi (the localizer reuses one embedded window while the heading changes) and a
sub-pixel shift. Loss (the paper's): L1 = cross entropy of the matcher's per-axis marginals
(rows, columns, rotations) against the true offset's classes (two-hot between the neighbouring
classes, so sub-pixel offsets are learned), plus alpha * L2, the squared error of the expected
offset (metres and degrees).

Seeds: training worlds use `train_seeds` (default 1..12 per preset); evaluation uses seeds
>= 1000 (docs/tracking.md), which training refuses.

Pairs are rendered up front, one chunk per (rank, world): a cluster of places seeded by
(sample_seed, split, rank, world), in DataLoader workers (`runtime.render_in_workers`). Each rank of
a data-parallel run renders its own `train_pairs / ranks` and trains on them with batches of
`batch` (the global batch is ranks x batch); rank 0 renders the validation pairs, validates and
writes (`runtime`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.nn.tracking_net import TrackingNet, TrackingNetSpec
from radar_lidar_loc.tracking.bev import radar_bev
from radar_lidar_loc.tracking.map_window import MapWindowConfig, binary_window
from radar_lidar_loc.tracking.matcher import MatcherConfig
from radar_lidar_loc.training import runtime as rtm
from radar_lidar_loc.training.candidate_scoring import candidate_distances, posterior

EVAL_SEED_MIN = 1000


@dataclass
class TrackingTrainConfig:
    """Hyper-parameters of `rll train tracking`.

    The defaults are the first of the two stages that made the shipped weights (from scratch, on the
    simulator's map windows); the second fine-tuned that net on built map stores with the Doppler
    shift undone (`--init`, `doppler_beta_s: 0.049`, `--map-store`; the command is in the weights'
    record, docs/tracking.md).
    """

    presets: list[str] = field(default_factory=lambda: ["urban", "riverside", "campus"])
    train_seeds: list[int] = field(default_factory=lambda: [1, 2])
    val_seeds: list[int] = field(default_factory=lambda: [900])
    train_pairs: int = 320
    val_pairs: int = 30
    epochs: int = 4
    cluster_radius_m: float = 25.0
    batch: int = 4
    lr: float = 2e-3
    lr_decay: float = 0.8
    alpha: float = 0.5
    max_speed_mps: float = 12.0
    # Doppler range shift to undo in the training BEVs (s; the simulated radar's is 0.049). 0 (the
    # first stage of the shipped weights) leaves the shift in and the net learns its training
    # speeds' average; the localizer then feeds it uncorrected scans (the weights' record says
    # which). The shipped weights' second stage used 0.049 (docs/tracking.md).
    doppler_beta_s: float = 0.0
    max_anchor_yaw_deg: float = 20.0
    offset_fraction: float = 0.92
    sample_seed: int = 0
    # "PRESET:SEED=DIR": training pairs of that world take their map windows from the map store
    # DIR (built by `rll build-map` from a drive of that world) instead of the simulator's raster.
    map_stores: list[str] = field(default_factory=list)
    workers: int = 2                    # pair-rendering DataLoader worker processes per rank (niced; 0 = in process)
    spec: TrackingNetSpec = field(default_factory=TrackingNetSpec)
    matcher: MatcherConfig = field(default_factory=MatcherConfig)

    def __post_init__(self) -> None:
        bad = [s for s in list(self.train_seeds) + list(self.val_seeds) if s >= EVAL_SEED_MIN]
        if bad:
            raise BadInputError(f"seeds {bad} are evaluation seeds (>= {EVAL_SEED_MIN}): never train on them")
        if set(self.train_seeds) & set(self.val_seeds):
            raise BadInputError("train_seeds and val_seeds overlap")
        if self.train_pairs < self.batch or self.val_pairs < 1 or self.epochs < 1 or self.batch < 1:
            raise BadInputError("train_pairs >= batch >= 1, val_pairs >= 1 and epochs >= 1 are needed")
        if self.workers < 0:
            raise BadInputError("workers must be >= 0 (0 renders the pairs in the training process)")


class BuiltMapSampler:
    """A `SampleGenerator` whose map windows come from a map store built from one of its drives.

    The simulator's own windows are idealised (every cell of the height band next to a street);
    a store made by `rll build-map` holds what the mapping drive's lidar saw, which is what the
    localizer matches against. Places are drawn along that drive (its keyframes, both headings);
    radar is simulated by the generator as usual. `store` is a `MapStore` of the same world.
    Windows are binarised with the localizer's defaults (`MapWindowConfig`: `localizer.map_window.*`),
    so training sees what tracking will.
    """

    def __init__(self, gen, store) -> None:
        self.gen, self.store = gen, store
        self.base_to_radar = getattr(gen, "base_to_radar", Pose2())
        self._poses = store.keyframe_data().poses  # (K, 3) base_link in map
        wc = MapWindowConfig()
        self._supersample, self._threshold = wc.supersample, wc.threshold

    def _pose(self, k: int, flip: bool) -> Pose2:
        x, y, yaw = (float(v) for v in self._poses[k])
        return Pose2(x, y, yaw + (math.pi if flip else 0.0))

    def random_road_pose(self, rng: np.random.Generator) -> Pose2:
        return self._pose(int(rng.integers(len(self._poses))), bool(rng.random() < 0.5))

    def road_poses_near(self, pose: Pose2, radius_m: float, spacing_m: float, max_heading_change_rad: float) -> list[Pose2]:
        """Keyframe poses of the mapping drive within `radius_m` of `pose`, turned to head as `pose`
        does. The keyframes' own spacing (2 m) and the drive's turns stand in for `spacing_m` and
        `max_heading_change_rad` (kept for the `SampleGenerator` signature)."""
        d = np.hypot(self._poses[:, 0] - pose.x, self._poses[:, 1] - pose.y)
        out = []
        for k in np.flatnonzero(d <= radius_m):
            p = self._pose(int(k), False)
            flip = abs(math.remainder(p.yaw - pose.yaw, 2 * math.pi)) > math.pi / 2
            out.append(self._pose(int(k), flip))
        return out or [pose]

    def radar_scan(self, pose: Pose2, velocity: tuple[float, float, float]):
        return self.gen.radar_scan(pose, velocity)

    def map_window(self, pose: Pose2, size_px: int, resolution_m: float) -> np.ndarray:
        # `pose` is the window's anchor, a radar pose (as make_pairs passes it).
        return binary_window(self.store, pose, size_px, resolution_m, self._supersample, self._threshold)


@dataclass
class PairSet:
    """Pairs in memory: radar (N, W, W) and map (N, N, N) float16 images, phi (N,), g_frac (N, 2), delta (N, 3)."""

    radar: np.ndarray
    maps: np.ndarray
    phi: np.ndarray
    g_frac: np.ndarray
    delta: np.ndarray

    def __len__(self) -> int:
        return len(self.phi)

    def batch(self, idx: np.ndarray, device: torch.device | str = "cpu"
              ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(radar, maps, phi, g_frac, delta) of the samples `idx` on `device`: `batch_loss`'s arguments."""
        arrays = (self.radar[idx][:, None], self.maps[idx][:, None], self.phi[idx], self.g_frac[idx], self.delta[idx])
        return tuple(torch.from_numpy(a.astype(np.float32)).to(device) for a in arrays)  # type: ignore[return-value]

    @staticmethod
    def concat(parts: list[PairSet]) -> PairSet:
        return PairSet(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("radar", "maps", "phi", "g_frac",
                                                                                   "delta")))


def parse_map_stores(entries: list[str]) -> dict[tuple[str, int], str]:
    """{(preset, seed): store dir} from "PRESET:SEED=DIR" entries (`TrackingTrainConfig.map_stores`)."""
    out = {}
    for e in entries:
        try:
            key, path = e.split("=", 1)
            preset, seed = key.split(":")
            out[(preset, int(seed))] = path
        except ValueError as exc:
            raise BadInputError(f"map store entry '{e}' must be PRESET:SEED=DIR") from exc
    return out


def make_pairs(generators: list, n: int, cfg: TrackingTrainConfig, rng: np.random.Generator, progress=None) -> PairSet:
    """Sample n pairs round-robin over `generators` (objects with the SampleGenerator API).

    `radar_scan(pose, velocity)` is given the radar pose in the map frame and its velocity
    (vx, vy m/s, wz rad/s, radar frame); `map_window(pose, size_px, resolution_m)` the anchor pose.
    """
    m = cfg.matcher
    w, nn_ = m.radar_px, m.fft_px
    radar = np.zeros((n, w, w), np.float16)
    maps = np.zeros((n, nn_, nn_), np.float16)
    phi = np.zeros(n)
    g_frac = np.zeros((n, 2))
    delta = np.zeros((n, 3))
    lim_t = cfg.offset_fraction * m.search_m
    lim_r = cfg.offset_fraction * math.radians(m.search_deg)
    # Poses cluster along the streets around one random place per world: the simulator's map
    # tiles are costly to make (ray casting), and a cluster reuses them.
    routes = {}
    for i in range(n):
        k = i % len(generators)
        gen = generators[k]
        if k not in routes:
            routes[k] = gen.road_poses_near(gen.random_road_pose(rng), cfg.cluster_radius_m, 1.0, math.pi / 2)
        base = routes[k][int(rng.integers(len(routes[k])))]
        truth_base = base @ Pose2(rng.uniform(-1.0, 1.0), rng.normal(0.0, 0.5), rng.normal(0.0, math.radians(2.0)))
        speed = rng.uniform(0.0, cfg.max_speed_mps)
        velocity = (speed, 0.0, rng.normal(0.0, 0.1) * min(1.0, speed / 3.0))
        scan = gen.radar_scan(truth_base, velocity)
        truth = truth_base @ getattr(gen, "base_to_radar", Pose2())  # the radar pose: what is matched
        # De-skew with a slightly wrong velocity, as the localizer's estimate is.
        est = (velocity[0] + rng.normal(0, 0.3), rng.normal(0, 0.1), velocity[2] + rng.normal(0, 0.01))
        radar[i] = radar_bev(scan, m.resolution_m, w, est, cfg.doppler_beta_s)
        d = Pose2(rng.uniform(-lim_t, lim_t), rng.uniform(-lim_t, lim_t), rng.uniform(-lim_r, lim_r))
        predicted = truth @ d.inverse()
        yaw = math.radians(rng.uniform(-cfg.max_anchor_yaw_deg, cfg.max_anchor_yaw_deg)) if rng.random() < 0.6 else 0.0
        g = Pose2(rng.uniform(-0.5, 0.5) * m.resolution_m, rng.uniform(-0.5, 0.5) * m.resolution_m, yaw)
        anchor = predicted @ g.inverse()
        maps[i] = gen.map_window(anchor, nn_, m.resolution_m)
        phi[i], g_frac[i] = g.yaw, (g.x, g.y)
        delta[i] = d.as_array()
        if progress is not None:
            progress.update(1)
    return PairSet(radar, maps, phi, g_frac, delta)


@dataclass(frozen=True)
class PairChunk:
    """One rendering job: `count` pairs of the world (preset, seed), map windows from the map store
    `store` (None = the simulator's raster), drawn around one random place with the RNG seeded by
    `seed_key`."""

    preset: str
    seed: int
    store: str | None
    count: int
    seed_key: tuple[int, ...]


def pair_chunks(cfg: TrackingTrainConfig, split: str, rank: int = 0, world_size: int = 1) -> list[PairChunk]:
    """This rank's rendering jobs. split "train": its `train_pairs / world_size` pairs (the first
    `train_pairs % world_size` ranks one more) over the training worlds; "val": all `val_pairs` over
    the validation worlds (rank 0's job). Pairs go round-robin over the worlds (seeds outer,
    presets inner), one chunk (one cluster of places) per world."""
    stores = parse_map_stores(cfg.map_stores)
    if split == "train":
        worlds = [(p, s, stores.get((p, s))) for s in cfg.train_seeds for p in cfg.presets]
        n = cfg.train_pairs // world_size + (1 if rank < cfg.train_pairs % world_size else 0)
        key = 0
    elif split == "val":
        worlds = [(p, s, None) for s in cfg.val_seeds for p in cfg.presets]
        n, rank, key = cfg.val_pairs, 0, 1
    else:
        raise ValueError(split)
    counts = [len(range(k, n, len(worlds))) for k in range(len(worlds))]
    return [PairChunk(p, s, store, c, (cfg.sample_seed, key, rank, k))
            for k, ((p, s, store), c) in enumerate(zip(worlds, counts, strict=True)) if c > 0]


def render_chunk(job: tuple[PairChunk, TrackingTrainConfig]) -> PairSet:
    """A chunk's pairs (`runtime.render_in_workers` job): a fresh generator of its world, its own RNG."""
    from radar_lidar_loc.sim.samples import SampleGenerator

    chunk, cfg = job
    gen = SampleGenerator(chunk.preset, chunk.seed)
    sampler: SampleGenerator | BuiltMapSampler = gen
    if chunk.store is not None:
        from radar_lidar_loc.mapping.store import MapStore

        sampler = BuiltMapSampler(gen, MapStore(chunk.store))
    return make_pairs([sampler], chunk.count, cfg, np.random.default_rng(list(chunk.seed_key)))


def render_pairs(cfg: TrackingTrainConfig, rank: int = 0, world_size: int = 1, validation: bool = True,
                 progress=None) -> tuple[PairSet, PairSet | None]:
    """(this rank's training pairs, the validation pairs or None), rendered together by `cfg.workers`
    DataLoader workers (`progress` advances per chunk)."""
    train_chunks = pair_chunks(cfg, "train", rank, world_size)
    val_chunks = pair_chunks(cfg, "val") if validation else []
    sets = rtm.render_in_workers([(c, cfg) for c in train_chunks + val_chunks], render_chunk, cfg.workers, progress)
    val = PairSet.concat(sets[len(train_chunks):]) if validation else None
    return PairSet.concat(sets[:len(train_chunks)]), val


def _two_hot(value: torch.Tensor, n: int) -> torch.Tensor:
    """(B,) continuous class positions -> (B, n) targets split between the two nearest classes."""
    v = value.clamp(0.0, n - 1.0)
    lo = v.floor().long().clamp(max=n - 2) if n > 1 else v.floor().long()
    frac = v - lo.float()
    out = torch.zeros(value.shape[0], n, device=value.device)
    out.scatter_(1, lo[:, None], (1.0 - frac)[:, None])
    if n > 1:
        out.scatter_add_(1, (lo + 1)[:, None], frac[:, None])
    return out


def batch_loss(net: torch.nn.Module, radar, maps, phi, g_frac, delta, cfg: TrackingTrainConfig,
               autocast: Callable[[], AbstractContextManager] | None = None):
    """(loss, L1, L2, expected offsets (B, 3)) for one batch; differentiable in the net.

    net: a TrackingNet, or the DistributedDataParallel wrapper of one; autocast: the context of the
    network's forward (`Runtime.autocast`: mixed precision on CUDA); the matcher and the loss run
    in float32 outside it.
    """
    m = cfg.matcher
    with autocast() if autocast is not None else nullcontext():
        emb = net(torch.cat([radar, maps], dim=0))
    emb = emb.float()
    e_r, e_m = emb[: len(radar)], emb[len(radar):]
    d = candidate_distances(e_r, e_m, phi, g_frac, m)
    tracking_net = rtm.unwrap(net)
    assert isinstance(tracking_net, TrackingNet)
    post = posterior(d, tracking_net.temperature, phi, m)
    # Classes: s = R(phi) t (anchor-frame shift); row index i = -s_x/res + K, column k = -s_y/res + K.
    c, s = torch.cos(phi), torch.sin(phi)
    sx = c * delta[:, 0] - s * delta[:, 1]
    sy = s * delta[:, 0] + c * delta[:, 1]
    k = m.search_px
    n_s = 2 * k + 1
    t_row = _two_hot(-sx / m.resolution_m + k, n_s)
    t_col = _two_hot(-sy / m.resolution_m + k, n_s)
    t_th = _two_hot(delta[:, 2] / math.radians(m.rotation_step_deg) + m.rotation_steps, 2 * m.rotation_steps + 1)
    eps = 1e-9
    l1 = -((t_row * (post.marg_row + eps).log()).sum(1) + (t_col * (post.marg_col + eps).log()).sum(1)
           + (t_th * (post.marg_theta + eps).log()).sum(1)).mean()
    err = post.mean - delta
    l2 = (err[:, 0] ** 2 + err[:, 1] ** 2 + torch.rad2deg(err[:, 2]) ** 2).mean()
    return l1 + cfg.alpha * l2, l1, l2, post.mean


def evaluate(net: TrackingNet, pairs: PairSet, cfg: TrackingTrainConfig, device: torch.device | str = "cpu") -> dict:
    """Validation RMSE of the expected offset: translation (m) and rotation (deg); float32, no autocast."""
    net.eval()
    errs = []
    with torch.no_grad():
        for start in range(0, len(pairs), cfg.batch):
            idx = np.arange(start, min(start + cfg.batch, len(pairs)))
            radar, maps, phi, g, delta = pairs.batch(idx, device)
            _, _, _, mean = batch_loss(net, radar, maps, phi, g, delta, cfg)
            errs.append((mean - delta).cpu().numpy())
    net.train()
    e = np.concatenate(errs)
    return {"rmse_translation_m": float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2))),
            "rmse_rotation_deg": float(np.degrees(np.sqrt(np.mean(e[:, 2] ** 2))))}


def train_step(model: torch.nn.Module, optimizer: torch.optim.Optimizer, scaler: torch.amp.GradScaler, batch,
               cfg: TrackingTrainConfig, rt: rtm.Runtime) -> tuple[float, float, float]:
    """One optimizer step on this rank's `batch` (`PairSet.batch`); DDP averages the gradients over
    the ranks (gradient norm clipped at 5). Returns (loss, L1, L2) of the global batch."""
    optimizer.zero_grad()
    radar, maps, phi, g_frac, delta = batch
    loss, l1, l2, _ = batch_loss(model, radar, maps, phi, g_frac, delta, cfg, rt.autocast)
    rt.backward_and_step(loss, optimizer, scaler, list(model.parameters()), 5.0)
    total, a, b = rt.mean(torch.stack([loss.detach(), l1.detach(), l2.detach()])).tolist()
    return total, a, b


def steps_per_epoch(cfg: TrackingTrainConfig, world_size: int = 1) -> int:
    """Steps of an epoch: every rank's shard holds at least train_pairs // world_size pairs."""
    return (cfg.train_pairs // world_size) // cfg.batch


def train(net: TrackingNet, train_set: PairSet, val_set: PairSet | None, cfg: TrackingTrainConfig,
          progress_factory=None, log=print, runtime: rtm.Runtime | None = None, checkpoint: Path | None = None,
          resume: dict | None = None, checkpoint_extra: dict | None = None) -> dict:
    """Adam over `epochs`; returns the history (per-step losses, per-epoch validation RMSE, seconds
    and samples per second).

    runtime: the device and ranks (None = one process on the CPU); val_set: rank 0's validation
    pairs (None on the other ranks). checkpoint: written after every epoch (weights, optimizer,
    scheduler, RNG states, history, `cfg`, and `checkpoint_extra`). resume: a checkpoint
    (`runtime.read_checkpoint`) to continue from: its weights, states and history, from its next epoch.
    """
    rt = runtime or rtm.Runtime()
    if rt.is_main and val_set is None:
        raise BadInputError("rank 0 validates: it needs the validation pairs")
    if resume is not None:
        net.load_state_dict(resume["model"])
    model = rt.prepare(net)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=cfg.lr_decay)
    scaler = rt.grad_scaler()
    steps = steps_per_epoch(cfg, rt.world_size)
    if len(train_set) < steps * cfg.batch:
        raise BadInputError(f"this rank holds {len(train_set)} training pairs, an epoch takes {steps * cfg.batch}")
    if resume is not None:
        rtm.restore(rt, resume, opt, sched, scaler)
        history = resume["history"]
        first = int(resume["epoch"]) + 1
        log(f"resumed after epoch {first - 1}")
    else:
        history = {"step_loss": [], "step_l1": [], "step_l2": [], "val": [], "epoch_s": [], "samples_per_s": []}
        if rt.is_main:
            assert val_set is not None
            history["val"].append(evaluate(net, val_set, cfg, rt.device))
            log(f"epoch 0: validation {history['val'][0]}")
        first = 1
    net.train()
    for epoch in range(first, cfg.epochs + 1):
        t0 = time.perf_counter()
        # The data order is seeded per (seed, rank, epoch): a resumed run draws what an uninterrupted one would.
        order = np.random.default_rng([cfg.sample_seed, 2, rt.rank, epoch]).permutation(len(train_set))
        bar = progress_factory(steps, f"epoch {epoch}/{cfg.epochs}") if progress_factory else None
        for b in range(steps):
            batch = train_set.batch(order[b * cfg.batch:(b + 1) * cfg.batch], rt.device)
            loss, l1, l2 = train_step(model, opt, scaler, batch, cfg, rt)
            history["step_loss"].append(loss)
            history["step_l1"].append(l1)
            history["step_l2"].append(l2)
            if bar is not None:
                bar.set_postfix(loss=f"{loss:.3f}")
                bar.update(1)
        if bar is not None:
            bar.close()
        sched.step()
        train_s = time.perf_counter() - t0
        history["epoch_s"].append(round(train_s, 3))
        history["samples_per_s"].append(round(steps * cfg.batch * rt.world_size / max(train_s, 1e-9), 3))
        if rt.is_main:
            assert val_set is not None
            val = evaluate(net, val_set, cfg, rt.device)
            history["val"].append(val)
            log(f"epoch {epoch}: validation {val}, {train_s:.0f} s ({history['samples_per_s'][-1]:.2f} samples/s)")
        if checkpoint is not None:
            from radar_lidar_loc.config import config_to_dict

            rtm.save_checkpoint(rt, checkpoint, {"trainer": "tracking", "epoch": epoch, "config": config_to_dict(cfg),
                                                 "history": history, **(checkpoint_extra or {})},
                                model, opt, sched, scaler)
    return history
