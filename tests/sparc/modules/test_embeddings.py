"""The decoder's shared masked softmax and positional encodings (sparc.modules.embeddings)."""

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


def test_sine_embed_3d_is_sin_at_even_and_cos_at_odd_indices_of_each_axis_in_yxz_order():
    import math

    from sparc.modules.embeddings import SINE_TEMPERATURE, sine_embed_3d

    pos, feats = torch.rand(64, 3, generator=torch.Generator().manual_seed(5)), 16
    i = torch.arange(feats, dtype=torch.float32)
    dim_t = SINE_TEMPERATURE ** (2.0 * torch.div(i, 2, rounding_mode="floor") / feats)
    want = []
    for axis in (1, 0, 2):
        arg = pos[:, axis, None] * (2.0 * math.pi) / dim_t  # (64, F)
        want.append(torch.where(i.long() % 2 == 0, torch.sin(arg), torch.cos(arg)))
    assert torch.allclose(sine_embed_3d(pos, feats), torch.cat(want, dim=-1), atol=1e-6)
