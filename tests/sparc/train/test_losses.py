import math
from types import SimpleNamespace

import torch

from sparc.train.losses import detection_losses, focal_term, l1_term, sigmoid_focal_loss

WEIGHTS = torch.tensor([1.0] * 8 + [0.2, 0.2])


def _focal(x: float, t: float, alpha=0.25, gamma=2.0) -> float:
    p = 1 / (1 + math.exp(-x))
    if t == 1:
        return -alpha * (1 - p) ** gamma * math.log(p)
    return -(1 - alpha) * p**gamma * math.log(1 - p)


def test_sigmoid_focal_loss_equals_hand_computation():
    x = torch.tensor([-2.0, 0.0, 1.5, 3.0])
    t = torch.tensor([1.0, 0.0, 1.0, 0.0])
    expected = torch.tensor([_focal(a, b) for a, b in zip(x.tolist(), t.tolist())])
    torch.testing.assert_close(sigmoid_focal_loss(x, t), expected)


def test_focal_term_sums_valid_queries_over_matched_count():
    logits = torch.tensor([[0.5, -1.0], [2.0, 0.1], [-0.3, 0.7]])
    valid = torch.tensor([True, True, False])
    got = focal_term(logits, valid, torch.tensor([1]), torch.tensor([0]), num_norm=1.0)
    expected = _focal(0.5, 0) + _focal(-1.0, 0) + _focal(2.0, 1) + _focal(0.1, 0)  # row 2 invalid
    assert math.isclose(got.item(), expected, rel_tol=1e-5)


def test_l1_term_weights_codes_and_masks_unknown_velocity():
    codes = torch.zeros(3, 10)
    codes[2] = torch.arange(10.0)
    target = torch.ones(1, 10)
    target[0, 9] = float("nan")
    got = l1_term(codes, torch.tensor([2]), target, WEIGHTS, num_norm=2.0)
    expected = (sum(abs(i - 1.0) for i in range(8)) + 0.2 * abs(8 - 1.0)) / 2.0
    assert math.isclose(got.item(), expected, rel_tol=1e-6)


def test_detection_losses_weight_every_layer_and_normalise_by_matches():
    tc = SimpleNamespace(
        code_weights=tuple(WEIGHTS.tolist()),
        match_cls_weight=2.0,
        match_box_weight=0.25,
        focal_alpha=0.25,
        focal_gamma=2.0,
        cls_weight=2.0,
        box_weight=0.25,
    )
    gen = torch.Generator().manual_seed(0)
    logits, codes = torch.randn(3, 5, 4, generator=gen), torch.randn(3, 5, 10, generator=gen)
    valid, labels, targets = (
        torch.ones(5, dtype=torch.bool),
        torch.tensor([1, 3]),
        torch.randn(2, 10, generator=gen),
    )
    total, terms, matches = detection_losses(logits, codes, valid, labels, targets, tc)
    assert sorted(terms) == ["l0.box", "l0.cls", "l1.box", "l1.cls", "l2.box", "l2.cls"]
    for i, (q, g) in enumerate(matches):
        qi, gi = torch.from_numpy(q), torch.from_numpy(g)
        cls = 2.0 * focal_term(logits[i], valid, qi, labels[gi], 2.0)
        box = 0.25 * l1_term(codes[i], qi, targets[gi], WEIGHTS, 2.0)
        torch.testing.assert_close(terms[f"l{i}.cls"], cls)
        torch.testing.assert_close(terms[f"l{i}.box"], box)
    torch.testing.assert_close(total, sum(terms.values()))
