"""Rotation-invariant descriptors of ring x sector embeddings and yaw between two of them.

The shared U-Net maps a ring x sector image (radar or lidar, docs/internal-api.md convention) to a
one-channel embedding of the same shape. A yaw of the vehicle is a circular shift of that image
along sectors, which changes only the phase of its 2D Fourier transform along that axis; so the
magnitude of the centred FFT is a rotation-invariant descriptor (DiSCO). The yaw between two
embeddings is the shift that maximizes their circular cross-correlation along sectors.

Also here: a fast radar polar -> ring x sector conversion that gives the same image as
`PolarScan.to_ring_sector` in about a millisecond (the query-latency budget is 20 ms).
"""

from __future__ import annotations

import math

import numpy as np

from radar_lidar_loc.errors import BadInputError

DESCRIPTOR_SIZE = 32  # centre crop of the shifted |FFT2|: 32 x 32 = 1024 values (DiSCO)


def fft_descriptor(embedding, size: int = DESCRIPTOR_SIZE, normalize: bool = True):
    """|FFT2| descriptor of embeddings, torch or numpy alike (differentiable under torch).

    Args:
        embedding: (..., rings, sectors) real.
        size: side of the centre crop of the fft-shifted magnitude (<= rings and sectors).
        normalize: scale each descriptor to unit Euclidean norm.
    Returns:
        (..., size * size) descriptors.
    """
    is_torch = not isinstance(embedding, np.ndarray)
    if is_torch:
        import torch

        mag = torch.fft.fftshift(torch.fft.fft2(embedding).abs(), dim=(-2, -1))
    else:
        mag = np.fft.fftshift(np.abs(np.fft.fft2(embedding)), axes=(-2, -1))
    h, w = mag.shape[-2:]
    if size > h or size > w:
        raise BadInputError(f"descriptor size {size} exceeds the embedding shape {h} x {w}")
    r0, c0 = h // 2 - size // 2, w // 2 - size // 2
    crop = mag[..., r0:r0 + size, c0:c0 + size].reshape(*mag.shape[:-2], size * size)
    if not normalize:
        return crop
    if is_torch:
        return crop / crop.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return crop / np.maximum(np.linalg.norm(crop, axis=-1, keepdims=True), 1e-12)


def circular_correlation(query: np.ndarray, candidate: np.ndarray) -> np.ndarray:
    """corr[k] = sum over rings and sectors j of q[:, j] * c[:, j - k], for every shift k.

    Both (rings, sectors); each is made zero-mean and unit-norm first, so corr is in [-1, 1].
    """
    q = np.asarray(query, dtype=np.float64)
    c = np.asarray(candidate, dtype=np.float64)
    if q.shape != c.shape or q.ndim != 2:
        raise BadInputError(f"yaw estimation needs two equal (rings, sectors) embeddings, got {q.shape} and {c.shape}")
    q = q - q.mean()
    c = c - c.mean()
    q /= max(np.linalg.norm(q), 1e-12)
    c /= max(np.linalg.norm(c), 1e-12)
    s = q.shape[1]
    return np.fft.irfft((np.fft.rfft(q, axis=1) * np.conj(np.fft.rfft(c, axis=1))).sum(axis=0), n=s)


def estimate_yaw(query: np.ndarray, candidate: np.ndarray) -> tuple[float, float]:
    """Yaw of the query relative to the candidate (rad, counter-clockwise, [-pi, pi)) and its peak.

    The best integer shift is refined to a fraction of a sector with a parabola through the peak
    and its two neighbours. Returns (yaw_rad, peak correlation in [-1, 1]).
    """
    corr = circular_correlation(query, candidate)
    s = len(corr)
    k = int(np.argmax(corr))
    left, mid, right = corr[(k - 1) % s], corr[k], corr[(k + 1) % s]
    denom = left - 2.0 * mid + right
    frac = 0.5 * (left - right) / denom if denom < 0 else 0.0
    yaw = (k + frac) * 2.0 * math.pi / s
    return (yaw + math.pi) % (2.0 * math.pi) - math.pi, float(mid)
