"""How well a radar scan's strongest returns lie on the map, out to a wide radius.

The tracking matcher scores a place within its 56 m disc and reports how peaked its posterior is
(`MatchResult.confidence`). Along a street of look-alike blocks two places 10-300 m apart often
match that disc equally peaked; what tells them apart lies further out (the next cross street, a
gap between blocks). `map_agreement` is that second opinion: the share of the scan's strongest
BEV pixels within a pixel or so of an occupied map cell, over a window reaching
`LocalizerConfig.agreement_radius_m` (100 m) around the matched radar pose.
`tracking.verification.HypothesisVerifier` tells equally confident places apart by it (docs/tracking.md,
section "Localizer").

Frames: the BEV is in the radar frame (`tracking.bev.radar_bev`, docs/internal-api.md's image
convention), the map window is fetched at the matched radar pose in the map frame with the same
convention, so equal pixels are equal points.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import binary_dilation

from radar_lidar_loc.errors import BadInputError


def strong_returns(bev: np.ndarray, quantile: float) -> np.ndarray:
    """(W, W) bool: the BEV pixels at or above the `quantile` of its positive pixels (the scan's
    strongest returns: facades, poles, parked cars; speckle and the noise floor stay out)."""
    if not 0.0 < quantile < 1.0:
        raise BadInputError(f"strong-return quantile must be in (0, 1), got {quantile}")
    bev = np.asarray(bev, dtype=np.float32)
    positive = bev[bev > 0]
    if positive.size == 0:
        return np.zeros(bev.shape, bool)
    return bev >= np.quantile(positive, quantile)


def map_agreement(strong: np.ndarray, window: np.ndarray, tolerance_px: int) -> float:
    """Share (0-1) of the `strong` pixels within `tolerance_px` 4-connected steps of an occupied
    cell of the binary map `window` (same shape, same frame); 0 when there are no strong pixels."""
    strong = np.asarray(strong, bool)
    occupied = np.asarray(window) > 0
    if strong.shape != occupied.shape:
        raise BadInputError(f"strong returns {strong.shape} and map window {occupied.shape} differ in shape")
    if tolerance_px < 0:
        raise BadInputError(f"tolerance_px must be >= 0, got {tolerance_px}")
    n = int(strong.sum())
    if n == 0:
        return 0.0
    if tolerance_px:
        occupied = binary_dilation(occupied, iterations=tolerance_px)  # 4-connected steps
    return float((strong & occupied).sum()) / n
