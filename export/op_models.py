"""One-node models of the sparc ops, each with its model-local functions as the export writes it: what
the native kernels' tests and the sampling benchmark run."""

from __future__ import annotations

import onnx
from onnx import helper

from sparc.export.ops import DEFAULT_OPSET, DOMAIN, attach_functions

F32, I64, BOOL = onnx.TensorProto.FLOAT, onnx.TensorProto.INT64, onnx.TensorProto.BOOL


def one_node_model(
    op: str,
    inputs: list[tuple[str, int, list[int]]],
    out: list[int],
    opset: int = DEFAULT_OPSET,
    outputs: list[tuple[str, int, list[int]]] | None = None,
    **attrs,
) -> onnx.ModelProto:
    """A checked model of one sparc::`op` node with its functions: `inputs` (name, element type, shape)
    in the op's order, one FP32 output "out" of shape `out` (or `outputs`, (name, type, shape) each, for
    an op with several), the node's attributes."""
    outputs = outputs or [("out", F32, out)]
    node = helper.make_node(
        op, [name for name, _, _ in inputs], [name for name, _, _ in outputs], domain=DOMAIN, **attrs
    )
    graph = helper.make_graph(
        [node],
        op,
        [helper.make_tensor_value_info(name, t, shape) for name, t, shape in inputs],
        [helper.make_tensor_value_info(name, t, shape) for name, t, shape in outputs],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])
    attach_functions(model)
    onnx.checker.check_model(model)
    return model


def grouped_bag_sum_model(
    rows: int,
    channels: int,
    bags: int,
    groups: int,
    samples: int,
    idx_type: int = I64,
    opset: int = DEFAULT_OPSET,
) -> onnx.ModelProto:
    """sparc::GroupedBagSum: table (rows, channels) FP32, idx (bags, samples) of `idx_type`, weights
    (bags, groups, samples) FP32 -> out (bags, channels) FP32."""
    inputs = [
        ("table", F32, [rows, channels]),
        ("idx", idx_type, [bags, samples]),
        ("weights", F32, [bags, groups, samples]),
    ]
    return one_node_model("GroupedBagSum", inputs, [bags, channels], opset)


def bilinear_bag_sum_model(
    cams: int, height: int, width: int, channels: int, bags: int, groups: int, samples: int, offset: int = 0
) -> onnx.ModelProto:
    """sparc::BilinearBagSum: table (offset + cams*height*width, channels), uv (bags, samples, 2), view
    (bags, samples) int64, weights (bags, groups, samples) -> out (bags, channels), FP32."""
    inputs = [
        ("table", F32, [offset + cams * height * width, channels]),
        ("uv", F32, [bags, samples, 2]),
        ("view", I64, [bags, samples]),
        ("weights", F32, [bags, groups, samples]),
    ]
    attrs = dict(offset=offset, height=height, width=width, cams=cams)
    return one_node_model("BilinearBagSum", inputs, [bags, channels], **attrs)


def neighbour_attention_model(
    queries: int, rows: int, channels: int, neighbours: int, heads: int
) -> onnx.ModelProto:
    """sparc::NeighbourAttention: q (queries, channels), keys and vals (rows, channels) FP32, nbr_idx
    (queries, neighbours) int64, nbr_valid (queries, neighbours) bool -> out (queries, channels) FP32."""
    inputs = [
        ("q", F32, [queries, channels]),
        ("keys", F32, [rows, channels]),
        ("vals", F32, [rows, channels]),
        ("nbr_idx", I64, [queries, neighbours]),
        ("nbr_valid", BOOL, [queries, neighbours]),
    ]
    return one_node_model("NeighbourAttention", inputs, [queries, channels], heads=heads)


def knn_model(queries: int, keys: int, k: int) -> onnx.ModelProto:
    """sparc::KNN: query (queries, 3), keys (keys, 3) FP32, key_valid (keys,) bool -> idx (queries, k)
    int64, nbr_valid (queries, k) bool."""
    inputs = [("query", F32, [queries, 3]), ("keys", F32, [keys, 3]), ("key_valid", BOOL, [keys])]
    outputs = [("idx", I64, [queries, k]), ("nbr_valid", BOOL, [queries, k])]
    return one_node_model("KNN", inputs, [], outputs=outputs, k=k)


def column_topk_model(views: int, points: int, columns: int, k: int) -> onnx.ModelProto:
    """sparc::ColumnTopK: u (views, points) FP32, valid (views, points) bool, centers (columns,) FP32 ->
    idx (views, columns, k) int64, sel_valid (views, columns, k) bool."""
    inputs = [("u", F32, [views, points]), ("valid", BOOL, [views, points]), ("centers", F32, [columns])]
    outputs = [("idx", I64, [views, columns, k]), ("sel_valid", BOOL, [views, columns, k])]
    return one_node_model("ColumnTopK", inputs, [], outputs=outputs, k=k)
