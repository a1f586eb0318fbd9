"""The native OpenVINO KNN kernel equals the op's ONNX function body (run by ONNX Runtime): on random
points, on points with many equal distances (ONNX TopK's tie rule: the lower index first), with fewer
valid keys than k; it gives the torch reference's neighbours in its order on a dense cloud and on every
KNN node's own inputs of a stored frame (near-ties follow the reference's rounding); it rejects k above
the key count. Skipped with the reason when this machine cannot build the kernel."""

from __future__ import annotations

import numpy as np
import pytest

from tests.runtime.engine.backends.native_cases import native_outputs, node_inputs, run_body_outputs

openvino = pytest.importorskip("openvino", reason="the openvino extra is not installed")
onnxruntime = pytest.importorskip("onnxruntime")

QUERIES, KEYS, K = 13, 40, 6


def _native(native_library, model):
    return native_outputs(native_library, model, "KNN")


def _body(model, feeds):
    return run_body_outputs(model, feeds)


def _model(queries=QUERIES, keys=KEYS, k=K):
    from sparc.export.op_models import knn_model

    return knn_model(queries, keys, k)


def _feeds(rng, queries=QUERIES, keys=KEYS, valid_share=0.8):
    return {
        "query": rng.normal(scale=10.0, size=(queries, 3)).astype(np.float32),
        "keys": rng.normal(scale=10.0, size=(keys, 3)).astype(np.float32),
        "key_valid": rng.random(keys) < valid_share,
    }


def test_kernel_equals_the_onnx_body_on_random_points(native_library):
    model, feeds = _model(), _feeds(np.random.default_rng(0))
    got, want = _native(native_library, model)(feeds), _body(model, feeds)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])


def _reference(feeds, k):
    import torch

    from sparc.ops.knn import knn

    with torch.no_grad():
        idx, valid = knn(*(torch.from_numpy(feeds[n]) for n in ("query", "keys", "key_valid")), k)
    return idx.numpy(), valid.numpy()


def test_a_dense_cloud_gets_the_torch_references_neighbours_in_its_order(native_library):
    rng = np.random.default_rng(5)  # the radar encoder's search: a cloud against itself
    points = rng.normal(scale=3.0, size=(2048, 3)).astype(np.float32)
    feeds = {"query": points, "keys": points, "key_valid": rng.random(2048) < 0.4}
    got = _native(native_library, _model(2048, 2048, 16))(feeds)
    want = _reference(feeds, 16)
    np.testing.assert_array_equal(got[0], want[0])  # near-ties ordered as the reference rounds them
    np.testing.assert_array_equal(got[1], want[1])


def test_equal_distances_put_the_lower_index_first(native_library):
    rng = np.random.default_rng(1)
    feeds = {  # small integer coordinates: exact squared distances, many of them equal
        "query": rng.integers(-2, 3, (QUERIES, 3)).astype(np.float32),
        "keys": rng.integers(-2, 3, (KEYS, 3)).astype(np.float32),
        "key_valid": rng.random(KEYS) < 0.9,
    }
    model = _model()
    got, want = _native(native_library, model)(feeds), _body(model, feeds)
    np.testing.assert_array_equal(got[0], want[0])
    d2 = ((feeds["query"][:, None] - feeds["keys"][None]) ** 2).sum(-1)  # (Q, K), exact
    assert any(len(set(row)) < K for row in np.take_along_axis(d2, got[0], 1))  # ties were decided


def test_fewer_valid_keys_than_k_fill_with_invalid_keys_in_index_order(native_library):
    model, feeds = _model(), _feeds(np.random.default_rng(2))
    feeds["key_valid"][:] = False
    feeds["key_valid"][[7, 30]] = True
    idx, valid = _native(native_library, model)(feeds)
    assert valid[:, :2].all() and not valid[:, 2:].any()
    assert (np.sort(idx[:, :2], axis=1) == [7, 30]).all()
    assert (idx[:, 2:] == [0, 1, 2, 3]).all()  # the invalid keys, lower index first
    np.testing.assert_array_equal(idx, _body(model, feeds)[0])


def test_k_above_the_key_count_is_refused(native_library):
    core = openvino.Core()
    core.add_extension(str(native_library))
    with pytest.raises(RuntimeError, match="wants k <= K keys"):
        core.read_model(_model(keys=4, k=5).SerializeToString())


@pytest.mark.parametrize("graph", ["radar_encoder", "fusion_decoder"])
def test_kernel_equals_the_onnx_body_on_a_stored_frames_inputs(native_library, tiny_export, graph):
    import onnx
    from onnx import TensorProto

    from sparc.runtime.engine.manifest import Manifest

    manifest = Manifest.load(tiny_export)
    proto = onnx.load(str(manifest.graph_path(graph, "fp32")))
    types = (TensorProto.FLOAT, TensorProto.FLOAT, TensorProto.BOOL)
    nodes = node_inputs(proto, manifest.check_data(graph)[0], "KNN", types)
    assert nodes, f"the {graph} has no KNN node: export with --ops custom"
    for attrs, values in nodes:
        feeds = dict(zip(("query", "keys", "key_valid"), values))
        model = _model(len(feeds["query"]), len(feeds["keys"]), attrs["k"])
        got, want = _native(native_library, model)(feeds), _reference(feeds, attrs["k"])
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
