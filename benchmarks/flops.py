"""FLOPs and bytes moved per graph, counted from an ONNX file (static shapes).

A multiply-add counts as 2 FLOPs. Counted exactly: Conv, ConvTranspose, MatMul, Gemm, Einsum-free graphs.
Element-wise and reduction ops count one FLOP per output element (softmax / normalisation a few), which
is small beside the matrix products but keeps attention-heavy graphs honest. "Bytes moved" is the sum of
every node's input and output tensor sizes: an unfused upper bound of memory traffic, the number that
matters for the gather-bound stages. "Bytes min" is the traffic no implementation avoids: the graph's
inputs, outputs, initializers and Constant tensors, each once (the memory side of the floor, floor.py).

Model-local functions (the `sparc` custom-op fallbacks) are inlined before counting.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import onnx
from onnx import TensorProto, inliner

from sparc.runtime.engine.backends.openvino_precision import MIN_WEIGHT

ELEMENTWISE_FLOPS = {
    "Add": 1,
    "Sub": 1,
    "Mul": 1,
    "Div": 1,
    "Relu": 1,
    "Sigmoid": 4,
    "Tanh": 4,
    "Exp": 1,
    "Log": 1,
    "Sqrt": 1,
    "Pow": 1,
    "Erf": 4,
    "Gelu": 8,
    "Softmax": 5,
    "LayerNormalization": 8,
    "ReduceMean": 1,
    "ReduceSum": 1,
    "ReduceMax": 1,
    "Max": 1,
    "Min": 1,
    "Abs": 1,
    "Neg": 1,
    "Clip": 1,
    "Where": 1,
    "Sin": 4,
    "Cos": 4,
    "Atan": 4,
    "BatchNormalization": 2,
    "Reciprocal": 1,
}


@dataclass
class GraphCost:
    flops: int = 0
    bytes_moved: int = 0  # every node's inputs and outputs (unfused upper bound)
    bytes_min: int = 0  # graph inputs, outputs, initializers and constants, each once (lower bound)
    by_op: dict[str, int] = field(default_factory=dict)  # FLOPs per op type
    # MatMul/Gemm FLOPs on a constant weight of >= openvino_precision.MIN_WEIGHT values: the part OpenVINO
    # bf16 runs in bf16 in a WEIGHT_GEMMS_ONLY graph (the rest runs f32)
    weight_gemm_flops: int = 0

    def add(self, op: str, flops: int, nbytes: int) -> None:
        self.flops += flops
        self.bytes_moved += nbytes
        if flops:
            self.by_op[op] = self.by_op.get(op, 0) + flops


def _shapes(model: onnx.ModelProto) -> dict[str, tuple[list[int], int]]:
    """name -> (shape, element size in bytes) for every tensor with a known static shape."""
    info = {}
    g = model.graph
    for vi in list(g.input) + list(g.output) + list(g.value_info):
        tt = vi.type.tensor_type
        if not tt.HasField("shape"):
            continue
        dims = [d.dim_value if d.HasField("dim_value") else -1 for d in tt.shape.dim]
        if all(d >= 0 for d in dims):
            info[vi.name] = (dims, _itemsize(tt.elem_type))
    for init in g.initializer:
        info[init.name] = (list(init.dims), _itemsize(init.data_type))
    return info


def _itemsize(elem_type: int) -> int:
    try:
        return np.dtype(onnx.helper.tensor_dtype_to_np_dtype(elem_type)).itemsize
    except (KeyError, TypeError):
        return 4 if elem_type != TensorProto.UNDEFINED else 0


def _numel(shape: list[int]) -> int:
    return int(np.prod(shape)) if shape else 1


def _node_flops(node: onnx.NodeProto, shp: dict) -> int:
    ins = [shp.get(n, (None, 0))[0] for n in node.input]
    outs = [shp.get(n, (None, 0))[0] for n in node.output]
    if node.op_type == "Conv" and ins[1] is not None and outs[0] is not None:
        w = ins[1]  # (C_out, C_in / groups, kh, kw)
        return 2 * _numel(outs[0]) * _numel(w[1:])
    if node.op_type == "ConvTranspose" and ins[1] is not None and ins[0] is not None:
        w = ins[1]  # (C_in, C_out / groups, kh, kw)
        return 2 * _numel(ins[0]) * _numel(w[1:])
    if node.op_type == "MatMul" and ins[0] is not None and ins[1] is not None and outs[0] is not None:
        k = ins[0][-1]
        return 2 * _numel(outs[0]) * k
    if node.op_type == "Gemm" and ins[0] is not None and outs[0] is not None:
        trans_a = next((a.i for a in node.attribute if a.name == "transA"), 0)
        k = ins[0][0] if trans_a else ins[0][-1]
        return 2 * _numel(outs[0]) * k
    if node.op_type in ELEMENTWISE_FLOPS and outs and outs[0] is not None:
        return ELEMENTWISE_FLOPS[node.op_type] * _numel(outs[0])
    return 0


def compulsory_bytes(model: onnx.ModelProto, shp: dict) -> int:
    """Bytes of the graph's inputs, outputs, initializers and Constant outputs, each counted once."""
    g = model.graph
    names = {v.name for v in list(g.input) + list(g.output)} | {i.name for i in g.initializer}
    names |= {o for n in g.node if n.op_type == "Constant" for o in n.output}
    return sum(_numel(shp[n][0]) * shp[n][1] for n in names if n in shp)


def count(model: onnx.ModelProto | str) -> GraphCost:
    """FLOPs and bytes moved of a whole graph."""
    if not isinstance(model, onnx.ModelProto):
        model = onnx.load(str(model))
    if model.functions:
        model = inliner.inline_local_functions(model)
    model = onnx.shape_inference.infer_shapes(model, data_prop=True)
    shp = _shapes(model)
    cost = GraphCost(bytes_min=compulsory_bytes(model, shp))
    weights = {i.name: _numel(list(i.dims)) for i in model.graph.initializer}
    for node in model.graph.node:
        nbytes = sum(_numel(shp[n][0]) * shp[n][1] for n in list(node.input) + list(node.output) if n in shp)
        node_flops = _node_flops(node, shp)
        cost.add(node.op_type, node_flops, nbytes)
        if node.op_type in ("MatMul", "Gemm") and weights.get(node.input[1], 0) >= MIN_WEIGHT:
            cost.weight_gemm_flops += node_flops
    return cost
