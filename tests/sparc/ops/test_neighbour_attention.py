"""neighbour_attention: per head, a softmax over each query's valid neighbours of the dot products with
their key rows, weighting their value rows; invalid neighbours weigh nothing."""

import torch

from sparc.ops import neighbour_attention

torch.set_num_threads(2)


def _inputs(seed=0, queries=9, rows=15, channels=12, neighbours=4):
    g = torch.Generator().manual_seed(seed)
    q, keys, vals = (torch.randn(n, channels, generator=g) for n in (queries, rows, rows))
    idx = torch.randint(0, rows, (queries, neighbours), generator=g)
    valid = torch.rand(queries, neighbours, generator=g) < 0.7
    return q, keys, vals, idx, valid


def _per_query(q, keys, vals, idx, valid, heads):
    """The definition, one query and head at a time."""
    out = torch.zeros_like(q)
    dh = q.shape[1] // heads
    for i in range(q.shape[0]):
        ok = idx[i][valid[i]]
        for h in range(heads):
            cols = slice(h * dh, (h + 1) * dh)
            if len(ok):
                w = torch.softmax(keys[ok, cols] @ q[i, cols], 0)  # (valid neighbours,)
                out[i, cols] = w @ vals[ok, cols]
    return out


def test_equals_the_softmax_over_each_querys_valid_neighbours_per_head():
    q, keys, vals, idx, valid = _inputs()
    valid[0] = False  # a query without a valid neighbour
    got = neighbour_attention(q, keys, vals, idx, valid, 3)
    torch.testing.assert_close(got, _per_query(q, keys, vals, idx, valid, 3), rtol=1e-5, atol=1e-6)
    assert not got[0].any()


def test_an_invalid_neighbours_rows_change_nothing():
    q, keys, vals, idx, valid = _inputs(1)
    want = neighbour_attention(q, keys, vals, idx, valid, 4)
    bad = torch.unique(idx[~valid])
    bad = bad[~torch.isin(bad, idx[valid])]  # rows only invalid neighbours point at
    assert bad.numel() > 0
    keys[bad], vals[bad] = 1e3, -1e3
    torch.testing.assert_close(neighbour_attention(q, keys, vals, idx, valid, 4), want)
