"""The FP16 pass: kept nodes compute in FP32, the rest in FP16, interface dtypes from the spec."""

import numpy as np
import onnx
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper

from sparc.export.precision import (
    activation_matmuls,
    always_fp32,
    candidate_groups,
    convert_to_fp16,
    forward_taint,
    range_guard,
)
from sparc.spec import GraphSpec, TensorSpec


def _toy() -> onnx.ModelProto:
    """feat (feature) @ W -> relu -> + (radar_points (geometry) * 2) -> out ; where(mask, out, BIG)."""
    w = numpy_helper.from_array(np.random.default_rng(0).normal(size=(4, 4)).astype(np.float32), "W")
    two = numpy_helper.from_array(np.array(2.0, np.float32), "two")
    big = numpy_helper.from_array(np.array(1e10, np.float32), "big")
    nodes = [
        helper.make_node("MatMul", ["feat", "W"], ["h"], name="lin"),
        helper.make_node("Relu", ["h"], ["r"], name="relu"),
        helper.make_node("Mul", ["radar_points", "two"], ["p2"], name="scale_pos"),
        helper.make_node("Add", ["r", "p2"], ["out"], name="add"),
        helper.make_node("Where", ["mask", "p2", "big"], ["masked"], name="mask_far"),
        helper.make_node("ReduceMin", ["masked"], ["nearest"], name="nearest", keepdims=0),
    ]
    f = TensorProto.FLOAT
    graph = helper.make_graph(
        nodes,
        "toy",
        [
            helper.make_tensor_value_info("feat", f, [3, 4]),
            helper.make_tensor_value_info("radar_points", f, [3, 4]),
            helper.make_tensor_value_info("mask", TensorProto.BOOL, [3, 4]),
        ],
        [helper.make_tensor_value_info("out", f, [3, 4]), helper.make_tensor_value_info("nearest", f, [])],
        initializer=[w, two, big],
    )
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])


SPEC16 = GraphSpec(
    "toy",
    inputs=(
        TensorSpec("feat", (3, 4), "float16"),
        TensorSpec("radar_points", (3, 4), "float32"),
        TensorSpec("mask", (3, 4), "bool"),
    ),
    outputs=(TensorSpec("out", (3, 4), "float16"), TensorSpec("nearest", (), "float32")),
)


def _dtypes(model):
    inferred = onnx.shape_inference.infer_shapes(model)
    return {
        v.name: v.type.tensor_type.elem_type
        for v in (*inferred.graph.input, *inferred.graph.value_info, *inferred.graph.output)
    }


def _node(model, name):
    return next(n for n in model.graph.node if n.name == name)


def test_interface_dtypes_follow_the_fp16_spec():
    m = convert_to_fp16(_toy(), SPEC16, keep=set())
    onnx.checker.check_model(m, full_check=True)
    types = {v.name: v.type.tensor_type.elem_type for v in (*m.graph.input, *m.graph.output)}
    assert types == {
        "feat": TensorProto.FLOAT16,
        "radar_points": TensorProto.FLOAT,
        "mask": TensorProto.BOOL,
        "out": TensorProto.FLOAT16,
        "nearest": TensorProto.FLOAT,
    }


def test_kept_node_computes_in_fp32_and_others_in_fp16():
    m = convert_to_fp16(_toy(), SPEC16, keep={"scale_pos"})
    t = _dtypes(m)
    assert t[_node(m, "scale_pos").output[0]] == TensorProto.FLOAT
    assert t[_node(m, "lin").output[0]] == TensorProto.FLOAT16
    assert t[_node(m, "add").output[0]] == TensorProto.FLOAT16
    inits = {i.name: i.data_type for i in m.graph.initializer}
    assert inits["W"] == TensorProto.FLOAT16 and inits["two"] == TensorProto.FLOAT


def test_constant_outside_fp16_range_keeps_its_consumers_fp32():
    guard = range_guard(_toy())
    assert {"mask_far", "nearest"} <= set(guard) and "1e+10" in next(iter(guard.values()))
    m = convert_to_fp16(_toy(), SPEC16, keep=set())
    feeds = {
        "feat": np.ones((3, 4), np.float16),
        "radar_points": np.full((3, 4), 3.0, np.float32),
        "mask": np.zeros((3, 4), bool),
    }
    out = ort.InferenceSession(m.SerializeToString(), providers=["CPUExecutionProvider"]).run(None, feeds)
    assert out[1] == np.float32(1e10)  # not inf


def test_fp16_graph_matches_fp32_within_fp16_rounding():
    rng = np.random.default_rng(1)
    feeds = {
        "feat": rng.normal(size=(3, 4)).astype(np.float32),
        "radar_points": rng.normal(size=(3, 4)).astype(np.float32),
        "mask": rng.random((3, 4)) < 0.5,
    }
    ref = ort.InferenceSession(_toy().SerializeToString(), providers=["CPUExecutionProvider"]).run(
        None, feeds
    )
    m = convert_to_fp16(_toy(), SPEC16, keep=set())
    feeds16 = dict(feeds, feat=feeds["feat"].astype(np.float16))
    got = ort.InferenceSession(m.SerializeToString(), providers=["CPUExecutionProvider"]).run(None, feeds16)
    np.testing.assert_allclose(got[0].astype(np.float32), ref[0], rtol=5e-3, atol=5e-3)


def test_geometry_group_is_everything_downstream_of_geometric_inputs():
    assert candidate_groups(_toy(), SPEC16)["geometry"] == {"scale_pos", "add", "mask_far", "nearest"}


def test_taint_stops_at_learned_layers():
    assert forward_taint(_toy(), {"feat"}, stop_ops=set()) == {"lin"}


def test_scatter_with_reduction_stays_fp32_and_runs():
    """ORT CPU has no FP16 ScatterElements(reduction=add): such nodes are kept FP32 unmeasured."""
    f = TensorProto.FLOAT
    idx = numpy_helper.from_array(np.array([[0, 0, 1]], np.int64), "idx")
    nodes = [
        helper.make_node(
            "ScatterElements", ["x", "idx", "upd"], ["y"], name="scatter", axis=1, reduction="add"
        )
    ]
    graph = helper.make_graph(
        nodes,
        "s",
        [helper.make_tensor_value_info("x", f, [1, 3]), helper.make_tensor_value_info("upd", f, [1, 3])],
        [helper.make_tensor_value_info("y", f, [1, 3])],
        initializer=[idx],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    spec = GraphSpec(
        "s",
        inputs=(TensorSpec("x", (1, 3), "float16"), TensorSpec("upd", (1, 3), "float16")),
        outputs=(TensorSpec("y", (1, 3), "float16"),),
    )
    assert "reduction='add'" in always_fp32(model)["scatter"]
    m = convert_to_fp16(model, spec, keep=set())
    feeds = {"x": np.zeros((1, 3), np.float16), "upd": np.ones((1, 3), np.float16)}
    out = ort.InferenceSession(m.SerializeToString(), providers=["CPUExecutionProvider"]).run(None, feeds)[0]
    np.testing.assert_array_equal(out, np.array([[2, 1, 0]], np.float16))


def test_activation_matmuls_are_the_matmuls_without_a_constant_input():
    w = numpy_helper.from_array(np.ones((4, 4), np.float32), "w")
    nodes = [
        helper.make_node("MatMul", ["x", "w"], ["q"], name="weight"),
        helper.make_node(
            "Constant", [], ["c"], name="const", value=numpy_helper.from_array(np.eye(4, dtype=np.float32))
        ),
        helper.make_node("MatMul", ["q", "c"], ["k"], name="by_constant"),
        helper.make_node("MatMul", ["q", "k"], ["y"], name="attention"),
    ]
    io = [helper.make_tensor_value_info(n, TensorProto.FLOAT, [4, 4]) for n in ("x", "y")]
    model = helper.make_model(helper.make_graph(nodes, "g", io[:1], io[1:], [w]))
    assert activation_matmuls(model) == {"attention"}
