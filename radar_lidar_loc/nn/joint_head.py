"""The joint place-recognition head: place descriptors from the tracking net's own embedding.

Issue 18's "one network for both jobs": the tracking U-Net (`nn.tracking_net`, unchanged and
frozen) embeds the radar BEV and the map window for the matcher; this head turns that same
embedding, resampled to rings x sectors around the sensor (`place_recognition.polar_features`),
into a one-channel ring x sector embedding with a small circular U-Net, and that into the DiSCO
|FFT2| descriptor (`nn.fft_descriptor`). Radar and lidar share the head as they share the
tracking net. Trained with the place-recognition triplet loss over all 8 modality combinations
(`training.joint_place_recognition`); docs/place_recognition.md, "One network for both jobs".
"""

from __future__ import annotations

from dataclasses import asdict

import torch
from torch import nn

from radar_lidar_loc.nn.fft_descriptor import fft_descriptor
from radar_lidar_loc.nn.specs import JointHeadConfig, joint_head_config
from radar_lidar_loc.nn.unet import UNet


class JointPlaceHead(nn.Module):
    """(N, C, rings, sectors) polar features of tracking embeddings -> embeddings and descriptors.

    Each feature image is standardized first, as the place-recognition net standardizes its
    images: the embedding's channels together (zero mean, unit variance over channels and cells),
    the input image's channel (`config.image_channel`, the last) on its own, since radar
    intensities and map occupancy differ in scale."""

    def __init__(self, config: JointHeadConfig = JointHeadConfig()) -> None:
        super().__init__()
        self.config = config
        self.unet = UNet(in_ch=config.unet_channels, out_ch=1, base=config.base_channels, levels=config.levels,
                         padding_mode="circular")

    def standardize(self, features: torch.Tensor) -> torch.Tensor:
        groups = [features[:, :self.config.in_channels]]
        if self.config.image_channel:
            groups.append(features[:, self.config.in_channels:])
        out = []
        for g in groups:
            mean = g.mean(dim=(-3, -2, -1), keepdim=True)
            out.append((g - mean) / (g.std(dim=(-3, -2, -1), keepdim=True) + 1e-6))
        return torch.cat(out, dim=1)

    def embed(self, features: torch.Tensor) -> torch.Tensor:
        """(N, C, rings, sectors) -> (N, rings, sectors) embeddings."""
        return self.unet(self.standardize(features))[:, 0]

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Features -> (embeddings (N, rings, sectors), unit-norm descriptors (N, D))."""
        emb = self.embed(features)
        return emb, fft_descriptor(emb.float(), self.config.descriptor_size)

    def meta(self) -> dict:
        return {"architecture": "JointPlaceHead", "config": asdict(self.config)}

    @staticmethod
    def from_meta(meta: dict) -> JointPlaceHead:
        return JointPlaceHead(joint_head_config(meta))
