"""The reference ops against brute-force numpy loops."""

import numpy as np
import torch

from sparc.ops import column_topk, gather_rows, knn, topk_gather


def test_knn_returns_the_k_nearest_valid_keys():
    g = torch.Generator().manual_seed(0)
    q, keys = torch.rand(20, 3, generator=g) * 10, torch.rand(50, 3, generator=g) * 10
    valid = torch.rand(50, generator=g) > 0.4
    idx, ok = knn(q, keys, valid, 5)
    for i in range(20):
        d = ((keys - q[i]) ** 2).sum(-1).numpy()
        d[~valid.numpy()] = np.inf
        assert set(idx[i].tolist()) == set(np.argsort(d)[:5].tolist())
    assert ok.all()


def test_knn_flags_missing_neighbours_when_too_few_valid_keys():
    keys = torch.zeros(6, 3)
    valid = torch.tensor([True, False, True, False, False, False])
    idx, ok = knn(torch.zeros(2, 3), keys, valid, 4)
    assert ok.sum(1).tolist() == [2, 2]
    assert set(idx[0][ok[0]].tolist()) == {0, 2}


def test_column_topk_picks_nearest_points_per_column():
    g = torch.Generator().manual_seed(1)
    u = torch.rand(2, 40, generator=g) * 100
    valid = torch.rand(2, 40, generator=g) > 0.3
    centers = torch.arange(10, dtype=torch.float32) * 10 + 5
    idx, ok = column_topk(u, valid, centers, 4)
    for n in range(2):
        for c in range(10):
            d = (u[n] - centers[c]).abs().numpy()
            d[~valid[n].numpy()] = np.inf
            assert set(idx[n, c].tolist()) == set(np.argsort(d)[:4].tolist())


def test_topk_gather_selects_rows_of_the_top_scores():
    scores = torch.tensor([0.1, 0.9, 0.3, 0.8, 0.05, 0.7])  # 3 rows x 2 classes
    table = torch.tensor([[1.0], [2.0], [3.0]])
    top, idx, rows = topk_gather(scores, table, 3, row_divisor=2)
    assert idx.tolist() == [1, 3, 5] and rows[:, 0].tolist() == [1.0, 2.0, 3.0]
    assert torch.equal(top, scores[idx])


def test_gather_rows_keeps_index_shape():
    table = torch.arange(12.0).reshape(6, 2)
    idx = torch.tensor([[5, 0], [1, 1]])
    out = gather_rows(table, idx)
    assert out.shape == (2, 2, 2) and out[0, 0].tolist() == [10.0, 11.0]
