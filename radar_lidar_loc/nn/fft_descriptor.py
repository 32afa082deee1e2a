"""The rotation-invariant |FFT2| descriptor of a ring x sector embedding (DiSCO).

A yaw of the vehicle is a circular shift of the embedding along sectors, which changes only the
phase of its 2D Fourier transform along that axis: the magnitude of the centred FFT does not
change. The place-recognition network's training and the place-recognition search both use it.
"""

from __future__ import annotations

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
