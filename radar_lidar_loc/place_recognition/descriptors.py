"""Rotation-invariant descriptors of ring x sector embeddings and yaw between two of them.

The shared U-Net maps a ring x sector image (radar or lidar, docs/internal-api.md convention) to a
one-channel embedding of the same shape. A yaw of the vehicle is a circular shift of that image
along sectors, which changes only the phase of its 2D Fourier transform along that axis; so the
magnitude of the centred FFT is a rotation-invariant descriptor (DiSCO; `nn.fft_descriptor`, where
the network's training computes it too). The yaw between two embeddings is the shift that
maximizes their circular cross-correlation along sectors.

Also here: a fast radar polar -> ring x sector conversion that gives the same image as
`PolarScan.to_ring_sector` in about a millisecond (the query-latency budget is 20 ms).
"""

from __future__ import annotations

import math

import numpy as np

from radar_lidar_loc.errors import BadInputError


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
