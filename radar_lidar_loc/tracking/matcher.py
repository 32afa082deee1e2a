"""Shared-embedding scan-to-map matcher: candidate SE(2) offsets scored by Euclidean distance.

Frames and images. A radar BEV (`PolarScan.to_cartesian`) and a map window (`MapStore.window`) are
W x W float32 images in the BEV convention of docs/internal-api.md: row 0 = forward (+x), column
0 = left (+y); pixel (r, c) is the point x = (c0 - r) * res, y = (c0 - c) * res, c0 = (W - 1) / 2.

Candidates. The true radar pose T is the predicted pose P composed with an offset
delta = (t, theta): T = P @ delta, t in metres in P's frame, theta in radians. The map window is
embedded once, in the frame of an *anchor* pose A (the pose it was fetched at); G = A^-1 P
= (g, phi) places the prediction in that window. A radar point q (frame T) lies at the anchor-frame
point R(phi + theta) q + g + s with s = R(phi) t. For each theta the radar embedding is warped once
(rotation phi + theta, the sub-pixel part of g) and the score over all integer-pixel shifts s is
the squared Euclidean distance

    D(s, theta) = sum_v w(v) ||e_r(v) - e_m(v + s)||^2
                = sum w ||e_r||^2 + (w * ||e_m||^2)(s) - 2 sum_c (w e_r,c * e_m,c)(s)

over the radar's disc w, the two correlations computed by FFT (the map-side spectra once per
scan crop, the map embedding once per window). Distances (mean per disc pixel) become a softmax
over all candidates; its moments give the offset mean and its full 3x3 covariance, its per-axis
marginals the classes the training loss scores. Everything is torch and differentiable.

One module, over 400 lines: the candidate search, its posterior and peak, and the two embedders are
the matcher's one computation (training scores the same functions).
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.geometry import Pose2


@dataclass
class MatcherConfig:
    """Search grid and image sizes of the matcher.

    resolution_m: metres per pixel of the radar BEV and the map window (both).
    radar_px: radar BEV width (pixels). fft_px: correlation canvas width (pixels).
    disc_radius_px: radius of the radar disc that is scored (pixels; beyond it radar is ignored).
    search_px: translation half-range in pixels per axis (12 px x 0.5 m = +-6 m).
    rotation_step_deg, rotation_steps: rotation candidates theta = k * step, |k| <= steps.
    anchor_px: width of the map window embedded once and reused while the vehicle stays in it.
    reanchor_distance_m, reanchor_yaw_deg: fetch and embed a new window beyond these.
    peak_offset: report the best candidate refined between grid points (a parabola through the
      per-rotation minimum distances, then through the distances around the best shift of that
      rotation) instead of the softmax mean; the covariance becomes the softmax's second moment
      about that offset. Inference only (training scores the softmax). It tracks closer than the
      mean, whose pull towards the search centre biases every match (docs/results.md).
    """

    resolution_m: float = 0.5
    radar_px: int = 256
    fft_px: int = 256
    disc_radius_px: int = 112
    search_px: int = 12
    rotation_step_deg: float = 1.5
    rotation_steps: int = 4
    anchor_px: int = 384
    reanchor_distance_m: float = 16.0
    reanchor_yaw_deg: float = 20.0
    peak_offset: bool = True

    def __post_init__(self) -> None:
        if self.resolution_m <= 0:
            raise BadInputError(f"parameter 'resolution_m' must be > 0, got {self.resolution_m}")
        if self.search_px < 1 or self.rotation_steps < 0 or self.rotation_step_deg <= 0:
            raise BadInputError("parameters 'search_px' >= 1, 'rotation_steps' >= 0, 'rotation_step_deg' > 0 needed")
        if self.disc_radius_px + self.search_px + 2 > self.fft_px // 2:
            raise BadInputError(
                f"disc_radius_px ({self.disc_radius_px}) + search_px ({self.search_px}) + 2 must fit in half of "
                f"fft_px ({self.fft_px}) so the FFT correlation does not wrap around"
            )
        if self.disc_radius_px * 2 > self.radar_px:
            raise BadInputError(f"disc_radius_px {self.disc_radius_px} exceeds half of radar_px {self.radar_px}")
        margin_m = (self.anchor_px - self.fft_px) / 2 * self.resolution_m
        if self.anchor_px < self.fft_px or self.reanchor_distance_m >= margin_m:
            raise BadInputError(
                f"anchor_px ({self.anchor_px}) must exceed fft_px ({self.fft_px}) by more than "
                f"2 * reanchor_distance_m / resolution_m ({self.reanchor_distance_m} m)"
            )

    @property
    def thetas_rad(self) -> np.ndarray:
        k = np.arange(-self.rotation_steps, self.rotation_steps + 1)
        return np.deg2rad(k * self.rotation_step_deg)

    @property
    def search_m(self) -> float:
        return self.search_px * self.resolution_m

    @property
    def search_deg(self) -> float:
        return self.rotation_steps * self.rotation_step_deg

    def near_search_edge(self, offset: np.ndarray) -> bool:
        """True when an offset (tx m, ty m, theta rad) lies in the outer tenth of the search range."""
        return (max(abs(offset[0]), abs(offset[1])) > 0.9 * self.search_m
                or abs(math.degrees(offset[2])) > 0.9 * self.search_deg)


@dataclass
class CandidatePosterior:
    """Torch outputs of one batched match (B = batch).

    distances: (B, R, S, S) mean squared embedding distance per candidate (theta, row shift, column shift).
    prob: same shape, softmax over all candidates of one batch item.
    offsets: (B, R, S, S, 3) candidate offsets delta = (tx m, ty m, theta rad) in the predicted frame.
    mean: (B, 3) expected offset; cov: (B, 3, 3) covariance of the offset distribution.
    marg_theta: (B, R); marg_row, marg_col: (B, S) per-axis marginals over the candidate grid.
    """

    distances: torch.Tensor
    prob: torch.Tensor
    offsets: torch.Tensor
    mean: torch.Tensor
    cov: torch.Tensor
    marg_theta: torch.Tensor
    marg_row: torch.Tensor
    marg_col: torch.Tensor


def _canvas_coords(n: int, res: float, device=None) -> tuple[torch.Tensor, torch.Tensor]:
    """Metric coordinates (x, y) of every pixel of an n x n BEV canvas, each (n, n)."""
    c0 = (n - 1) / 2.0
    idx = torch.arange(n, dtype=torch.float32, device=device)
    x = (c0 - idx)[:, None].expand(n, n) * res
    y = (c0 - idx)[None, :].expand(n, n) * res
    return x, y


def warp_radar(e_radar: torch.Tensor, angles: torch.Tensor, g_frac: torch.Tensor, cfg: MatcherConfig) -> torch.Tensor:
    """Place radar embeddings into the correlation canvas rotated and sub-pixel shifted.

    e_radar (B, C, H, W) in the radar frame; angles (B, R) rad (phi + theta); g_frac (B, 2) metres.
    Output (B, R, C, N, N): out(v) = e_radar(R(angle)^-1 (v - g_frac)), bilinear, zeros outside.
    """
    b, c, h, w = e_radar.shape
    r = angles.shape[1]
    n, res = cfg.fft_px, cfg.resolution_m
    vx, vy = _canvas_coords(n, res, e_radar.device)
    dx = vx[None, None] - g_frac[:, 0, None, None, None]
    dy = vy[None, None] - g_frac[:, 1, None, None, None]
    ca, sa = torch.cos(angles)[..., None, None], torch.sin(angles)[..., None, None]
    qx = ca * dx + sa * dy
    qy = -sa * dx + ca * dy
    c0h, c0w = (h - 1) / 2.0, (w - 1) / 2.0
    rows = c0h - qx / res
    cols = c0w - qy / res
    grid = torch.stack([cols / (w - 1) * 2.0 - 1.0, rows / (h - 1) * 2.0 - 1.0], dim=-1).reshape(b * r, n, n, 2)
    src = e_radar[:, None].expand(b, r, c, h, w).reshape(b * r, c, h, w)
    out = F.grid_sample(src, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    return out.reshape(b, r, c, n, n)


def warp_radar_fast(e_radar: np.ndarray, angles: np.ndarray, g_frac: np.ndarray, cfg: MatcherConfig) -> torch.Tensor:
    """`warp_radar` for one scan at inference, with OpenCV (same geometry; not differentiable).

    e_radar (C, H, W) float32 numpy (C <= 4); angles (R,) rad; g_frac (2,) m -> (1, R, C, N, N).
    Output pixel (column c, row r) samples the source at the affine map written out in the body.
    """
    c_, h, w = e_radar.shape
    n, res = cfg.fft_px, cfg.resolution_m
    c0n, c0h, c0w = (n - 1) / 2.0, (h - 1) / 2.0, (w - 1) / 2.0
    gx, gy = float(g_frac[0]) / res, float(g_frac[1]) / res
    hwc = np.ascontiguousarray(np.moveaxis(e_radar, 0, -1))
    out = np.empty((len(angles), c_, n, n), np.float32)
    for j, a in enumerate(angles):
        ca, sa = math.cos(a), math.sin(a)
        m = np.array([[ca, -sa, c0w + sa * (c0n - gx) - ca * (c0n - gy)],
                      [sa, ca, c0h - ca * (c0n - gx) - sa * (c0n - gy)]])
        wimg = cv2.warpAffine(hwc, m, (n, n), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        out[j] = wimg.reshape(n, n, c_).transpose(2, 0, 1)
    return torch.from_numpy(out)[None]


@functools.lru_cache(maxsize=4)
def _radar_disc(h: int, w: int, radius_px: int) -> np.ndarray:
    """(H, W) float32 disc of `radius_px` around the image centre (the scored radar area)."""
    r, c = np.meshgrid(np.arange(h) - (h - 1) / 2.0, np.arange(w) - (w - 1) / 2.0, indexing="ij")
    return ((r * r + c * c) <= radius_px ** 2).astype(np.float32)


def disc_mask(g_frac: torch.Tensor, cfg: MatcherConfig) -> torch.Tensor:
    """(B, N, N) float mask of the scored radar disc centred at g_frac (metres) in the canvas."""
    vx, vy = _canvas_coords(cfg.fft_px, cfg.resolution_m, g_frac.device)
    d2 = (vx[None] - g_frac[:, 0, None, None]) ** 2 + (vy[None] - g_frac[:, 1, None, None]) ** 2
    return (d2 <= (cfg.disc_radius_px * cfg.resolution_m) ** 2).to(torch.float32)


@dataclass
class RadarSide:
    """The radar half of `candidate_distances` for one placement (phi, g_frac) of a radar embedding:
    what every map crop it is compared with shares (verification compares one scan with up to 15
    places at the same placement; `EmbeddedScan` keeps it).

    spectrum: (B, R, C, N, N // 2 + 1) complex rfft2 of the rotated, shifted, disc-masked embedding;
    energy: (B, R) its sum of squares; mask_spectrum: (B, N, N // 2 + 1) rfft2 of the disc mask;
    area: (B,) the disc's pixel count.
    """

    spectrum: torch.Tensor
    energy: torch.Tensor
    mask_spectrum: torch.Tensor
    area: torch.Tensor


def radar_side(e_radar: torch.Tensor, phi: torch.Tensor, g_frac: torch.Tensor, cfg: MatcherConfig,
               fast_warp: bool = False) -> RadarSide:
    """The radar half of `candidate_distances` (its arguments; `RadarSide`)."""
    thetas = torch.as_tensor(cfg.thetas_rad, dtype=torch.float32, device=e_radar.device)
    angles = phi[:, None].to(torch.float32) + thetas[None, :]
    mask = disc_mask(g_frac, cfg)  # (B, N, N)
    if fast_warp and e_radar.shape[0] == 1 and e_radar.shape[1] <= 4 and not e_radar.requires_grad:
        # Inference: mask in the radar frame first (the disc maps onto the canvas disc), so the
        # warped image needs no second pass; it differs from the training path only at the rim.
        masked = e_radar[0].numpy() * _radar_disc(e_radar.shape[-2], e_radar.shape[-1], cfg.disc_radius_px)
        a = warp_radar_fast(masked, angles[0].numpy(), g_frac[0].numpy(), cfg)
    else:
        a = warp_radar(e_radar, angles, g_frac, cfg) * mask[:, None, None]
    return RadarSide(torch.fft.rfft2(a), (a * a).sum(dim=(2, 3, 4)), torch.fft.rfft2(mask),
                     mask.sum(dim=(1, 2)).clamp_min(1.0))


@functools.lru_cache(maxsize=4)
def _shift_window_dft(n: int, search_px: int, device: str) -> tuple[torch.Tensor, torch.Tensor]:
    """The inverse real 2-D DFT of an (n, n // 2 + 1) half spectrum X of a real correlation,
    evaluated at the search's shifts only, for the conjugate spectrum: irfft2(conj(X))[u, v] =
    Re(A @ X @ B)[u, v] for u, v in -search_px..search_px (mod n). A (S, n) sums the rows, B
    (n // 2 + 1, S) the half columns, each counted twice but the first and the Nyquist one
    (irfft2's Hermitian extension), both with irfft2's 1 / n. The conjugate, because the product
    is formed as radar spectrum x conjugate map spectrum: torch multiplies by a lazily conjugated
    tensor ~4 x slower, and the map's is the smaller one to resolve.

    Built outside inference mode: cached, the matrices serve inference and training alike, and an
    inference tensor cannot enter a graph autograd records (training validates, in inference
    mode, before its first step)."""
    with torch.inference_mode(False):
        shifts = (torch.arange(-search_px, search_px + 1, dtype=torch.float64) % n)
        k1 = torch.arange(n, dtype=torch.float64)
        a = torch.exp(-2j * math.pi * shifts[:, None] * k1[None, :] / n) / n
        nf = n // 2 + 1
        weight = torch.full((nf,), 2.0, dtype=torch.float64)
        weight[0] = 1.0
        if n % 2 == 0:
            weight[-1] = 1.0
        k2 = torch.arange(nf, dtype=torch.float64)
        b = weight[:, None] * torch.exp(-2j * math.pi * k2[:, None] * shifts[None, :] / n) / n
        return a.to(torch.complex64).to(device), b.to(torch.complex64).to(device)


def map_distances(side: RadarSide, e_map: torch.Tensor, cfg: MatcherConfig) -> torch.Tensor:
    """The map half of `candidate_distances`: `side` compared with map embeddings e_map (B, C, N, N)
    -> (B, R, S, S) mean squared distances. The correlations are transformed back only at the
    S x S shifts searched (`_shift_window_dft`: 6 x less work than a full inverse FFT)."""
    n = cfg.fft_px
    e_map = e_map.contiguous()
    a, b = _shift_window_dft(n, cfg.search_px, str(e_map.device))
    fm_conj = torch.fft.rfft2(e_map).conj().resolve_conj()[:, None]
    cross_w = (a @ (side.spectrum * fm_conj).sum(dim=2) @ b).real  # (B, R, S, S)
    fmsq_conj = torch.fft.rfft2((e_map * e_map).sum(dim=1)).conj().resolve_conj()
    t2_w = (a @ (side.mask_spectrum * fmsq_conj) @ b).real  # (B, S, S)
    d = side.energy[:, :, None, None] + t2_w[:, None] - 2.0 * cross_w
    return d / side.area[:, None, None, None]


def candidate_distances(e_radar: torch.Tensor, e_map: torch.Tensor, phi: torch.Tensor, g_frac: torch.Tensor,
                        cfg: MatcherConfig, fast_warp: bool = False) -> torch.Tensor:
    """Mean squared embedding distance for every candidate, (B, R, S, S).

    e_radar (B, C, H, W): radar embedding in the predicted radar frame. e_map (B, C, N, N): map
    embedding in a frame K with K^-1 P = (g_frac, phi); phi (B,) rad, g_frac (B, 2) m. Index
    [b, j, i, k] is theta_j and canvas shift (row i - K, column k - K), i.e. s = (-(i - K), -(k - K)) * res.
    Computed as `map_distances(radar_side(...), e_map)`.
    """
    return map_distances(radar_side(e_radar, phi, g_frac, cfg, fast_warp), e_map, cfg)


def candidate_offsets(phi: torch.Tensor, cfg: MatcherConfig) -> torch.Tensor:
    """(B, R, S, S, 3) offsets delta = (tx, ty, theta) in the predicted frame for each candidate."""
    res, kk = cfg.resolution_m, cfg.search_px
    thetas = torch.as_tensor(cfg.thetas_rad, dtype=torch.float32, device=phi.device)
    k = torch.arange(-kk, kk + 1, dtype=torch.float32, device=phi.device)
    sx = (-k * res)[:, None].expand(len(k), len(k))
    sy = (-k * res)[None, :].expand(len(k), len(k))
    c, s = torch.cos(phi)[:, None, None], torch.sin(phi)[:, None, None]
    tx = c * sx + s * sy  # t = R(-phi) s
    ty = -s * sx + c * sy
    b, r = phi.shape[0], len(thetas)
    tx = tx[:, None].expand(b, r, len(k), len(k))
    ty = ty[:, None].expand(b, r, len(k), len(k))
    th = thetas[None, :, None, None].expand(b, r, len(k), len(k))
    return torch.stack([tx, ty, th], dim=-1)


def posterior(distances: torch.Tensor, temperature: torch.Tensor | float, phi: torch.Tensor,
              cfg: MatcherConfig) -> CandidatePosterior:
    """Softmax of -distance / temperature over all candidates, its moments and marginals."""
    b = distances.shape[0]
    logits = -distances / temperature
    prob = torch.softmax(logits.reshape(b, -1), dim=1).reshape(distances.shape)
    offsets = candidate_offsets(phi, cfg)
    p = prob[..., None]
    mean = (p * offsets).sum(dim=(1, 2, 3))
    centred = offsets - mean[:, None, None, None, :]
    cov = torch.einsum("brijk,brijl->bkl", p * centred, centred)
    return CandidatePosterior(distances, prob, offsets, mean, cov,
                              prob.sum(dim=(2, 3)), prob.sum(dim=(1, 3)), prob.sum(dim=(1, 2)))


def _parabola_vertex(v: np.ndarray, k: int) -> float:
    """Sub-sample position (in [-0.5, 0.5]) of the minimum of `v` around its sample k."""
    if k <= 0 or k >= len(v) - 1:
        return 0.0
    curv = v[k - 1] - 2.0 * v[k] + v[k + 1]
    return float(np.clip(0.5 * (v[k - 1] - v[k + 1]) / curv, -0.5, 0.5)) if curv > 0 else 0.0


def refined_peak(distances: np.ndarray, offsets: np.ndarray, cfg: MatcherConfig) -> np.ndarray:
    """The best candidate offset (tx m, ty m, theta rad) refined between grid points.

    distances (R, S, S) of one match; offsets (R, S, S, 3) its candidate offsets. Rotation: a
    parabola through the minimum distance of each rotation; translation: parabolas along the row
    and column through the best shift of the best rotation.
    """
    r = distances.shape[0]
    per_rot = distances.reshape(r, -1).min(axis=1)
    k = int(np.argmin(per_rot))
    plane = distances[k]
    i, j = (int(n) for n in np.unravel_index(int(np.argmin(plane)), plane.shape))
    out = offsets[k, i, j].copy()
    di, dj = _parabola_vertex(plane[:, j], i), _parabola_vertex(plane[i, :], j)
    if di:
        out[:2] += di * (offsets[k, i + 1, j, :2] - offsets[k, i - 1, j, :2]) / 2.0
    if dj:
        out[:2] += dj * (offsets[k, i, j + 1, :2] - offsets[k, i, j - 1, :2]) / 2.0
    out[2] = cfg.thetas_rad[k] + _parabola_vertex(per_rot, k) * math.radians(cfg.rotation_step_deg)
    return out


# ---------------------------------------------------------------------------------------- embedders
class LearnedEmbedder:
    """Embeds BEV images with a `TrackingNet` (inference: eval mode, no grad, channels-last).

    doppler_corrected: the net was trained on radar BEVs with the Doppler range shift undone
    (`tracking.bev`); a net trained without it learned its training speeds' average shift and
    must get uncorrected BEVs.
    """

    name = "shared_embedding"

    def __init__(self, net, fold_batch_norm: bool = True, doppler_corrected: bool = False) -> None:
        self.doppler_corrected = doppler_corrected
        self.net = net.eval().to(memory_format=torch.channels_last)
        self.temperature = float(net.temperature.detach())
        # Batch norm folded into the convolutions: ~20 % faster on CPU (`UNet.folded`).
        self._fn = net.unet.folded().to(memory_format=torch.channels_last) if fold_batch_norm else self.net

    @torch.inference_mode()
    def embed(self, image: np.ndarray, kind: str) -> torch.Tensor:
        """(W, W) float32 image -> (C, W, W) embedding; `kind` is 'radar' or 'map' (same net)."""
        x = torch.from_numpy(np.ascontiguousarray(image, dtype=np.float32))[None, None]
        return self._fn(x.contiguous(memory_format=torch.channels_last))[0].contiguous()


class RawEmbedder:
    """The handcrafted baseline: no learning, the images themselves compared by Euclidean distance.

    The radar BEV is scaled so its 99th percentile inside the disc is 1 and clipped (occupancy is
    0/1); the temperature follows the spread of each scan's distances (`temperature = None`).
    """

    name = "handcrafted"
    temperature = None
    doppler_corrected = True  # raw images: always compare the physically corrected BEV

    def __init__(self, spread_fraction: float = 0.08) -> None:
        self.spread_fraction = spread_fraction

    def embed(self, image: np.ndarray, kind: str) -> torch.Tensor:
        img = np.asarray(image, dtype=np.float32)
        if kind == "radar":
            scale = float(np.percentile(img, 99)) or 1.0
            img = np.clip(img / scale, 0.0, 1.0)
        return torch.from_numpy(np.ascontiguousarray(img))[None]


# ---------------------------------------------------------------------------------------- matcher
@dataclass
class MatchResult:
    """One scan matched against the map around a predicted radar pose.

    offset: delta (x m, y m, yaw rad) of the matched radar pose in the predicted radar frame.
    covariance: (3, 3) of the offset (m^2, m*rad, rad^2). pose: predicted @ offset (map frame).
    min_distance: smallest mean squared embedding distance; confidence: 1 - normalised entropy of
    the candidate distribution (0 = flat, 1 = one candidate); at_edge: the mean (or, with
    `peak_offset`, the reported peak) lies in the outer tenth of the search range (the true offset
    may be outside it); runtime_ms: wall time of match.
    """

    offset: np.ndarray
    covariance: np.ndarray
    pose: Pose2
    min_distance: float
    confidence: float
    at_edge: bool
    runtime_ms: float


class EmbeddedScan:
    """A radar BEV (radar frame) embedded once, with its `RadarSide` per placement kept, so that one
    scan matched at several poses pays the network and the radar-side FFTs once per placement.

    embedding: (1, C, W, W) torch tensor; `side(phi, g_frac)` the radar half for that placement
    (phi rad, g_frac (2,) m), cached for the last `keep` placements.
    """

    def __init__(self, embedding: torch.Tensor, cfg: MatcherConfig, keep: int = 4) -> None:
        self.embedding = embedding
        self.cfg = cfg
        self.keep = keep
        self._sides: dict[tuple[float, float, float], RadarSide] = {}

    def side(self, phi: float, g_frac: tuple[float, float]) -> RadarSide:
        # Keyed to 1e-9 (m, rad): equal placements are those the matcher computes from equal poses.
        key = (round(phi, 9), round(g_frac[0], 9), round(g_frac[1], 9))
        hit = self._sides.get(key)
        if hit is None:
            hit = radar_side(self.embedding, torch.tensor([phi], dtype=torch.float32),
                             torch.tensor([g_frac], dtype=torch.float32), self.cfg, fast_warp=True)
            if len(self._sides) >= self.keep:
                self._sides.pop(next(iter(self._sides)))
            self._sides[key] = hit
        return hit


class Matcher:
    """Online matcher: keeps one embedded map window (the anchor) and matches scans against it.

    A window is any square image of at least `fft_px` + 2 pixels (the tracker's are `anchor_px`;
    verification's smaller, `VerificationConfig.window_px`): a prediction may lie as far from its
    anchor as the window's margin beyond `fft_px` allows, at most `reanchor_distance_m`.
    """

    def __init__(self, embedder, cfg: MatcherConfig | None = None) -> None:
        self.embedder = embedder
        self.cfg = cfg or MatcherConfig()
        self.anchor: Pose2 | None = None
        self._e_map: torch.Tensor | None = None
        self.windows_embedded = 0

    def has_map(self) -> bool:
        return self._e_map is not None

    def reach_m(self) -> float:
        """How far (m, per axis) a prediction may lie from the anchor: the window's margin around
        the correlation canvas (less a pixel for rounding), at most `reanchor_distance_m`."""
        if self._e_map is None:
            return 0.0
        margin_px = (self._e_map.shape[-1] - self.cfg.fft_px) // 2 - 1
        return min(self.cfg.reanchor_distance_m, margin_px * self.cfg.resolution_m)

    def needs_map(self, predicted: Pose2) -> bool:
        """True when there is no window or `predicted` (radar pose, map frame) left the anchor's reach."""
        if self.anchor is None:
            return True
        g = self.anchor.inverse() @ predicted
        return (max(abs(g.x), abs(g.y)) > self.reach_m()
                or abs(math.degrees(g.yaw)) > self.cfg.reanchor_yaw_deg)

    def embed_window(self, window: np.ndarray) -> torch.Tensor:
        """A map window (square, at least fft_px + 2 pixels, BEV convention) checked and embedded
        -> (C, W, W); `set_embedded_map` takes it."""
        window = np.asarray(window, dtype=np.float32)
        n = self.cfg.fft_px
        if window.ndim != 2 or window.shape[0] != window.shape[1] or window.shape[0] < n + 2:
            raise BadInputError(f"map window must be square and at least {n + 2} pixels at "
                                f"{self.cfg.resolution_m} m ({self.cfg.anchor_px} for tracking), got {window.shape}")
        if not np.all(np.isfinite(window)):
            raise BadInputError("map window contains NaN or infinite values")
        return self.embedder.embed(window, "map")

    def set_map(self, window: np.ndarray, anchor: Pose2) -> None:
        """Embed a map window (BEV convention, centred at `anchor`, map frame; `embed_window`)."""
        self.set_embedded_map(self.embed_window(window), anchor)

    def set_embedded_map(self, embedding: torch.Tensor, anchor: Pose2) -> None:
        """Use an already embedded window (`embed_window`'s output) centred at `anchor`."""
        self._e_map = embedding
        self.anchor = anchor
        self.windows_embedded += 1

    def clear_map(self) -> None:
        self._e_map = None
        self.anchor = None

    def embed_scan(self, radar_bev: np.ndarray) -> EmbeddedScan:
        """A radar BEV (radar_px square, radar frame) checked and embedded, for `match`."""
        bev = np.asarray(radar_bev, dtype=np.float32)
        if bev.shape != (self.cfg.radar_px, self.cfg.radar_px):
            raise BadInputError(f"radar BEV must be {self.cfg.radar_px} x {self.cfg.radar_px}, got {bev.shape}")
        with torch.inference_mode():
            return EmbeddedScan(self.embedder.embed(bev, "radar")[None], self.cfg)

    def match(self, radar: np.ndarray | EmbeddedScan, predicted: Pose2) -> MatchResult:
        """Match a radar BEV (radar_px square, radar frame), or a scan already embedded
        (`embed_scan`: the network runs once for several matches), around `predicted` (radar pose,
        map frame)."""
        t0 = time.perf_counter()
        cfg = self.cfg
        if self._e_map is None or self.anchor is None:
            raise BadInputError("matcher has no map window: call set_map first")
        scan = radar if isinstance(radar, EmbeddedScan) else self.embed_scan(radar)
        g = self.anchor.inverse() @ predicted
        res, n, a = cfg.resolution_m, cfg.fft_px, self._e_map.shape[-1]
        i_r, i_c = int(round(-g.x / res)), int(round(-g.y / res))
        m0r, m0c = (a - n) // 2 + i_r, (a - n) // 2 + i_c
        if not (0 <= m0r <= a - n and 0 <= m0c <= a - n):
            raise BadInputError(f"predicted pose is {g.x:.1f}, {g.y:.1f} m from the map window centre: outside the window")
        phi = torch.tensor([g.yaw], dtype=torch.float32)
        with torch.inference_mode():
            side = scan.side(g.yaw, (g.x + i_r * res, g.y + i_c * res))
            crop = self._e_map[:, m0r:m0r + n, m0c:m0c + n][None]
            d = map_distances(side, crop, cfg)
            temp = self.embedder.temperature
            if temp is None:  # handcrafted: scale by this scan's own spread of distances
                flat = d.reshape(-1)
                temp = max(float(self.embedder.spread_fraction * (flat.median() - flat.min())), 1e-9)
            post = posterior(d, temp, phi, cfg)
        mean = post.mean[0].double().numpy()
        cov = post.cov[0].double().numpy()
        # Edge test on the posterior mean (mass near the search border), and with peak_offset on
        # the reported peak too.
        edge = cfg.near_search_edge(mean)
        if cfg.peak_offset:
            peak = refined_peak(d[0].double().numpy(), post.offsets[0].double().numpy(), cfg)
            # A best candidate on the border is no local optimum (the true one may lie beyond the
            # range): a look-alike one street-period along a corridor shows up like this.
            edge = edge or cfg.near_search_edge(peak)
            cov = cov + np.outer(mean - peak, mean - peak)  # second moment about the peak
            mean = peak
        # A candidate grid cannot resolve below its own spacing: floor the variances accordingly.
        floor = np.diag([(res ** 2) / 12.0, (res ** 2) / 12.0, math.radians(cfg.rotation_step_deg) ** 2 / 12.0])
        cov = 0.5 * (cov + cov.T) + floor
        p = post.prob.reshape(-1).double()
        entropy = float(-(p * torch.log(p.clamp_min(1e-30))).sum())
        confidence = 1.0 - entropy / math.log(p.numel())
        offset = Pose2(float(mean[0]), float(mean[1]), float(mean[2]))
        return MatchResult(mean, cov, predicted @ offset, float(d.min()), confidence, edge,
                           (time.perf_counter() - t0) * 1000.0)
