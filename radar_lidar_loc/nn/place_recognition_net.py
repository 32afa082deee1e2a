"""The shared-embedding place-recognition network (the paper's joint-learning DiSCO).

One U-Net, the same weights for radar and lidar, maps a ring x sector image (rings, sectors) to a
one-channel embedding of the same shape; `descriptor()` turns embeddings into unit-norm |FFT2|
descriptors (radar_lidar_loc.nn.fft_descriptor). Convolutions pad circularly, so the
network commutes with a circular shift along sectors (a yaw) up to the pooling grid.
"""

from __future__ import annotations

from dataclasses import asdict

import torch
from torch import nn

from radar_lidar_loc.nn.fft_descriptor import fft_descriptor
from radar_lidar_loc.nn.specs import PlaceRecognitionNetConfig, place_recognition_config
from radar_lidar_loc.nn.unet import UNet


class PlaceRecognitionNet(nn.Module):
    """Shared U-Net + FFT-magnitude descriptor.

    Input: (N, rings, sectors) or (N, 1, rings, sectors) ring x sector images, any modality. Each
    image is standardized (zero mean, unit variance) first, so radar intensities (~0.05) and lidar
    occupancies (0/1) enter on the same scale.
    """

    def __init__(self, config: PlaceRecognitionNetConfig = PlaceRecognitionNetConfig()) -> None:
        super().__init__()
        self.config = config
        self.unet = UNet(in_ch=1, out_ch=1, base=config.base_channels, levels=config.levels, padding_mode="circular")

    @staticmethod
    def standardize(images: torch.Tensor) -> torch.Tensor:
        if images.dim() == 3:
            images = images[:, None]
        mean = images.mean(dim=(-2, -1), keepdim=True)
        std = images.std(dim=(-2, -1), keepdim=True)
        return (images - mean) / (std + 1e-6)

    def embed(self, images: torch.Tensor) -> torch.Tensor:
        """(N, [1,] rings, sectors) -> (N, rings, sectors) embeddings."""
        return self.unet(self.standardize(images))[:, 0]

    def descriptor(self, embeddings: torch.Tensor) -> torch.Tensor:
        """(N, rings, sectors) embeddings -> (N, descriptor_size**2) unit-norm float32 descriptors.

        The FFT runs in float32 whatever the embeddings' precision (under CUDA mixed precision the
        U-Net gives float16, and cuFFT's half precision takes powers of two only)."""
        return fft_descriptor(embeddings.float(), self.config.descriptor_size)

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Images -> (embeddings (N, rings, sectors), descriptors (N, D))."""
        emb = self.embed(images)
        return emb, self.descriptor(emb)

    def meta(self) -> dict:
        return {"architecture": "PlaceRecognitionNet", "config": asdict(self.config)}

    @staticmethod
    def from_meta(meta: dict) -> PlaceRecognitionNet:
        return PlaceRecognitionNet(place_recognition_config(meta))
