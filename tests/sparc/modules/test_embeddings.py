"""The decoder's shared masked softmax (sparc.modules.embeddings)."""

from __future__ import annotations

import torch

from sparc.modules.embeddings import masked_softmax


def test_masked_entries_weigh_exactly_zero():
    x = torch.randn(4, 16, generator=torch.Generator().manual_seed(3))
    valid = torch.rand(4, 16, generator=torch.Generator().manual_seed(4)) > 0.3
    w = masked_softmax(x, valid, -1)
    assert torch.all(w[~valid] == 0) and torch.allclose(w.sum(-1), torch.ones(4))


def test_an_all_masked_row_is_zero():
    w = masked_softmax(torch.randn(2, 8), torch.zeros(2, 8, dtype=torch.bool), -1)
    assert torch.all(w == 0)
