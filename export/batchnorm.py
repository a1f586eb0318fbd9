"""BatchNorm folded into the Conv before it, in an ONNX graph: the INT8 pass quantises the folded Conv.

A camera graph exports every BatchNorm2d (eval mode) as its own BatchNormalization node after its
Conv. Left there, the QDQ pass quantises the Conv's output before the BatchNorm's per-channel affine
map: with trained statistics (running variances far from 1) the UINT8 grid of that pre-BN tensor is
badly matched to what the next layer reads. `fold_batchnorm` rewrites each Conv -> BatchNormalization
pair whose BatchNorm parameters are constants and whose Conv output feeds nothing else into one Conv
with

    W' = W * s[:, None, None, None],  b' = (b - mean) * s + beta,  s = gamma / sqrt(var + eps)

(computed in float64, stored as float32): the same function up to float rounding. The folded Conv
keeps the Conv's node name and weight initialiser name (`<module path>.weight`, what
sparc.export.qat maps a QAT checkpoint's scales by) and writes the BatchNorm's output tensor.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
import onnx
from onnx import numpy_helper

from sparc.export.prune import prune

DEFAULT_EPSILON = 1e-5  # the ONNX BatchNormalization default


@dataclass(frozen=True)
class Folded:
    """One Conv -> BatchNormalization pair folded into the Conv."""

    conv: str  # the Conv node's name (kept)
    batchnorm: str  # the removed BatchNormalization node's name
    pre_bn: str  # the Conv's former output tensor (gone from the graph)


def _attr(node: onnx.NodeProto, name: str, default):
    for a in node.attribute:
        if a.name == name:
            return onnx.helper.get_attribute_value(a)
    return default


def _pairs(model: onnx.ModelProto) -> list[tuple[onnx.NodeProto, onnx.NodeProto]]:
    """(Conv, BatchNormalization) pairs that can be folded: constant BN parameters and weights, a
    Conv output and weight read by that pair alone (not a graph output), the BN in inference mode with one output."""
    inits = {i.name for i in model.graph.initializer}
    readers = Counter(i for n in model.graph.node for i in n.input)
    outputs = {o.name for o in model.graph.output}
    producer = {o: n for n in model.graph.node for o in n.output}
    pairs = []
    for bn in model.graph.node:
        conv = producer.get(bn.input[0]) if bn.op_type == "BatchNormalization" else None
        if (
            conv is None
            or conv.op_type != "Conv"
            or not all(i in inits for i in (*bn.input[1:5], *conv.input[1:]))
            or readers[bn.input[0]] != 1
            or readers[conv.input[1]] != 1
            or bn.input[0] in outputs
            or len([o for o in bn.output if o]) != 1
            or _attr(bn, "training_mode", 0)
        ):
            continue
        pairs.append((conv, bn))
    return pairs


def _folded_params(w: np.ndarray, b: np.ndarray | None, bn: list[np.ndarray], eps: float):
    """(W', b') of a Conv weight (C_out, C_in/groups, kH, kW) and bias (C_out,) with BN folded in."""
    gamma, beta, mean, var = (np.asarray(a, np.float64) for a in bn)  # each (C_out,)
    s = gamma / np.sqrt(var + eps)  # (C_out,)
    w2 = w.astype(np.float64) * s.reshape(-1, *([1] * (w.ndim - 1)))  # (C_out, C_in/groups, kH, kW)
    b0 = np.zeros_like(mean) if b is None else b.astype(np.float64)
    return w2.astype(np.float32), ((b0 - mean) * s + beta).astype(np.float32)


def fold_batchnorm(model: onnx.ModelProto) -> tuple[onnx.ModelProto, list[Folded]]:
    """A copy of `model` with every foldable Conv -> BatchNormalization pair (`_pairs`) folded."""
    out = onnx.ModelProto()
    out.CopyFrom(model)
    inits = {i.name: i for i in out.graph.initializer}
    folded: list[Folded] = []
    for conv, bn in _pairs(out):
        w = numpy_helper.to_array(inits[conv.input[1]])
        b = numpy_helper.to_array(inits[conv.input[2]]) if len(conv.input) > 2 and conv.input[2] else None
        params = [numpy_helper.to_array(inits[n]) for n in bn.input[1:5]]
        w2, b2 = _folded_params(w, b, params, float(_attr(bn, "epsilon", DEFAULT_EPSILON)))
        inits[conv.input[1]].CopyFrom(numpy_helper.from_array(w2, conv.input[1]))
        bias = f"{conv.name}.folded_bias"
        out.graph.initializer.append(numpy_helper.from_array(b2, bias))
        folded.append(Folded(conv.name, bn.name, conv.output[0]))
        del conv.input[2:]
        conv.input.append(bias)
        conv.output[0] = bn.output[0]
    gone = {f.batchnorm for f in folded}
    keep = [n for n in out.graph.node if n.name not in gone]
    del out.graph.node[:]
    out.graph.node.extend(keep)
    prune(out)  # the BN parameters, the replaced biases, the pre-BN tensors
    return out, folded
