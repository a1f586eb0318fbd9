"""One-node models of the sparc ops, each with its model-local functions as the export writes it: what
the native kernels' tests and the sampling benchmark run."""

from __future__ import annotations

import onnx

from sparc.export.ops import DEFAULT_OPSET, DOMAIN, attach_functions


def grouped_bag_sum_model(
    rows: int,
    channels: int,
    bags: int,
    groups: int,
    samples: int,
    idx_type: int = onnx.TensorProto.INT64,
    opset: int = DEFAULT_OPSET,
) -> onnx.ModelProto:
    """One sparc::GroupedBagSum node with its model-local function body, as the export writes it (for
    the kernels' tests and benchmark): table (rows, channels) FP32, idx (bags, samples) of `idx_type`,
    weights (bags, groups, samples) FP32 -> out (bags, channels) FP32."""
    from onnx import helper

    node = helper.make_node("GroupedBagSum", ["table", "idx", "weights"], ["out"], domain=DOMAIN)
    graph = helper.make_graph(
        [node],
        "bag_sum",
        [
            helper.make_tensor_value_info("table", onnx.TensorProto.FLOAT, [rows, channels]),
            helper.make_tensor_value_info("idx", idx_type, [bags, samples]),
            helper.make_tensor_value_info("weights", onnx.TensorProto.FLOAT, [bags, groups, samples]),
        ],
        [helper.make_tensor_value_info("out", onnx.TensorProto.FLOAT, [bags, channels])],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])
    attach_functions(model)
    onnx.checker.check_model(model)
    return model


def bilinear_bag_sum_model(
    cams: int, height: int, width: int, channels: int, bags: int, groups: int, samples: int, offset: int = 0
) -> onnx.ModelProto:
    """One sparc::BilinearBagSum node with its model-local functions, as the export writes it (for the
    tests and benchmark): table (offset + cams*height*width, channels), uv (bags, samples, 2), view
    (bags, samples) int64, weights (bags, groups, samples) -> out (bags, channels), FP32."""
    from onnx import helper

    attrs = dict(offset=offset, height=height, width=width, cams=cams)
    node = helper.make_node(
        "BilinearBagSum", ["table", "uv", "view", "weights"], ["out"], domain=DOMAIN, **attrs
    )
    f32, i64 = onnx.TensorProto.FLOAT, onnx.TensorProto.INT64
    inputs = [
        helper.make_tensor_value_info("table", f32, [offset + cams * height * width, channels]),
        helper.make_tensor_value_info("uv", f32, [bags, samples, 2]),
        helper.make_tensor_value_info("view", i64, [bags, samples]),
        helper.make_tensor_value_info("weights", f32, [bags, groups, samples]),
    ]
    out = [helper.make_tensor_value_info("out", f32, [bags, channels])]
    model = helper.make_model(
        helper.make_graph([node], "bilinear_bag_sum", inputs, out),
        opset_imports=[helper.make_opsetid("", DEFAULT_OPSET)],
    )
    attach_functions(model)
    onnx.checker.check_model(model)
    return model


def neighbour_attention_model(
    queries: int, rows: int, channels: int, neighbours: int, heads: int
) -> onnx.ModelProto:
    """One sparc::NeighbourAttention node with its model-local function, as the export writes it (for the
    tests and benchmark): q (queries, channels), keys and vals (rows, channels) FP32, nbr_idx (queries,
    neighbours) int64, nbr_valid (queries, neighbours) bool -> out (queries, channels) FP32."""
    from onnx import helper

    node = helper.make_node(
        "NeighbourAttention",
        ["q", "keys", "vals", "nbr_idx", "nbr_valid"],
        ["out"],
        domain=DOMAIN,
        heads=heads,
    )
    f32 = onnx.TensorProto.FLOAT
    inputs = [
        helper.make_tensor_value_info("q", f32, [queries, channels]),
        helper.make_tensor_value_info("keys", f32, [rows, channels]),
        helper.make_tensor_value_info("vals", f32, [rows, channels]),
        helper.make_tensor_value_info("nbr_idx", onnx.TensorProto.INT64, [queries, neighbours]),
        helper.make_tensor_value_info("nbr_valid", onnx.TensorProto.BOOL, [queries, neighbours]),
    ]
    out = [helper.make_tensor_value_info("out", f32, [queries, channels])]
    model = helper.make_model(
        helper.make_graph([node], "neighbour_attention", inputs, out),
        opset_imports=[helper.make_opsetid("", DEFAULT_OPSET)],
    )
    attach_functions(model)
    onnx.checker.check_model(model)
    return model
