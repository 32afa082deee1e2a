"""Global localization without a prior: a radar scan -> a pose on the lidar map, with confidence.

Pipeline (docs/place_recognition.md): radar scan -> ring x sector image (radar frame) -> shared
U-Net embedding -> |FFT2| descriptor -> top-k among the map's keyframe descriptors (lidar
submaps, cached in the map store keyed by the weights' hash; exact search, or FAISS with exact
re-ranking on large maps: `index.open_index`) -> yaw of each candidate from the
circular correlation of the embeddings -> a confidence test (distance and distinctiveness of the
best match against the best candidate elsewhere on the map) -> pose and covariance.

With a `verifier` (`tracking.verification.HypothesisVerifier`, which matches the scan against the
map window at each of the top candidates with the tracking matcher), the verified place replaces the
descriptor's answer and its confidence test: the answer is confident only when one place is
verified, and its pose and covariance are those of the match.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from radar_lidar_loc.errors import BadInputError, BadMapError
from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.nn import weights as weight_io
from radar_lidar_loc.nn.fft_descriptor import fft_descriptor
from radar_lidar_loc.place_recognition import index as pr_index
from radar_lidar_loc.place_recognition.approximate import MIN_KEYFRAMES
from radar_lidar_loc.place_recognition.descriptors import estimate_yaw
from radar_lidar_loc.radar import PolarScan

SHIPPED_WEIGHTS = weight_io.WEIGHTS_DIR / "place_recognition.pt"


@dataclass
class GlobalLocalizerConfig:
    """Search and confidence parameters (see config/global_localizer.yaml).

    top_k: candidates kept from the descriptor search.
    max_descriptor_distance: a best match farther than this (unit-norm descriptors, in [0, 2]) is
        not confident.
    max_ratio: best distance / best distance of a candidate at least `separation_m` away must be
        below this for a confident answer (a distinctive place).
    sigma_xy_m, sigma_yaw_deg: standard deviations of a confident answer (keyframe spacing and
        positive radius set the first, the sector width the second); spread among the likely
        candidates is added on top.
    softmax_temperature: turns descriptor distances into candidate weights for that spread.
    unconfident_sigma_xy_m, unconfident_sigma_yaw_deg: what an unconfident answer reports.
    search: the keyframe descriptor search: auto (exact below approximate_min_keyframes, the
        approximate FAISS index from there on when FAISS is installed), exact, or approximate.
    approximate_min_keyframes: map size (keyframes) from which auto takes the approximate search.
    approximate_rerank: candidates of the approximate index re-ranked by their exact distance (at
        least top_k).
    """

    # 40: the verifier's 15 distinct places (2 m apart) come from it (docs/place_recognition.md).
    top_k: int = 40
    max_descriptor_distance: float = 0.6
    max_ratio: float = 0.95
    separation_m: float = 10.0
    sigma_xy_m: float = 1.5
    sigma_yaw_deg: float = 3.0
    softmax_temperature: float = 0.02
    unconfident_sigma_xy_m: float = 100.0
    unconfident_sigma_yaw_deg: float = 180.0
    search: str = "auto"
    approximate_min_keyframes: int = pr_index.DEFAULT_MIN_KEYFRAMES
    approximate_rerank: int = pr_index.DEFAULT_RERANK

    def __post_init__(self) -> None:
        if self.top_k < 1:
            raise BadInputError(f"parameter 'top_k' must be >= 1, got {self.top_k}")
        if self.search not in pr_index.SEARCH_MODES:
            raise BadInputError(f"parameter 'search' must be one of {', '.join(pr_index.SEARCH_MODES)}, "
                                f"got {self.search!r}")
        if self.approximate_min_keyframes < MIN_KEYFRAMES:
            raise BadInputError(f"parameter 'approximate_min_keyframes' must be >= {MIN_KEYFRAMES}, got "
                                f"{self.approximate_min_keyframes}")
        if self.approximate_rerank < 1:
            raise BadInputError(f"parameter 'approximate_rerank' must be >= 1, got {self.approximate_rerank}")
        for name in ("max_descriptor_distance", "max_ratio", "separation_m", "sigma_xy_m", "sigma_yaw_deg",
                     "softmax_temperature", "unconfident_sigma_xy_m", "unconfident_sigma_yaw_deg"):
            if not getattr(self, name) > 0:
                raise BadInputError(f"parameter '{name}' must be > 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class GlobalPose:
    """Result of one global localization.

    pose: base_link in the map frame (m, rad); covariance: (3, 3) over (x, y, yaw) in m^2, rad^2;
    score: descriptor distance of the best match (lower is better); confident: whether the match
    passed the confidence test; reason: a plain-language account of the decision.
    """

    pose: Pose2
    covariance: np.ndarray
    score: float
    confident: bool
    reason: str
    candidates: tuple = ()  # (keyframe id, descriptor distance, Pose2) of the top-k, best first
    query_ms: float = 0.0


def confidence_test(dist: np.ndarray, xy: np.ndarray, cfg: GlobalLocalizerConfig, max_ratio: float,
                    label: str = "descriptor distance") -> tuple[bool, np.ndarray, str]:
    """The confidence test and covariance of candidates ranked best first.

    Args:
        dist: (k,) distances (unit-norm descriptor units), ascending; xy: (k, 2) their keyframe
            positions (m, map frame); cfg: thresholds and sigmas; max_ratio: bound on the best
            distance / the best distance of a candidate >= `cfg.separation_m` away; label: what
            the distances are, for the account.
    Returns:
        (confident, (3, 3) covariance over x, y, yaw in m^2 / rad^2, account): a confident answer
        gets the sigma floor plus the spread of the candidates that score nearly as well; an
        unconfident one the `unconfident_*` sigmas and the reasons.
    """
    d1 = float(dist[0])
    far = np.linalg.norm(xy - xy[0], axis=1) >= cfg.separation_m
    # Without a far candidate in the top-k, the k-th distance bounds the best one elsewhere.
    d_alt = float(dist[far][0]) if far.any() else float(dist[-1]) if len(dist) > 1 else 2.0
    ratio = d1 / max(d_alt, 1e-9)
    if d1 <= cfg.max_descriptor_distance and ratio <= max_ratio:
        w = np.exp(-(dist - d1) / cfg.softmax_temperature)
        w /= w.sum()
        dxy = xy - xy[0]
        cov = np.zeros((3, 3))
        cov[:2, :2] = (w[:, None, None] * np.einsum("ki,kj->kij", dxy, dxy)).sum(axis=0) + np.eye(2) * cfg.sigma_xy_m**2
        cov[2, 2] = math.radians(cfg.sigma_yaw_deg) ** 2
        return True, cov, f"{label} {d1:.3f}, ratio {ratio:.2f} to the best candidate >= {cfg.separation_m:.0f} m away"
    cov = np.diag([cfg.unconfident_sigma_xy_m**2] * 2 + [math.radians(cfg.unconfident_sigma_yaw_deg) ** 2])
    why = []
    if d1 > cfg.max_descriptor_distance:
        why.append(f"best {label} {d1:.3f} > {cfg.max_descriptor_distance}")
    if ratio > max_ratio:
        why.append(f"not distinctive: ratio {ratio:.2f} > {max_ratio} to a candidate >= {cfg.separation_m:.0f} m away")
    return False, cov, "; ".join(why)


class EmbeddingModel:
    """Loaded place-recognition network: ring x sector images -> embeddings and descriptors.

    The network runs as its ONNX twin (`nn.onnx_net`); `hash` is the `.pt` weights' content hash,
    which keys the descriptor caches in map stores (the twin records it and is checked against it).
    """

    def __init__(self, weights: str | Path | None = None) -> None:
        from radar_lidar_loc.nn.onnx_net import OnnxNet
        from radar_lidar_loc.nn.specs import place_recognition_config

        weight_io.set_threads()
        self.path = Path(weights) if weights is not None else SHIPPED_WEIGHTS
        self.net = OnnxNet(self.path, "place_recognition")
        self.meta = self.net.meta
        self.config = place_recognition_config(self.meta)
        self.hash = self.net.source_hash

    @staticmethod
    def standardize(images: np.ndarray) -> np.ndarray:
        """Each image to zero mean and unit (sample) standard deviation, as the network was trained
        (`PlaceRecognitionNet.standardize`): (N, rings, sectors) -> (N, 1, rings, sectors)."""
        x = images.astype(np.float64)
        mean = x.mean(axis=(-2, -1), keepdims=True)
        std = x.std(axis=(-2, -1), ddof=1, keepdims=True)
        return ((x - mean) / (std + 1e-6)).astype(np.float32)[:, None]

    def describe(self, images: np.ndarray, batch: int = 8) -> tuple[np.ndarray, np.ndarray]:
        """(N, rings, sectors) -> (embeddings (N, rings, sectors) float32, descriptors (N, D) float32).

        `batch` images per network pass: OpenCV keeps a pass's activations with the network, so
        the batch sets the process's resident memory (+82 MB at 8, +247 MB at 64, 3.5 and 4.5 ms
        per image on one thread: docs/performance.md)."""
        images = np.asarray(images, dtype=np.float32)
        if images.ndim == 2:
            images = images[None]
        cfg = self.config
        if images.shape[1:] != (cfg.rings, cfg.sectors):
            raise BadInputError(f"ring x sector images are {images.shape[1:]}, the network expects "
                                f"{(cfg.rings, cfg.sectors)}")
        embs = [self.net.run(self.standardize(images[i:i + batch]))[:, 0] for i in range(0, len(images), batch)]
        emb = np.concatenate(embs) if embs else np.zeros((0, cfg.rings, cfg.sectors), np.float32)
        return emb, fft_descriptor(emb, cfg.descriptor_size).astype(np.float32)

    def radar_image(self, scan: PolarScan) -> np.ndarray:
        cfg = self.config
        return scan.to_ring_sector(cfg.rings, cfg.sectors, cfg.max_range_m)


def _map_dir(map_store) -> Path | None:
    for attr in ("path", "root", "map_dir", "directory"):
        p = getattr(map_store, attr, None)
        if p is not None:
            return Path(p)
    return None


class GlobalLocalizer:
    """Radar place recognition on a map store's keyframes (docs/internal-api.md).

    Args:
        map_store: a `radar_lidar_loc.mapping.MapStore` (its `.keyframes()` gives ids, map-frame
            poses and lidar ring x sector images).
        weights: a place-recognition weights file; None = the shipped one.
        config: `GlobalLocalizerConfig`.
        verifier: None, or a `tracking.verification.HypothesisVerifier` on the same map (anything
            with `verify(scan, GlobalPose, velocity) -> Verdict` and `base_to_radar`; build it with
            `tracking.localizer.make_verifier` from the tracker's configuration): `localize` then
            answers with the verified place only.
    """

    def __init__(self, map_store, weights: str | Path | None = None,
                 config: GlobalLocalizerConfig | None = None, verifier=None) -> None:
        self.config = config or GlobalLocalizerConfig()
        self.verifier = verifier
        self.model = EmbeddingModel(weights)
        ids, poses, images = map_store.keyframes()
        ids = np.asarray(ids, dtype=np.int64)
        poses = np.asarray(poses, dtype=np.float64)
        images = np.asarray(images, dtype=np.float32)
        if len(ids) == 0:
            raise BadMapError("the map store has no place-recognition keyframes: rebuild it with `rll build-map`")
        if poses.shape != (len(ids), 3) or images.shape[0] != len(ids):
            raise BadMapError(f"map keyframes are inconsistent: {len(ids)} ids, poses {poses.shape}, "
                              f"images {images.shape}")
        self.ids, self.poses = ids, poses
        src = pr_index.images_sha(images)
        mdir = _map_dir(map_store)
        kdir = mdir / "keyframes" if mdir is not None and (mdir / "keyframes").is_dir() else None
        self.embeddings, descriptors, self.cache_file = self._database(kdir, ids, images, src)
        cfg = self.config
        opened = pr_index.open_index(descriptors, cfg.search, cfg.approximate_min_keyframes,
                                     cfg.approximate_rerank, kdir, self.model.hash, src)
        self.index = opened.index
        # The approximate index's file in the map store (None: exact search, or in memory only) and
        # a line saying which search this is and why (the node logs it).
        self.index_file, self.search_note = opened.file, opened.note

    def _database(self, kdir: Path | None, ids, images, src: str) -> tuple[np.ndarray, np.ndarray, Path | None]:
        """Keyframe embeddings and descriptors: from the map's cache, or computed and cached."""
        if kdir is not None:
            cache = pr_index.load_cache(kdir, self.model.hash, src)
            if cache is not None and np.array_equal(cache.ids, ids):
                path = pr_index.cache_path(kdir, self.model.hash)
                return cache.embeddings.astype(np.float32), cache.descriptors, path
        emb, desc = self.model.describe(images)
        written = None
        if kdir is not None:
            written = pr_index.save_cache(kdir, self.model.hash, pr_index.DescriptorCache(ids, desc, emb, src))
        return emb, desc, written

    def __len__(self) -> int:
        return len(self.ids)

    def localize(self, scan: PolarScan, base_to_radar: Pose2 = Pose2()) -> GlobalPose:
        """Pose of base_link in the map frame from one radar scan (radar frame), with confidence."""
        t0 = time.perf_counter()
        image = self.model.radar_image(scan)
        return self.verify(scan, self.localize_image(image, base_to_radar, t0), base_to_radar, t0)

    def verify(self, scan: PolarScan, gp: GlobalPose, base_to_radar: Pose2 = Pose2(),
               t0: float | None = None, velocity: tuple[float, float, float] | None = None) -> GlobalPose:
        """`gp` (an answer for `scan`) checked by the verifier, whose decision replaces gp's; `gp`
        itself without a verifier. `t0`: `time.perf_counter()` when the query began. `velocity`:
        base_link's (vx m/s, vy m/s, wz rad/s, own frame) during the scan when known (odometry), for
        the verifier's motion compensation; None = the verifier's own (zero unless it tracks)."""
        if self.verifier is None:
            return gp
        return self._verified(scan, gp, base_to_radar, time.perf_counter() if t0 is None else t0, velocity)

    def _verified(self, scan: PolarScan, gp: GlobalPose, base_to_radar: Pose2, t0: float,
                  velocity: tuple[float, float, float] | None) -> GlobalPose:
        """The descriptor answer `gp` checked by the verifier (module docstring)."""
        v = self.verifier
        if v.base_to_radar != base_to_radar:
            raise BadInputError(f"the verifier's radar mounting {v.base_to_radar} differs from {base_to_radar}")
        verdict = v.verify(scan, gp, velocity)
        ms = (time.perf_counter() - t0) * 1e3
        if not verdict.accepted:
            cfg = self.config
            cov = np.diag([cfg.unconfident_sigma_xy_m**2] * 2 + [math.radians(cfg.unconfident_sigma_yaw_deg) ** 2])
            return GlobalPose(gp.pose, cov, gp.score, False, "no confident match: " + verdict.text,
                              gp.candidates, ms)
        return GlobalPose(verdict.pose, np.asarray(verdict.covariance, dtype=np.float64), gp.score, True,
                          verdict.text, gp.candidates, ms)

    def localize_image(self, image: np.ndarray, base_to_radar: Pose2 = Pose2(), t0: float | None = None) -> GlobalPose:
        """As `localize`, from a radar ring x sector image (rings, sectors) in the radar frame."""
        t0 = time.perf_counter() if t0 is None else t0
        if not np.all(np.isfinite(image)):
            raise BadInputError("radar ring x sector image has non-finite values")
        if float(np.ptp(image)) == 0.0:
            raise BadInputError("radar scan is blank (all bins equal): nothing to recognize")
        emb, desc = self.model.describe(image)
        idx, dist = self.index.search(desc[0], self.config.top_k)
        # The keyframe images are in their base_link frames.
        return ranked_answer(emb[0], idx, dist, self.ids, self.poses, self.poses, self.embeddings,
                             base_to_radar.inverse(), self.config, t0)


def ranked_answer(query_embedding: np.ndarray, idx: np.ndarray, dist: np.ndarray, ids: np.ndarray,
                  image_frames: np.ndarray, positions: np.ndarray, embeddings: np.ndarray, radar_to_base: Pose2,
                  cfg: GlobalLocalizerConfig, t0: float) -> GlobalPose:
    """The answer from a descriptor ranking (`idx`, `dist`: the top-k keyframes, best first).

    Each candidate's pose is its keyframe image's frame (`image_frames` (K, 3), map frame) turned
    by the yaw between the query's ring x sector embedding and the keyframe's (`embeddings`
    (K, R, S)), carried to base_link by `radar_to_base`. The confidence test runs on the keyframes'
    `positions` (K, >= 2; m). `t0`: `time.perf_counter()` when the query began."""
    cands = []
    for i, d in zip(idx, dist, strict=True):
        rel_yaw, _ = estimate_yaw(query_embedding, embeddings[i])
        # The query's radar sits rel_yaw from the keyframe image's frame.
        frame = Pose2.from_array(image_frames[i])
        cands.append((int(ids[i]), float(d), frame @ Pose2(0.0, 0.0, rel_yaw) @ radar_to_base))
    confident, cov, detail = confidence_test(dist, positions[idx, :2], cfg, cfg.max_ratio)
    reason = (f"matched keyframe {cands[0][0]} ({detail})" if confident else "no confident match: " + detail)
    return GlobalPose(cands[0][2], cov, float(dist[0]), confident, reason, tuple(cands),
                      (time.perf_counter() - t0) * 1e3)
