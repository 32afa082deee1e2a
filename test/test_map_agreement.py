"""The wide map agreement the verifier judges look-alike places by, on hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from radar_lidar_loc.errors import BadInputError
from radar_lidar_loc.tracking.map_agreement import map_agreement, strong_returns


def test_strong_returns_keep_the_top_quantile_of_the_positive_pixels():
    bev = np.zeros((10, 10), np.float32)
    bev[0, :] = np.arange(1, 11)  # 10 positive pixels 1..10; zeros (no return) do not count
    strong = strong_returns(bev, 0.75)  # quantile 0.75 of 1..10 = 7.75: pixels 8, 9, 10
    assert strong.sum() == 3 and strong[0, 7:].all()
    assert not strong_returns(np.zeros((4, 4)), 0.5).any()
    with pytest.raises(BadInputError, match="quantile"):
        strong_returns(bev, 1.0)


def test_map_agreement_counts_strong_pixels_near_occupied_cells():
    strong = np.zeros((20, 20), bool)
    strong[5, 2:12] = True  # 10 strong pixels along a row
    window = np.zeros((20, 20), np.float32)
    window[5, 2:7] = 1.0  # the map has the first 5 of them
    assert map_agreement(strong, window, 0) == pytest.approx(0.5)
    shifted = np.zeros_like(window)
    shifted[6, 2:12] = 1.0  # the whole wall, one pixel off
    assert map_agreement(strong, shifted, 0) == 0.0
    assert map_agreement(strong, shifted, 1) == 1.0
    far = np.zeros_like(window)
    far[8, 2:12] = 1.0  # three pixels off: beyond a tolerance of 2 (4-connected steps)
    assert map_agreement(strong, far, 2) == 0.0 and map_agreement(strong, far, 3) == 1.0
    diagonal = np.zeros_like(window)
    diagonal[6, 12] = 1.0  # diagonal to the last strong pixel: 2 four-connected steps away
    assert map_agreement(strong, diagonal, 1) == 0.0 and map_agreement(strong, diagonal, 2) == pytest.approx(0.1)
    assert map_agreement(np.zeros_like(strong), window, 1) == 0.0
    with pytest.raises(BadInputError, match="shape"):
        map_agreement(strong, window[:10], 1)
