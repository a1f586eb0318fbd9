"""SavedGraphs: graphs read back from their files on each lookup."""

from __future__ import annotations

import onnx
from onnx import TensorProto, helper

from sparc.export.saved_graphs import SavedGraphs


def _graph(op: str) -> onnx.ModelProto:
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [2])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, [2])
    return helper.make_model(helper.make_graph([helper.make_node(op, ["x"], ["y"])], "g", [x], [y]))


def test_a_lookup_reads_the_file_as_it_is_now(tmp_path):
    path = tmp_path / "camera_backbone.onnx"
    onnx.save(_graph("Relu"), str(path))
    graphs = SavedGraphs({"camera_backbone": path})
    first = graphs["camera_backbone"]
    onnx.save(_graph("Sigmoid"), str(path))
    assert first.graph.node[0].op_type == "Relu"
    assert graphs["camera_backbone"].graph.node[0].op_type == "Sigmoid"


def test_it_lists_its_graphs_in_the_order_given(tmp_path):
    paths = {g: tmp_path / f"{g}.onnx" for g in ("radar_encoder", "fusion_decoder")}
    graphs = SavedGraphs(paths)
    assert list(graphs) == ["radar_encoder", "fusion_decoder"] and len(graphs) == 2
