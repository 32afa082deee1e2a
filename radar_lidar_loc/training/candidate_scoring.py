"""The matcher's candidate scoring in torch, differentiable: what the tracking net is trained on.

The same candidates, distances and softmax as the inference matcher (`tracking.matcher`, numpy and
OpenCV, whose module docstring holds the frames and the maths), batched (B = batch) and
differentiable in both embeddings and the temperature; the posterior adds the per-axis marginals
the training loss scores. The radar embedding is warped with `grid_sample` (bilinear, zeros
outside) where inference uses OpenCV's `warpAffine`: the same geometry, different only at the
disc's rim (test/test_matcher.py holds the two to the same distances).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from radar_lidar_loc.tracking.matcher import MatcherConfig


@dataclass
class CandidatePosterior:
    """Torch outputs of one batched match.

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


def disc_mask(g_frac: torch.Tensor, cfg: MatcherConfig) -> torch.Tensor:
    """(B, N, N) float mask of the scored radar disc centred at g_frac (metres) in the canvas."""
    vx, vy = _canvas_coords(cfg.fft_px, cfg.resolution_m, g_frac.device)
    d2 = (vx[None] - g_frac[:, 0, None, None]) ** 2 + (vy[None] - g_frac[:, 1, None, None]) ** 2
    return (d2 <= (cfg.disc_radius_px * cfg.resolution_m) ** 2).to(torch.float32)


@functools.lru_cache(maxsize=4)
def _shift_window_dft(n: int, search_px: int, device: str) -> tuple[torch.Tensor, torch.Tensor]:
    """The inverse real 2-D DFT of an (n, n // 2 + 1) half spectrum X of a real correlation,
    evaluated at the search's shifts only, for the conjugate spectrum: irfft2(conj(X))[u, v] =
    Re(A @ X @ B)[u, v] for u, v in -search_px..search_px (mod n). The inference matrices
    (`tracking.matcher.shift_window_dft`), B's first n // 2 + 1 rows only, counted twice but the
    first and the Nyquist one (irfft2's Hermitian extension: a real signal's spectrum is its own
    fold).

    Built outside inference mode: cached, the matrices serve inference and training alike, and an
    inference tensor cannot enter a graph autograd records (training validates, in inference
    mode, before its first step)."""
    from radar_lidar_loc.tracking.matcher import shift_window_dft

    a, b = shift_window_dft(n, search_px)
    b = b[: n // 2 + 1]
    weight = np.full((n // 2 + 1, 1), 2.0, np.float32)
    weight[0] = 1.0
    if n % 2 == 0:
        weight[-1] = 1.0
    with torch.inference_mode(False):
        return torch.from_numpy(a).to(device), torch.from_numpy(weight * b).to(device)


def candidate_distances(e_radar: torch.Tensor, e_map: torch.Tensor, phi: torch.Tensor, g_frac: torch.Tensor,
                        cfg: MatcherConfig) -> torch.Tensor:
    """Mean squared embedding distance for every candidate, (B, R, S, S).

    e_radar (B, C, H, W): radar embedding in the predicted radar frame. e_map (B, C, N, N): map
    embedding in a frame K with K^-1 P = (g_frac, phi); phi (B,) rad, g_frac (B, 2) m. Index
    [b, j, i, k] is theta_j and canvas shift (row i - K, column k - K), i.e. s = (-(i - K), -(k - K)) * res.
    """
    thetas = torch.as_tensor(cfg.thetas_rad, dtype=torch.float32, device=e_radar.device)
    angles = phi[:, None].to(torch.float32) + thetas[None, :]
    mask = disc_mask(g_frac, cfg)  # (B, N, N)
    warped = warp_radar(e_radar, angles, g_frac, cfg) * mask[:, None, None]
    spectrum, energy = torch.fft.rfft2(warped), (warped * warped).sum(dim=(2, 3, 4))
    a, b = _shift_window_dft(cfg.fft_px, cfg.search_px, str(e_map.device))
    e_map = e_map.contiguous()
    # The map's spectrum is the one conjugated: torch multiplies by a lazily conjugated tensor
    # ~4 x slower, and the map's is the smaller one to resolve.
    fm_conj = torch.fft.rfft2(e_map).conj().resolve_conj()[:, None]
    cross_w = (a @ (spectrum * fm_conj).sum(dim=2) @ b).real  # (B, R, S, S)
    fmsq_conj = torch.fft.rfft2((e_map * e_map).sum(dim=1)).conj().resolve_conj()
    t2_w = (a @ (torch.fft.rfft2(mask) * fmsq_conj) @ b).real  # (B, S, S)
    d = energy[:, :, None, None] + t2_w[:, None] - 2.0 * cross_w
    return d / mask.sum(dim=(1, 2)).clamp_min(1.0)[:, None, None, None]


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
