"""World presets: dataclass configurations read from `presets/<name>.yaml`.

Every length is in metres, densities per km^2 (objects) or per km of road (traffic).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from radar_lidar_loc.config import load_config
from radar_lidar_loc.errors import BadInputError

PRESET_DIR = Path(__file__).resolve().parent / "presets"
PRESETS = ("urban", "riverside", "campus")


@dataclass
class RoadConfig:
    spacing_m: list[float] = field(default_factory=lambda: [100.0, 150.0])  # grid block size range
    jitter_m: float = 10.0  # random displacement of intersections
    drop_edge_prob: float = 0.1  # fraction of grid streets removed (connectivity kept)
    bend_m: float = 5.0  # lateral bulge of a street between two intersections
    width_m: list[float] = field(default_factory=lambda: [9.0, 12.0])  # kerb to kerb


@dataclass
class BuildingConfig:
    per_km2: float = 1000.0
    size_m: list[float] = field(default_factory=lambda: [12.0, 40.0])
    height_m: list[float] = field(default_factory=lambda: [6.0, 20.0])
    setback_m: list[float] = field(default_factory=lambda: [2.5, 4.0])  # from the kerb
    wall_prob: float = 0.2  # probability per street side segment of a garden wall


@dataclass
class VegetationConfig:
    street_tree_spacing_m: float = 25.0
    street_tree_prob: float = 0.4
    park_trees_per_km2: float = 300.0
    bushes_per_km2: float = 200.0
    canopy_radius_m: list[float] = field(default_factory=lambda: [2.0, 4.5])
    canopy_top_m: list[float] = field(default_factory=lambda: [6.0, 13.0])


@dataclass
class FurnitureConfig:
    pole_spacing_m: float = 30.0
    sign_prob: float = 0.3


@dataclass
class FenceConfig:
    per_km2: float = 40.0
    length_m: list[float] = field(default_factory=lambda: [15.0, 60.0])
    height_m: list[float] = field(default_factory=lambda: [1.2, 2.0])


@dataclass
class RiverConfig:
    enabled: bool = False
    width_m: float = 80.0
    embankment_height_m: float = 2.5
    embankment_width_m: float = 12.0


@dataclass
class ParkingConfig:
    spacing_m: float = 6.5
    slot_prob: float = 0.6  # fraction of kerb-side positions that are parking slots
    occupied_prob: float = 0.6  # per day


@dataclass
class TrafficConfig:
    cars_per_km: float = 5.0  # moving cars per km of road


@dataclass
class WorldPreset:
    name: str = "urban"
    size_m: float = 1500.0
    resolution_m: float = 0.25
    roads: RoadConfig = field(default_factory=RoadConfig)
    buildings: BuildingConfig = field(default_factory=BuildingConfig)
    vegetation: VegetationConfig = field(default_factory=VegetationConfig)
    furniture: FurnitureConfig = field(default_factory=FurnitureConfig)
    fences: FenceConfig = field(default_factory=FenceConfig)
    river: RiverConfig = field(default_factory=RiverConfig)
    parking: ParkingConfig = field(default_factory=ParkingConfig)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)

    def __post_init__(self) -> None:
        if not 100.0 <= self.size_m <= 5000.0:
            raise BadInputError(f"world size_m must be within 100..5000 m, got {self.size_m}")
        if not 0.05 <= self.resolution_m <= 1.0:
            raise BadInputError(f"world resolution_m must be within 0.05..1 m, got {self.resolution_m}")


def load_preset(name_or_path: str | Path | WorldPreset, **overrides) -> WorldPreset:
    """A preset by name (`urban`, `riverside`, `campus`) or YAML path; `overrides` replace top-level fields."""
    if isinstance(name_or_path, WorldPreset):
        if not overrides:
            return name_or_path
        from dataclasses import replace

        return replace(name_or_path, **overrides)
    text = str(name_or_path)
    path = Path(text)
    if text in PRESETS:
        path = PRESET_DIR / f"{text}.yaml"
    elif not (path.suffix in (".yaml", ".yml") and path.is_file()):
        raise BadInputError(f"unknown world preset '{text}': use one of {', '.join(PRESETS)} or a preset YAML file")
    import yaml

    data = yaml.safe_load(path.read_text()) or {}
    data.update(overrides)
    return load_config(WorldPreset, data)
