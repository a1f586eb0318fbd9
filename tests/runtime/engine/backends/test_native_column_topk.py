"""The native OpenVINO ColumnTopK kernel equals the op's ONNX function body (run by ONNX Runtime): on
random points, on points at equal distances from a column centre (the lower index first), with fewer
valid points than k, and on every ColumnTopK node's own inputs of a stored frame. Skipped with the
reason when this machine cannot build the kernel."""

from __future__ import annotations

import numpy as np
import pytest

from tests.runtime.engine.backends.native_cases import native_outputs, node_inputs, run_body_outputs

openvino = pytest.importorskip("openvino", reason="the openvino extra is not installed")
onnxruntime = pytest.importorskip("onnxruntime")

VIEWS, POINTS, COLUMNS, K = 3, 50, 7, 5


def _native(native_library, model):
    return native_outputs(native_library, model, "ColumnTopK")


def _body(model, feeds):
    return run_body_outputs(model, feeds)


def _model(views=VIEWS, points=POINTS, columns=COLUMNS, k=K):
    from sparc.export.op_models import column_topk_model

    return column_topk_model(views, points, columns, k)


def _feeds(rng, u):
    return {
        "u": u.astype(np.float32),
        "valid": rng.random(u.shape) < 0.8,
        "centers": np.linspace(0.5, 60.5, COLUMNS).astype(np.float32),
    }


def _check(native_library, feeds, model=None):
    model = model or _model()
    got, want = _native(native_library, model)(feeds), _body(model, feeds)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    return got


def test_kernel_equals_the_onnx_body_on_random_points(native_library):
    rng = np.random.default_rng(0)
    _check(native_library, _feeds(rng, rng.uniform(0, 64, (VIEWS, POINTS))))


def test_equal_distances_put_the_lower_index_first(native_library):
    rng = np.random.default_rng(1)
    feeds = _feeds(rng, rng.integers(0, 64, (VIEWS, POINTS)) + 0.0)  # integers half a pixel either side
    idx, valid = _check(native_library, feeds)
    dist = np.abs(feeds["u"][:, None, :] - feeds["centers"][None, :, None])  # (N, W, P)
    chosen = np.take_along_axis(dist, idx, axis=-1)[valid]  # (selected,)
    assert len(np.unique(chosen)) < len(chosen) / 2  # ties were decided


def test_fewer_valid_points_than_k_fill_with_invalid_points_in_index_order(native_library):
    rng = np.random.default_rng(2)
    feeds = _feeds(rng, rng.uniform(0, 64, (VIEWS, POINTS)))
    feeds["valid"][:] = False
    feeds["valid"][:, [11, 40]] = True
    idx, valid = _check(native_library, feeds)
    assert valid[..., :2].all() and not valid[..., 2:].any()
    assert (idx[..., 2:] == [0, 1, 2]).all()


def test_kernel_equals_the_onnx_body_on_a_stored_frames_decoder_inputs(native_library, tiny_export):
    import onnx
    from onnx import TensorProto

    from sparc.runtime.engine.manifest import Manifest

    manifest = Manifest.load(tiny_export)
    decoder = onnx.load(str(manifest.graph_path("fusion_decoder", "fp32")))
    types = (TensorProto.FLOAT, TensorProto.BOOL, TensorProto.FLOAT)
    nodes = node_inputs(decoder, manifest.check_data("fusion_decoder")[0], "ColumnTopK", types)
    assert nodes, "the decoder has no ColumnTopK node: export with --ops custom"
    for attrs, values in nodes:
        feeds = dict(zip(("u", "valid", "centers"), values))
        (views, points), columns = feeds["u"].shape, len(feeds["centers"])
        _check(native_library, feeds, _model(views, points, columns, attrs["k"]))
