"""sparc.export.prune: what no node reads any more goes; everything read stays."""

import numpy as np
from onnx import TensorProto, helper, numpy_helper

from sparc.export.prune import prune


def _graph():
    scale = numpy_helper.from_array(np.float32(0.1), "scale")
    unused = numpy_helper.from_array(np.zeros(3, np.float32), "unused")
    nodes = [
        helper.make_node("QuantizeLinear", ["x", "scale"], ["xq"], name="q"),
        helper.make_node("DequantizeLinear", ["xq", "scale"], ["xdq"], name="dq"),  # read by nothing
        helper.make_node("Relu", ["x"], ["y"], name="relu"),
    ]
    graph = helper.make_graph(
        nodes,
        "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [3])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [3])],
        [scale, unused],
        value_info=[helper.make_tensor_value_info("gone", TensorProto.FLOAT, [3])],
    )
    return helper.make_model(graph)


def test_unread_dequantize_then_its_quantize_are_removed():
    model = _graph()
    prune(model, ("DequantizeLinear", "QuantizeLinear"))
    assert [n.name for n in model.graph.node] == ["relu"]


def test_initialisers_only_the_removed_nodes_read_are_removed():
    model = _graph()
    prune(model, ("DequantizeLinear", "QuantizeLinear"))
    assert [i.name for i in model.graph.initializer] == []


def test_without_dead_ops_only_unread_initialisers_and_unwritten_infos_go():
    model = _graph()
    prune(model)
    assert [n.name for n in model.graph.node] == ["q", "dq", "relu"]
    assert [i.name for i in model.graph.initializer] == ["scale"]
    assert list(model.graph.value_info) == []
