"""BatchNorm folded into the Conv before it (sparc.export.batchnorm): same function, one node fewer."""

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper, numpy_helper

from sparc.export.batchnorm import fold_batchnorm

C_IN, C_OUT = 3, 4


def _conv_bn(bias: bool = True, extra_reader: bool = False) -> onnx.ModelProto:
    """x (1, C_IN, 6, 6) -> Conv 3x3 -> BatchNormalization (trained-looking statistics) -> Relu."""
    rng = np.random.default_rng(0)
    arrays = {
        "conv.weight": rng.normal(size=(C_OUT, C_IN, 3, 3)),
        "conv.bias": rng.normal(size=C_OUT),
        "bn.gamma": rng.uniform(0.5, 2.0, C_OUT),
        "bn.beta": rng.normal(size=C_OUT),
        "bn.mean": rng.normal(size=C_OUT),
        "bn.var": rng.uniform(0.01, 9.0, C_OUT),
    }
    inits = [numpy_helper.from_array(a.astype(np.float32), n) for n, a in arrays.items()]
    conv_in = ["x", "conv.weight"] + (["conv.bias"] if bias else [])
    nodes = [
        helper.make_node("Conv", conv_in, ["c"], name="conv", pads=[1, 1, 1, 1]),
        helper.make_node(
            "BatchNormalization", ["c", "bn.gamma", "bn.beta", "bn.mean", "bn.var"], ["b"], name="bn"
        ),
        helper.make_node("Relu", ["b"], ["y"], name="relu"),
    ]
    outputs = [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, C_OUT, 6, 6])]
    if extra_reader:  # the pre-BN tensor is also a graph output: not foldable
        outputs.append(helper.make_tensor_value_info("c", TensorProto.FLOAT, [1, C_OUT, 6, 6]))
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, C_IN, 6, 6])
    graph = helper.make_graph(nodes, "g", [x], outputs, inits)
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])


def _run(model: onnx.ModelProto, x: np.ndarray) -> np.ndarray:
    s = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    return s.run(["y"], {"x": x})[0]


@pytest.mark.parametrize("bias", [True, False])
def test_folded_graph_computes_the_same_function(bias):
    model = _conv_bn(bias)
    folded, record = fold_batchnorm(model)
    x = np.random.default_rng(1).normal(size=(1, C_IN, 6, 6)).astype(np.float32)
    ref = _run(model, x)
    np.testing.assert_allclose(_run(folded, x), ref, rtol=1e-5, atol=1e-5 * np.abs(ref).max())
    assert [n.op_type for n in folded.graph.node] == ["Conv", "Relu"] and len(record) == 1


def test_folded_conv_keeps_its_name_and_weight_name():
    folded, record = fold_batchnorm(_conv_bn())
    conv = folded.graph.node[0]
    assert conv.name == "conv" and conv.input[1] == "conv.weight" and conv.output[0] == "b"
    assert record[0].pre_bn == "c" and record[0].batchnorm == "bn"
    assert not {"bn.gamma", "bn.mean", "conv.bias"} & {i.name for i in folded.graph.initializer}


def test_conv_output_read_elsewhere_is_not_folded():
    folded, record = fold_batchnorm(_conv_bn(extra_reader=True))
    assert record == [] and [n.op_type for n in folded.graph.node] == ["Conv", "BatchNormalization", "Relu"]
