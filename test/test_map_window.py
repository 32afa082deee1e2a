"""binary_window: the map window as the matcher sees it (supersampled, max-pooled, thresholded)."""

from __future__ import annotations

import numpy as np
import pytest

from radar_lidar_loc.geometry import Pose2
from radar_lidar_loc.tracking.map_window import binary_window


class _Noise:
    """A map source whose every window is seeded noise (occupancy in [0, 1])."""

    def window(self, x, y, yaw, size_px, resolution_m):
        return np.random.default_rng(size_px).uniform(0.0, 1.0, (size_px, size_px)) ** 8


@pytest.mark.parametrize("k", [1, 2, 3])
def test_each_pixel_is_the_maximum_of_its_block_thresholded(k):
    src = _Noise()
    w = binary_window(src, Pose2(1.0, 2.0, 0.3), 60, 0.5, supersample=k, threshold=0.2)
    fine = src.window(0, 0, 0, 60 * k, 0.5 / k).astype(np.float32)
    expected = (fine.reshape(60, k, 60, k).max(axis=(1, 3)) > 0.2).astype(np.float32)
    assert w.dtype == np.float32 and w.shape == (60, 60) and np.array_equal(w, expected)
