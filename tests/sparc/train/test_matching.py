import itertools

import numpy as np
import torch

from sparc.train.matching import focal_cost, hungarian_match, match_cost

WEIGHTS = torch.tensor([1.0] * 8 + [0.2, 0.2])


def _case(seed, q, g, k=4):
    gen = torch.Generator().manual_seed(seed)
    logits = torch.randn(q, k, generator=gen) * 2
    codes = torch.randn(q, 10, generator=gen)
    labels = torch.randint(0, k, (g,), generator=gen)
    targets = torch.randn(g, 10, generator=gen)
    return logits, codes, labels, targets


def _brute_force(cost: np.ndarray, rows: list[int]) -> float:
    """Minimum total cost over every injective assignment of the ground truths to the given rows."""
    g = cost.shape[1]
    return min(sum(cost[r, j] for j, r in enumerate(perm)) for perm in itertools.permutations(rows, g))


def test_matching_equals_brute_force_assignment():
    for seed in range(6):
        logits, codes, labels, targets = _case(seed, q=6, g=3)
        valid = torch.ones(6, dtype=torch.bool)
        q, g = hungarian_match(logits, codes, valid, labels, targets, WEIGHTS)
        cost = match_cost(logits, codes, labels, targets, WEIGHTS).numpy()
        assert sorted(g.tolist()) == [0, 1, 2] and len(set(q.tolist())) == 3
        np.testing.assert_allclose(cost[q, g].sum(), _brute_force(cost, list(range(6))), rtol=1e-6)


def test_matching_uses_only_valid_queries():
    logits, codes, labels, targets = _case(7, q=6, g=2)
    valid = torch.tensor([False, True, False, True, True, False])
    q, g = hungarian_match(logits, codes, valid, labels, targets, WEIGHTS)
    cost = match_cost(logits, codes, labels, targets, WEIGHTS).numpy()
    assert set(q.tolist()) <= {1, 3, 4}
    np.testing.assert_allclose(cost[q, g].sum(), _brute_force(cost, [1, 3, 4]), rtol=1e-6)


def test_matching_ignores_unknown_velocity_in_the_box_cost():
    logits, codes, labels, targets = _case(3, q=4, g=2)
    nan_targets = targets.clone()
    nan_targets[:, 8:] = float("nan")
    cost = match_cost(logits, codes, labels, nan_targets, WEIGHTS)
    no_vel = match_cost(logits, codes, labels, targets, WEIGHTS * torch.tensor([1.0] * 8 + [0.0, 0.0]))
    torch.testing.assert_close(cost, no_vel)


def test_focal_cost_equals_hand_computation():
    x, a, gamma = 0.3, 0.25, 2.0
    p = 1 / (1 + np.exp(-x))
    expected = a * (1 - p) ** gamma * -np.log(p) - (1 - a) * p**gamma * -np.log(1 - p)
    got = focal_cost(torch.tensor([[x, -1.0]]), torch.tensor([0]))
    np.testing.assert_allclose(got.item(), expected, rtol=1e-5)
