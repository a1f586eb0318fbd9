"""The FLOP counter against hand counts."""

import numpy as np
from onnx import TensorProto, helper, numpy_helper

from sparc.benchmarks.flops import count


def _model(node, inputs, outputs, inits=()):
    graph = helper.make_graph([node], "g", inputs, outputs, initializer=list(inits))
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])


def test_single_convolution_matches_hand_count():
    w = numpy_helper.from_array(np.zeros((8, 4, 3, 3), np.float32), "w")
    node = helper.make_node("Conv", ["x", "w"], ["y"], pads=[1, 1, 1, 1], strides=[2, 2])
    m = _model(
        node,
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 4, 16, 16])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, None)],
        [w],
    )
    # output 1 x 8 x 8 x 8, each a 4*3*3 multiply-add
    assert count(m).flops == 2 * (8 * 8 * 8) * (4 * 3 * 3)


def test_single_matmul_matches_hand_count():
    node = helper.make_node("MatMul", ["a", "b"], ["c"])
    m = _model(
        node,
        [
            helper.make_tensor_value_info("a", TensorProto.FLOAT, [3, 5, 7]),
            helper.make_tensor_value_info("b", TensorProto.FLOAT, [7, 11]),
        ],
        [helper.make_tensor_value_info("c", TensorProto.FLOAT, None)],
    )
    cost = count(m)
    assert cost.flops == 2 * 3 * 5 * 7 * 11
    assert cost.bytes_moved == 4 * (3 * 5 * 7 + 7 * 11 + 3 * 5 * 11)


def test_compulsory_bytes_count_inputs_outputs_and_weights_once_not_intermediates():
    w = numpy_helper.from_array(np.zeros((7, 11), np.float32), "w")
    nodes = [helper.make_node("MatMul", ["a", "w"], ["t"]), helper.make_node("Relu", ["t"], ["c"])]
    graph = helper.make_graph(
        nodes,
        "g",
        [helper.make_tensor_value_info("a", TensorProto.FLOAT, [5, 7])],
        [helper.make_tensor_value_info("c", TensorProto.FLOAT, None)],
        initializer=[w],
    )
    cost = count(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)]))
    assert cost.bytes_min == 4 * (5 * 7 + 7 * 11 + 5 * 11)  # a, w, c; not the intermediate t
    assert cost.bytes_moved == 4 * (5 * 7 + 7 * 11 + 5 * 11 + 5 * 11 + 5 * 11)  # t written and read


def test_weight_gemm_flops_are_the_matmuls_on_a_large_constant_weight():
    w = numpy_helper.from_array(np.zeros((64, 128), np.float32), "w")  # 8192 >= MIN_WEIGHT values
    nodes = [helper.make_node("MatMul", ["x", "w"], ["q"]), helper.make_node("MatMul", ["q", "k"], ["y"])]
    graph = helper.make_graph(
        nodes,
        "g",
        [
            helper.make_tensor_value_info("x", TensorProto.FLOAT, [4, 64]),
            helper.make_tensor_value_info("k", TensorProto.FLOAT, [128, 4]),
        ],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, None)],
        initializer=[w],
    )
    cost = count(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)]))
    assert cost.weight_gemm_flops == 2 * 4 * 64 * 128
    assert cost.flops == cost.weight_gemm_flops + 2 * 4 * 128 * 4
