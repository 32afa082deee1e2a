"""The joint place-recognition head at inference (its ONNX twin under OpenCV, no torch).

Place descriptors from the tracking net's embeddings (`nn.joint_head`): an embedding of a radar
BEV or of a map window (sensor frame, the tracking matcher's grid) -> ring x sector features
(`polar_features`) -> the head's one-channel ring x sector embedding -> |FFT2| descriptor.
docs/place_recognition.md, "One network for both jobs".
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.nn.fft_descriptor import fft_descriptor
from radar_lidar_loc.place_recognition.polar_features import polar_features


class JointHeadModel:
    """A trained joint head: `describe(embeddings)` -> (ring x sector embeddings, descriptors).

    `hash` is the `.pt`'s content hash (its ONNX twin records it), `config` its `JointHeadConfig`.
    """

    def __init__(self, weights: str | Path) -> None:
        from radar_lidar_loc.nn.onnx_net import OnnxNet
        from radar_lidar_loc.nn.specs import joint_head_config
        from radar_lidar_loc.nn.weights import set_threads

        set_threads()
        self.net = OnnxNet(weights, "joint_place_recognition")
        self.config = joint_head_config(self.net.meta)
        self.hash = self.net.source_hash

    def features(self, embedding: np.ndarray, resolution_m: float, image: np.ndarray | None = None) -> np.ndarray:
        """(C, W, W) tracking embedding (sensor frame, `resolution_m` m per pixel) and, for a head
        with `image_channel`, the (W, W) image it embedded -> (C [+ 1], rings, sectors)."""
        c = self.config
        if embedding.shape[0] != c.in_channels:
            raise BadInputError(f"the joint head takes {c.in_channels}-channel embeddings, got {embedding.shape[0]}: "
                                "pass the tracking net's embedding it was trained on")
        if c.image_channel:
            if image is None or np.shape(image) != embedding.shape[1:]:
                raise BadInputError("this joint head also takes the image the tracking net embedded, of the "
                                    f"embedding's {embedding.shape[1:]} pixels")
            embedding = np.concatenate([embedding, np.asarray(image, np.float32)[None]])
        return polar_features(embedding, resolution_m, c.rings, c.sectors, c.max_range_m, c.supersample)

    def describe_features(self, features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, C [+ 1], rings, sectors) features -> ((N, rings, sectors) embeddings, (N, D) descriptors), float32."""
        x = np.asarray(features, dtype=np.float64)
        c = self.config
        # As `JointPlaceHead.standardize` (torch's std is the sample standard deviation).
        groups = [x[:, :c.in_channels]] + ([x[:, c.in_channels:]] if c.image_channel else [])
        x = np.concatenate([(g - g.mean(axis=(-3, -2, -1), keepdims=True))
                            / (g.std(axis=(-3, -2, -1), ddof=1, keepdims=True) + 1e-6) for g in groups], axis=1)
        emb = self.net.run(x.astype(np.float32))[:, 0]
        return emb, fft_descriptor(emb, c.descriptor_size).astype(np.float32)

    def describe(self, embeddings, resolution_m: float, images=None) -> tuple[np.ndarray, np.ndarray]:
        """Tracking embeddings (each (C, W, W)) and, for a head with `image_channel`, the images
        they embed -> ((N, rings, sectors), (N, D)) float32."""
        if images is None:
            feats = [self.features(e, resolution_m) for e in embeddings]
        else:
            feats = [self.features(e, resolution_m, i) for e, i in zip(embeddings, images, strict=True)]
        return self.describe_features(np.stack(feats))
