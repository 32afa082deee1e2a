"""Materials of the 2.5D world and how each sensor sees them.

Object materials live in `World.material` (per 0.25 m cell), ground materials in
`World.ground_material` (per 1 m cell). Radar values are relative to a concrete facade; lidar
reflectivity is the fraction of the emitted pulse a Lambertian patch of that material returns.
"""

from __future__ import annotations

import numpy as np

EMPTY, BUILDING, WALL, FENCE, FOLIAGE, TRUNK, POLE, KERB, CAR, SIGN = range(10)
OBJECT_NAMES = ("empty", "building", "wall", "fence", "foliage", "trunk", "pole", "kerb", "car", "sign")

ASPHALT, PAVEMENT, GRASS, WATER = range(4)
GROUND_NAMES = ("asphalt", "pavement", "grass", "water")

# Radar radar cross-section per cell face, relative (linear power), at normal incidence.
RADAR_BACKSCATTER = np.array([0.0, 1.0, 0.8, 0.6, 0.12, 0.25, 2.5, 0.5, 3.0, 3.0], dtype=np.float32)
# Fraction of radar power that passes one 0.25 m cell of the material (foliage and fences are
# partly transparent at 77 GHz; everything solid stops the beam).
RADAR_TRANSMISSION = np.array([1.0, 0.0, 0.02, 0.55, 0.7, 0.1, 0.3, 0.0, 0.02, 0.2], dtype=np.float32)
# Exponent of the incidence cosine: large = mirror-like (smooth facades, car bodies), small = rough.
RADAR_INCIDENCE_EXP = np.array([1.0, 2.0, 1.5, 0.5, 0.2, 0.5, 0.0, 1.0, 1.0, 4.0], dtype=np.float32)
# Ground backscatter at 45 degrees grazing, relative; falls with grazing angle (see radar model).
RADAR_GROUND_BACKSCATTER = np.array([0.03, 0.05, 0.12, 0.002], dtype=np.float32)

LIDAR_REFLECTIVITY = np.array([0.0, 0.35, 0.3, 0.5, 0.25, 0.2, 0.6, 0.3, 0.5, 0.9], dtype=np.float32)
# Probability that a lidar beam crossing one cell of the material returns from it.
LIDAR_HIT_PROB = np.array([0.0, 1.0, 1.0, 0.35, 0.45, 1.0, 1.0, 1.0, 1.0, 1.0], dtype=np.float32)
LIDAR_GROUND_REFLECTIVITY = np.array([0.12, 0.2, 0.15, 0.0], dtype=np.float32)
