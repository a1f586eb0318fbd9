"""One graph on OpenVINO in each precision form, interleaved: a row per form, diffs against f32."""

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from sparc.benchmarks.openvino_precisions import FORMS, measure

pytest.importorskip("openvino", reason="the openvino extra is not installed")


def _model(path):
    """x [16, 64] @ w [64, 128] -> Softmax: one weight GEMM (64 * 128 >= MIN_WEIGHT values)."""
    w = np.random.default_rng(0).standard_normal((64, 128)).astype(np.float32)
    nodes = [
        helper.make_node("MatMul", ["x", "w"], ["y"]),
        helper.make_node("Softmax", ["y"], ["scores"], axis=1),
    ]
    graph = helper.make_graph(
        nodes,
        "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [16, 64])],
        [helper.make_tensor_value_info("scores", TensorProto.FLOAT, [16, 128])],
        initializer=[helper.make_tensor("w", TensorProto.FLOAT, [64, 128], w.ravel())],
    )
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(path))
    return str(path)


@pytest.fixture(scope="module")
def rows(tmp_path_factory):
    x = np.random.default_rng(1).standard_normal((16, 64)).astype(np.float32)
    return measure(_model(tmp_path_factory.mktemp("ovp") / "m.onnx"), "fusion_decoder", {"x": x}, 2, 1)


def test_every_form_has_a_row_with_one_time_per_round(rows):
    assert [r.form for r in rows] == list(FORMS)
    assert all(len(r.ms) == 2 and min(r.ms) > 0 for r in rows)


def test_the_f32_row_is_the_reference_its_diff_is_zero(rows):
    assert rows[0].diff == {"scores": 0.0}
    assert all(set(r.diff) == {"scores"} and np.isfinite(r.diff["scores"]) for r in rows)
