"""The 8-combination triplet loss on tiny batches with hand-computed answers, and negative mining."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from radar_lidar_loc.training.place_recognition import (
    COMBINATIONS,
    mine_negatives,
    triplet_loss_all_combinations,
)


def _one_d(values):
    """(B=1, 2 modalities, D=1) tensor from (radar, lidar) scalars."""
    return torch.tensor([[[values[0]], [values[1]]]], dtype=torch.float64, requires_grad=True)


def test_every_combination_contributes_with_known_values():
    # 1-D descriptors so distances are absolute differences.
    a, p, n = _one_d((0.0, 10.0)), _one_d((1.0, 12.0)), _one_d((4.0, 20.0))
    loss, per = triplet_loss_all_combinations(a, p, n, margin=30.0)
    # (anchor, positive, negative) modalities, 0 = radar, 1 = lidar: 30 + |a-p| - |a-n| by hand.
    expected = {(0, 0, 0): 30 + 1 - 4, (0, 0, 1): 30 + 1 - 20, (0, 1, 0): 30 + 12 - 4, (0, 1, 1): 30 + 12 - 20,
                (1, 0, 0): 30 + 9 - 6, (1, 0, 1): 30 + 9 - 10, (1, 1, 0): 30 + 2 - 6, (1, 1, 1): 30 + 2 - 10}
    assert COMBINATIONS == tuple(expected)
    np.testing.assert_allclose(per.detach().numpy(), [expected[c] for c in COMBINATIONS])
    assert loss.item() == pytest.approx(sum(expected.values()) / 8)
    # Each combination's term pulls on exactly the positive and negative images it names (in 1-D
    # the anchor's pulls can cancel; the 2-D test below checks anchors).
    for k, (_ma, mp, mn) in enumerate(COMBINATIONS):
        for t in (a, p, n):
            t.grad = None
        per[k].backward(retain_graph=True)
        for t, m in ((p, mp), (n, mn)):
            g = t.grad[0, :, 0].numpy()
            assert g[m] != 0 and g[1 - m] == 0


def test_every_combination_moves_its_anchor_modality():
    g = torch.Generator().manual_seed(5)
    a, p, n = (torch.randn(1, 2, 2, generator=g, requires_grad=True) for _ in range(3))
    _, per = triplet_loss_all_combinations(a, p, n, margin=100.0)
    for k, (ma, mp, mn) in enumerate(COMBINATIONS):
        for t in (a, p, n):
            t.grad = None
        per[k].backward(retain_graph=True)
        for t, m in ((a, ma), (p, mp), (n, mn)):
            norms = t.grad[0].norm(dim=-1)
            assert norms[m] > 0 and norms[1 - m] == 0


def test_hinge_clips_satisfied_combinations():
    a, p, n = _one_d((0.0, 10.0)), _one_d((1.0, 12.0)), _one_d((4.0, 20.0))
    _, per = triplet_loss_all_combinations(a, p, n, margin=1.0)
    # Only (radar, lidar, radar): 1 + 12 - 4 = 9 and (lidar, radar, radar): 1 + 9 - 6 = 4 are violated.
    np.testing.assert_allclose(per.detach().numpy(), [0, 0, 9, 0, 4, 0, 0, 0])


def test_batch_pairs_stay_aligned():
    """No slicing bug: the batch loss is the mean of the per-triplet losses computed alone."""
    g = torch.Generator().manual_seed(3)
    a, p, n = (torch.randn(5, 2, 16, generator=g) for _ in range(3))
    loss, _ = triplet_loss_all_combinations(a, p, n, margin=2.0)
    singles = [triplet_loss_all_combinations(a[i:i + 1], p[i:i + 1], n[i:i + 1], 2.0)[0] for i in range(5)]
    assert loss.item() == pytest.approx(torch.stack(singles).mean().item())
    perm = torch.tensor([1, 2, 3, 4, 0])
    shuffled_all, _ = triplet_loss_all_combinations(a[perm], p[perm], n[perm], 2.0)
    assert float(shuffled_all) == pytest.approx(float(loss))
    shuffled_neg, _ = triplet_loss_all_combinations(a, p, n[perm], 2.0)
    assert float(shuffled_neg) != pytest.approx(float(loss))


def test_shape_errors_are_clear():
    with pytest.raises(ValueError, match="B, 2, D"):
        triplet_loss_all_combinations(torch.zeros(2, 3, 4), torch.zeros(2, 3, 4), torch.zeros(2, 3, 4), 1.0)


def test_mining_picks_hardest_valid_negative():
    anchor = torch.tensor([[[0.0, 0.0], [0.0, 0.0]]])
    # candidate 0: identical descriptor but 1 m away (a positive, invalid); 1: far and close in
    # descriptor space (the hard one); 2: far and far in descriptor space; 3: other world, medium.
    cands = torch.tensor([[[0.0, 0.0], [0.0, 0.0]], [[0.1, 0.0], [0.2, 0.0]], [[5.0, 0.0], [5.0, 0.0]],
                          [[1.0, 0.0], [1.0, 0.0]]])
    a_xy = np.array([[0.0, 0.0]])
    c_xy = np.array([[1.0, 0.0], [8.0, 0.0], [50.0, 0.0], [0.0, 0.0]])
    idx = mine_negatives(anchor, cands, a_xy, np.array([0]), c_xy, np.array([0, 0, 0, 1]), negative_min_m=5.0)
    assert idx.tolist() == [1]
    c_xy[1] = [3.0, 0.0]  # now within 5 m: the other world's candidate is the hardest valid one
    idx = mine_negatives(anchor, cands, a_xy, np.array([0]), c_xy, np.array([0, 0, 0, 1]), negative_min_m=5.0)
    assert idx.tolist() == [3]
