"""The decoder's shared softmax (sparc.modules.embeddings): what the floor changes and what it does not."""

from __future__ import annotations

import torch

from sparc.modules.embeddings import MASKED_LOGIT, SOFTMAX_RANGE, floored_softmax, masked_softmax


def _logits(seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(8, 64, generator=g) * 5
    x[:, :10] -= 3 * SOFTMAX_RANGE  # far below the row max: floored
    return x


def test_floored_softmax_equals_softmax_where_no_logit_is_floored():
    x = torch.randn(8, 64, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(floored_softmax(x, -1), torch.softmax(x, -1), rtol=0, atol=0)


def test_floored_softmax_gradient_is_the_softmax_gradient_to_float32_precision():
    x, upstream = _logits(), torch.randn(8, 64, generator=torch.Generator().manual_seed(2))
    mine = x.clone().requires_grad_(True)
    (floored_softmax(mine, -1) * upstream).sum().backward()
    ref = x.double().requires_grad_(True)
    (torch.softmax(ref, -1) * upstream.double()).sum().backward()
    torch.testing.assert_close(mine.grad.double(), ref.grad, rtol=1e-5, atol=1e-7)


def _backward_nodes(t: torch.Tensor) -> set[str]:
    seen, todo = set(), [t.grad_fn]
    while todo:
        fn = todo.pop()
        if fn is not None and fn.name() not in seen:
            seen.add(fn.name())
            todo += [f for f, _ in fn.next_functions]
    return seen


def test_the_floor_is_a_constant_to_autograd():
    """No backward through the row maximum (its tie mask and division were 18% of a training step)."""
    nodes = _backward_nodes(floored_softmax(_logits().requires_grad_(True), -1))
    assert not any(n.startswith("Amax") for n in nodes), nodes


def test_masked_entries_weigh_exactly_zero():
    x = torch.randn(4, 16, generator=torch.Generator().manual_seed(3))
    valid = torch.rand(4, 16, generator=torch.Generator().manual_seed(4)) > 0.3
    w = masked_softmax(x, valid, -1)
    assert torch.all(w[~valid] == 0) and torch.allclose(w.sum(-1), torch.ones(4))
    assert MASKED_LOGIT < -SOFTMAX_RANGE
