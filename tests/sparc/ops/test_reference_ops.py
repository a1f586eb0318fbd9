"""The reference ops against brute-force numpy loops."""

import numpy as np
import torch

from sparc.ops import column_topk, gather_rows, grouped_bag_sum, knn, topk_gather
from sparc.ops.topk import ordered_topk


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


def _stable_first(x: np.ndarray, k: int, largest: bool) -> np.ndarray:
    """Brute force of the tie rule: a stable sort along the last axis (equal values keep index order)."""
    return np.argsort(-x if largest else x, axis=-1, kind="stable")[..., :k]


def _tied(shape, levels: int, seed: int) -> torch.Tensor:
    """Values from a few levels only: ties inside the k selected and at the k-th place in most rows."""
    rng = np.random.default_rng(seed)
    return torch.from_numpy(rng.integers(0, levels, shape).astype(np.float32))


def test_ordered_topk_breaks_ties_toward_the_lower_index():
    x = _tied((64, 200), 7, 0)
    for largest in (False, True):
        _, idx = ordered_topk(x, 12, dim=1, largest=largest)
        np.testing.assert_array_equal(idx.numpy(), _stable_first(x.numpy(), 12, largest))


def test_ordered_topk_values_and_layout_match_torch_topk_along_any_dim():
    x = _tied((5, 300, 3), 9, 1)
    values, idx = ordered_topk(x, 10, dim=1, largest=False)
    assert torch.equal(values, torch.topk(x, 10, dim=1, largest=False).values)
    assert torch.equal(torch.gather(x, 1, idx), values)
    np.testing.assert_array_equal(
        idx.numpy(), np.moveaxis(_stable_first(np.moveaxis(x.numpy(), 1, -1), 10, False), -1, 1)
    )


def test_knn_ties_keep_the_lower_key_index():
    keys = torch.from_numpy(
        np.stack(np.meshgrid(*[np.arange(4.0)] * 3), -1).reshape(-1, 3).astype(np.float32)
    )
    q = keys[:10] + 0.5  # grid cell centres: 8 keys at exactly the same distance
    idx, _ = knn(q, keys, torch.ones(64, dtype=torch.bool), 6)
    d = ((q[:, None] - keys[None]) ** 2).sum(-1).numpy()
    np.testing.assert_array_equal(idx.numpy(), _stable_first(d, 6, False))


def test_column_topk_ties_keep_the_lower_point_index():
    centers = torch.arange(10, dtype=torch.float32) * 10 + 5
    # every point 0, 5, 10, ... px from a column centre
    u = torch.from_numpy(np.random.default_rng(2).integers(0, 21, (2, 60)).astype(np.float32) * 5)
    idx, _ = column_topk(u, torch.ones(2, 60, dtype=torch.bool), centers, 4)
    d = (u[:, None, :] - centers[None, :, None]).abs().numpy()
    np.testing.assert_array_equal(idx.numpy(), _stable_first(d, 4, False))


def test_topk_gather_ties_keep_the_lower_score_index():
    scores = _tied((300,), 5, 3)
    _, idx, _ = topk_gather(scores, torch.zeros(100, 1), 40, row_divisor=3)
    np.testing.assert_array_equal(idx.numpy(), _stable_first(scores.numpy(), 40, True))


def test_ordered_topk_of_the_whole_dim_is_a_stable_sort():
    x = _tied((8, 30), 4, 4)
    _, idx = ordered_topk(x, 30, dim=1, largest=True)
    np.testing.assert_array_equal(idx.numpy(), _stable_first(x.numpy(), 30, True))


def test_ordered_topk_under_torch_compile_selects_what_eager_selects(monkeypatch):
    x = _tied((5, 300, 3), 9, 1)
    eager = ordered_topk(x, 10, dim=1, largest=True)
    monkeypatch.setattr(torch.compiler, "is_compiling", lambda: True)
    compiled = ordered_topk(x, 10, dim=1, largest=True)
    assert torch.equal(compiled[0], eager[0]) and torch.equal(compiled[1], eager[1])


def _bag_case(seed: int, rows=30, channels=16, bags=7, groups=4, samples=9):
    g = torch.Generator().manual_seed(seed)
    table = torch.randn(rows, channels, generator=g)
    idx = torch.randint(0, rows, (bags, samples), generator=g)
    return table, idx, torch.rand(bags, groups, samples, generator=g)


def test_grouped_bag_sum_sums_each_groups_channels_of_the_selected_rows():
    table, idx, w = _bag_case(0)
    b, g, s = w.shape
    d = table.shape[1] // g
    want = np.zeros((b, table.shape[1]))
    for q in range(b):
        for grp in range(g):
            for k in range(s):
                want[q, grp * d : (grp + 1) * d] += (
                    float(w[q, grp, k]) * table[idx[q, k], grp * d : (grp + 1) * d].numpy()
                )
    with torch.no_grad():
        got = grouped_bag_sum(table, idx, w)
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-5, atol=1e-5)


def test_grouped_bag_sum_training_path_computes_what_the_inference_path_does():
    table, idx, w = _bag_case(1)
    with torch.no_grad():
        fast = grouped_bag_sum(table, idx, w)  # embedding_bag
    slow = grouped_bag_sum(table.requires_grad_(), idx, w)  # gather + matmul
    assert slow.requires_grad
    torch.testing.assert_close(slow.detach(), fast, rtol=1e-5, atol=1e-5)


def test_grouped_bag_sum_gradients_match_finite_differences():
    table, idx, w = _bag_case(2, rows=8, channels=4, bags=3, groups=2, samples=5)
    t, ww = table.double().requires_grad_(), w.double().requires_grad_()
    assert torch.autograd.gradcheck(lambda a, b: grouped_bag_sum(a, idx, b), (t, ww))


def test_grouped_bag_sum_keeps_the_tables_dtype():
    table, idx, w = _bag_case(3)
    with torch.no_grad():
        out = grouped_bag_sum(table.bfloat16(), idx, w)
    assert out.dtype == torch.bfloat16
