"""The one-node models of the sparc ops (what the kernels' tests and the sampling benchmark run) give
the torch reference on ONNX Runtime, through their function bodies."""

import numpy as np
import onnxruntime as ort
import torch

import sparc.ops as sops
from sparc.export import op_models


def _ort(model):
    return ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])


def test_the_one_node_bag_sum_model_gives_the_torch_reference():
    rng = np.random.default_rng(0)
    table = rng.normal(size=(9, 8)).astype(np.float32)  # 2 groups of 4 channels
    idx, weights = rng.integers(0, 9, (3, 5)), rng.random((3, 2, 5)).astype(np.float32)
    model = op_models.grouped_bag_sum_model(rows=9, channels=8, bags=3, groups=2, samples=5)
    got = _ort(model).run(None, {"table": table, "idx": idx, "weights": weights})[0]
    with torch.no_grad():
        want = sops.grouped_bag_sum(*(torch.from_numpy(a) for a in (table, idx, weights)))
    np.testing.assert_allclose(got, want.numpy(), rtol=1e-5, atol=1e-6)


def test_the_one_node_neighbour_attention_model_gives_the_torch_reference():
    rng = np.random.default_rng(1)
    feeds = {
        "q": rng.normal(size=(7, 12)).astype(np.float32),  # 3 heads of 4 channels
        "keys": rng.normal(size=(10, 12)).astype(np.float32),
        "vals": rng.normal(size=(10, 12)).astype(np.float32),
        "nbr_idx": rng.integers(0, 10, (7, 5)),
        "nbr_valid": rng.random((7, 5)) < 0.7,
    }
    feeds["nbr_valid"][2] = False  # a query without a valid neighbour: 0
    got = _ort(op_models.neighbour_attention_model(7, 10, 12, 5, 3)).run(None, feeds)[0]
    with torch.no_grad():
        want = sops.neighbour_attention(*(torch.from_numpy(a) for a in feeds.values()), 3)
    np.testing.assert_allclose(got, want.numpy(), rtol=1e-5, atol=1e-6)
    assert not got[2].any()


def test_the_one_node_knn_model_gives_the_torch_reference():
    rng = np.random.default_rng(2)
    feeds = {
        "query": rng.normal(size=(6, 3)).astype(np.float32),
        "keys": rng.normal(size=(11, 3)).astype(np.float32),
        "key_valid": rng.random(11) < 0.5,
    }
    idx, valid = _ort(op_models.knn_model(6, 11, 7)).run(None, feeds)
    with torch.no_grad():
        want_idx, want_valid = sops.knn(*(torch.from_numpy(a) for a in feeds.values()), 7)
    np.testing.assert_array_equal(idx, want_idx.numpy())
    np.testing.assert_array_equal(valid, want_valid.numpy())


def test_the_one_node_column_topk_model_gives_the_torch_reference():
    rng = np.random.default_rng(3)
    feeds = {
        "u": rng.uniform(0, 20, (2, 15)).astype(np.float32),
        "valid": rng.random((2, 15)) < 0.6,
        "centers": np.arange(0.5, 20, 4, dtype=np.float32),
    }
    idx, valid = _ort(op_models.column_topk_model(2, 15, 5, 4)).run(None, feeds)
    with torch.no_grad():
        want_idx, want_valid = sops.column_topk(*(torch.from_numpy(a) for a in feeds.values()), 4)
    np.testing.assert_array_equal(idx, want_idx.numpy())
    np.testing.assert_array_equal(valid, want_valid.numpy())
