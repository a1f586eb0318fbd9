"""The FP16 pass's choice of FP32 nodes: made against the verdict it is given (the FP16 chain's)."""

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from sparc.export.fp16 import Measurement, choose_fp32_nodes, trial_runner
from sparc.spec import GRAPH_NAMES, GraphSpec, TensorSpec


def _toy() -> onnx.ModelProto:
    """feat @ W -> relu -> + radar_points * two -> out (radar_points: a geometry input)."""
    w = numpy_helper.from_array(np.random.default_rng(0).normal(size=(4, 4)).astype(np.float32), "W")
    two = numpy_helper.from_array(np.array(2.0, np.float32), "two")
    nodes = [
        helper.make_node("MatMul", ["feat", "W"], ["h"], name="lin"),
        helper.make_node("Relu", ["h"], ["r"], name="relu"),
        helper.make_node("Mul", ["radar_points", "two"], ["p2"], name="scale_pos"),
        helper.make_node("Add", ["r", "p2"], ["out"], name="add"),
    ]
    f = TensorProto.FLOAT
    graph = helper.make_graph(
        nodes,
        "toy",
        [
            helper.make_tensor_value_info("feat", f, [3, 4]),
            helper.make_tensor_value_info("radar_points", f, [3, 4]),
        ],
        [helper.make_tensor_value_info("out", f, [3, 4])],
        initializer=[w, two],
    )
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])


def _spec(dtype: str) -> GraphSpec:
    return GraphSpec(
        "toy",
        inputs=(TensorSpec("feat", (3, 4), dtype), TensorSpec("radar_points", (3, 4), "float32")),
        outputs=(TensorSpec("out", (3, 4), dtype),),
    )


def _scale_in_fp16(m16: onnx.ModelProto) -> bool:
    return next(i for i in m16.graph.initializer if i.name == "two").data_type == TensorProto.FLOAT16


def test_nodes_stay_fp32_where_the_given_verdict_fails_in_fp16():
    def judge(m16):  # the chain's verdict: fails when the position scaling computes in FP16
        return Measurement(2.0, "detections off") if _scale_in_fp16(m16) else Measurement(0.5, "fine")

    keep, decisions = choose_fp32_nodes(
        _toy(), "toy", _spec("float32"), _spec("float16"), [], lambda m: None, judge
    )
    assert "scale_pos" in keep and "detections off" in keep["scale_pos"]
    assert any(d.get("decision") == "fp32" for d in decisions)


def test_every_group_goes_fp16_when_the_given_verdict_passes():
    keep, decisions = choose_fp32_nodes(
        _toy(),
        "toy",
        _spec("float32"),
        _spec("float16"),
        [],
        lambda m: None,
        lambda m16: Measurement(0.1, "ok"),
    )
    assert keep == {} and all(d.get("decision", "fp16") == "fp16" for d in decisions)


def _views_graph(mix: bool) -> onnx.ModelProto:
    """images (3 views, 2, 5, 5) -> feats: a 3x3 Conv, or (mix) each view minus the mean of all views."""
    f = TensorProto.FLOAT
    if mix:
        axes = numpy_helper.from_array(np.array([0], np.int64), "axes")
        nodes = [
            helper.make_node("ReduceMean", ["images", "axes"], ["mean"], keepdims=1),
            helper.make_node("Sub", ["images", "mean"], ["feats"]),
        ]
        inits, out_shape = [axes], [3, 2, 5, 5]
    else:
        w = np.random.default_rng(1).normal(size=(4, 2, 3, 3)).astype(np.float32)
        nodes = [helper.make_node("Conv", ["images", "W"], ["feats"], pads=[1, 1, 1, 1])]
        inits, out_shape = [numpy_helper.from_array(w, "W")], [3, 4, 5, 5]
    graph = helper.make_graph(
        nodes,
        "views",
        [helper.make_tensor_value_info("images", f, [3, 2, 5, 5])],
        [helper.make_tensor_value_info("feats", f, out_shape)],
        initializer=inits,
    )
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])


def _images() -> dict[str, np.ndarray]:
    return {"images": np.random.default_rng(2).normal(size=(3, 2, 5, 5)).astype(np.float32)}


def test_a_per_view_graph_runs_one_view_at_a_time():
    feats = trial_runner(GRAPH_NAMES[0], _views_graph(mix=True))(_images())["feats"]
    assert feats.shape == (3, 2, 5, 5) and np.abs(feats).max() == 0.0  # each view is its own mean


def test_per_view_outputs_match_the_whole_batch():
    whole = trial_runner(GRAPH_NAMES[1], _views_graph(mix=False))(_images())["feats"]
    per_view = trial_runner(GRAPH_NAMES[0], _views_graph(mix=False))(_images())["feats"]
    np.testing.assert_allclose(per_view, whole, rtol=1e-6, atol=1e-6)


def test_graphs_whose_views_may_mix_run_whole():
    feats = trial_runner(GRAPH_NAMES[1], _views_graph(mix=True))(_images())["feats"]
    x = _images()["images"]
    np.testing.assert_allclose(feats, x - x.mean(0, keepdims=True), atol=1e-6)


def test_a_per_view_candidate_is_left_as_it_was():
    model = _views_graph(mix=False)
    model.graph.value_info.append(helper.make_tensor_value_info("feats", TensorProto.FLOAT, [3, 4, 5, 5]))
    before = model.SerializeToString()
    trial_runner(GRAPH_NAMES[0], model)
    assert model.SerializeToString() == before
