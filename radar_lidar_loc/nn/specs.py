"""The networks' architectures and the facts of their training records, without torch: what the
inference runtime (`nn.onnx_net`) and the training code (`nn.tracking_net`,
`nn.place_recognition_net`) both read from a weights file's meta.
"""

from __future__ import annotations

from dataclasses import dataclass

from radar_lidar_loc.errors import BadWeightsError
from radar_lidar_loc.nn.fft_descriptor import DESCRIPTOR_SIZE
from radar_lidar_loc.nn.weights import WEIGHTS_DIR

DEFAULT_TRACKING_WEIGHTS = WEIGHTS_DIR / "tracking.pt"


@dataclass(frozen=True)
class TrackingNetSpec:
    """Architecture of the tracking net (stored in the weights' meta)."""

    out_channels: int = 4
    base_channels: int = 8
    levels: int = 3


@dataclass(frozen=True)
class PlaceRecognitionNetConfig:
    """Architecture; stored in the weights' meta so a file rebuilds the network it was trained with."""

    rings: int = 40
    sectors: int = 120
    max_range_m: float = 80.0
    base_channels: int = 16
    levels: int = 3
    descriptor_size: int = DESCRIPTOR_SIZE


@dataclass(frozen=True)
class JointHeadConfig:
    """Architecture of the joint place-recognition head (`nn.joint_head`): the tracking net's
    `in_channels`-channel embedding resampled to rings x sectors out to `max_range_m` (the tracking
    matcher's scored disc, 112 px at 0.5 m), `supersample`^2 samples per cell
    (`place_recognition.polar_features`), a small circular U-Net to one channel, and the |FFT2|
    descriptor of `descriptor_size`^2 values. `image_channel`: the tracking net's input image (the
    radar BEV or the map window), resampled the same way, enters as one more channel."""

    in_channels: int = 4
    rings: int = 40
    sectors: int = 120
    max_range_m: float = 56.0
    supersample: int = 4
    base_channels: int = 8
    levels: int = 2
    descriptor_size: int = DESCRIPTOR_SIZE
    image_channel: bool = False

    @property
    def unet_channels(self) -> int:
        """Channels the head's U-Net takes: the embedding's, and the image's when it has one."""
        return self.in_channels + int(self.image_channel)


def joint_head_config(meta: dict) -> JointHeadConfig:
    """The architecture a joint head's weights file records (`BadWeightsError` if none)."""
    if meta.get("architecture") != "JointPlaceHead" or not isinstance(meta.get("config"), dict):
        raise BadWeightsError("weights are not a JointPlaceHead (meta 'architecture' differs): pass the joint "
                              "place-recognition head's weights file")
    try:
        return JointHeadConfig(**meta["config"])
    except TypeError as exc:
        raise BadWeightsError(f"joint head weights have an unknown config: {exc}") from exc


def place_recognition_config(meta: dict) -> PlaceRecognitionNetConfig:
    """The architecture a place-recognition weights file's meta records (`BadWeightsError` if none)."""
    if meta.get("architecture") != "PlaceRecognitionNet" or not isinstance(meta.get("config"), dict):
        raise BadWeightsError("weights are not a PlaceRecognitionNet (meta 'architecture' differs): "
                              "pass the place-recognition weights file")
    try:
        return PlaceRecognitionNetConfig(**meta["config"])
    except TypeError as exc:
        raise BadWeightsError(f"place-recognition weights have an unknown config: {exc}") from exc


def training_doppler_beta(meta: dict) -> float:
    """The `doppler_beta_s` a tracking net's training undid (s; 0 = none), from its weights' record.

    Records written before the option existed have none: those nets were trained on scans with
    the Doppler shift left in."""
    import yaml

    try:
        record = yaml.safe_load(meta.get("record", "") or "") or {}
        return float((record.get("config") or {}).get("doppler_beta_s", 0.0))
    except (yaml.YAMLError, AttributeError, TypeError, ValueError) as exc:
        raise BadWeightsError(f"tracking weights record is unreadable: {exc}") from exc
