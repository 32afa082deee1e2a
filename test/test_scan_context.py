"""Scan Context on small hand-computed cases: distance, shift/yaw, ring keys, the database."""

from __future__ import annotations

import math

import numpy as np
import pytest

from radar_lidar_loc.place_recognition.scan_context import (
    ScanContextDatabase,
    distance_and_shift,
    ring_key,
    shift_distances,
    shift_to_yaw,
)


def test_hand_computed_distance_per_shift():
    # 2 rings x 4 sectors. Query columns: [1,0], [0,1], [0,0] (empty), [1,1].
    q = np.array([[1.0, 0.0, 0.0, 1.0], [0.0, 1.0, 0.0, 1.0]])
    c = q.copy()
    d = shift_distances(q, c)
    assert d[0] == pytest.approx(0.0)  # identical: all 3 non-empty pairs have cosine 1
    # Shift 1: query column j vs candidate column j-1: (q1,c0) cos 0, (q2 empty), (q3,c2 empty), (q0,c3) cos 1/sqrt2.
    # Non-empty pairs: (q1,c0) and (q0,c3) -> mean cos = (0 + 1/sqrt2) / 2.
    assert d[1] == pytest.approx(1.0 - (1 / math.sqrt(2)) / 2)
    # Shift 2: (q0,c2 empty), (q1,c3) cos 1/sqrt2, (q2 empty), (q3,c1) cos 1/sqrt2 -> 1 - 1/sqrt2.
    assert d[2] == pytest.approx(1.0 - 1 / math.sqrt(2))
    # Shift 3: (q0,c1) 0, (q1,c2 empty), (q2 empty), (q3,c0) 1/sqrt2 -> 1 - (1/sqrt2)/2.
    assert d[3] == pytest.approx(1.0 - (1 / math.sqrt(2)) / 2)


def test_rotated_context_gives_zero_distance_and_yaw():
    rng = np.random.default_rng(0)
    c = rng.uniform(0, 3, size=(40, 120)) * (rng.uniform(size=(40, 120)) > 0.6)
    # A vehicle turned by +30 deg (counter-clockwise) sees every feature 10 sectors further clockwise.
    q = np.roll(c, 10, axis=1)
    dist, k = distance_and_shift(q, c)
    assert dist == pytest.approx(0.0, abs=1e-9)
    assert k == 10
    assert shift_to_yaw(k, 120) == pytest.approx(math.radians(30.0))
    assert shift_to_yaw(110, 120) == pytest.approx(math.radians(-30.0))


def test_ring_key_is_rotation_invariant():
    c = np.arange(12.0).reshape(3, 4)
    np.testing.assert_allclose(ring_key(c), [1.5, 5.5, 9.5])
    np.testing.assert_allclose(ring_key(np.roll(c, 3, axis=1)), ring_key(c))


def test_empty_contexts_have_distance_one():
    assert shift_distances(np.zeros((2, 4)), np.ones((2, 4))).tolist() == [1.0] * 4


def test_database_finds_rotated_place_among_many():
    rng = np.random.default_rng(1)
    db = rng.uniform(0, 1, size=(200, 20, 60)) * (rng.uniform(size=(200, 20, 60)) > 0.5)
    query = np.roll(db[137], -7, axis=1) + rng.normal(0, 0.01, size=(20, 60)).clip(0)
    match = ScanContextDatabase(db, num_candidates=10).query(query)
    assert match.index == 137
    assert match.yaw_rad == pytest.approx(-7 * 2 * math.pi / 60)


def test_database_rejects_wrong_shapes():
    db = ScanContextDatabase(np.ones((3, 4, 8)))
    with pytest.raises(ValueError, match="differs"):
        db.query(np.ones((4, 6)))
    with pytest.raises(ValueError, match="K, rings, sectors"):
        ScanContextDatabase(np.ones((4, 8)))
