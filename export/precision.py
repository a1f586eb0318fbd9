"""FP16 graphs from FP32 graphs, keeping chosen nodes in FP32, and the candidate groups to keep.

`convert_to_fp16(model, spec16, keep)` rewrites an exported FP32 graph: float initializers and the
float arithmetic of every node not in `keep` become FP16, nodes in `keep` compute in FP32, and Casts
are inserted where a value crosses between the two; graph inputs and outputs get exactly the dtypes of
the FP16 spec (features FP16, geometry and state FP32). Nodes that consume a constant outside the FP16
range (e.g. the 1e10 "invalid distance") are always kept, together with the nodes that carry such a
value on (`range_guard`): in FP16 it would turn into inf and then NaN; so are nodes ONNX Runtime's
CPU provider has no FP16 kernel for (`fp16_unsupported`, e.g. ScatterElements with a reduction).

`candidate_groups(model, spec)` gives DESIGN's list of numerically sensitive parts as node sets:
geometry (every node downstream of a geometric graph input until a learned layer or a bounded
function), box decoding (the nodes between the last learned layers and the graph outputs), softmax,
LayerNorm statistics. sparc.export.fp16 measures which of them really must stay FP32.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from sparc.spec import GraphSpec

FLOAT, HALF = TensorProto.FLOAT, TensorProto.FLOAT16
FP16_MAX = 65504.0
_DTYPE = {"float32": FLOAT, "float16": HALF}
# Input slots whose type is fixed by the op, not by the node's precision.
_FIXED_SLOTS = {
    "Resize": {1, 2},
    "Cast": {0},
    "Shape": {0},
    "Size": {0},
    "ConstantOfShape": {0},
    "CastLike": {0},
}
# Ops whose float output dtype is set by an attribute or a fixed rule, not by their inputs.
_TYPED_OUTPUT_OPS = {
    "Cast",
    "ConstantOfShape",
    "EyeLike",
    "RandomNormal",
    "RandomUniform",
    "RandomNormalLike",
    "RandomUniformLike",
}
# Ops whose float output is bounded whatever the input: geometry / large values stop here.
_BOUNDED_OPS = {"Sin", "Cos", "Softmax", "Sigmoid", "Tanh", "LayerNormalization", "Erf"}
_LEARNED_OPS = {"Conv", "Gemm", "MatMul", "ConvTranspose"}
# Geometric graph inputs (metric positions, transforms, times): DESIGN "Precision".
GEOMETRY_INPUTS = {
    "radar_points",
    "ego2img",
    "ego_delta",
    "dt",
    "prev_exists",
    "mem_ref",
    "mem_vel",
    "mem_age",
    "mem_pose",
}


def _consumers(nodes) -> dict[str, list[tuple[int, int]]]:
    out = defaultdict(list)
    for i, node in enumerate(nodes):
        for slot, name in enumerate(node.input):
            if name:
                out[name].append((i, slot))
    return out


def _float_types(model: onnx.ModelProto) -> dict[str, int]:
    """elem_type of every value of the graph (after shape inference)."""
    inferred = onnx.shape_inference.infer_shapes(model)
    types = {}
    for v in (*inferred.graph.input, *inferred.graph.value_info, *inferred.graph.output):
        types[v.name] = v.type.tensor_type.elem_type
    for init in model.graph.initializer:
        types[init.name] = init.data_type
    return types


def _is_learned(node, initializers: set[str]) -> bool:
    return node.op_type in _LEARNED_OPS and any(i in initializers for i in node.input[1:2])


def forward_taint(
    model: onnx.ModelProto, seeds: set[str], stop_ops: set[str], stop_learned: bool = True
) -> set[str]:
    """Names of nodes with a float input reachable from `seeds` (value names); a node of `stop_ops`
    (or a learned layer) computes in the group but its output does not carry the taint on."""
    inits = {i.name for i in model.graph.initializer}
    types = _float_types(model)
    tainted, group = set(seeds), set()
    for node in model.graph.node:
        hit = [i for i in node.input if i in tainted and types.get(i) in (FLOAT, HALF)]
        if not hit:
            continue
        group.add(node.name)
        if node.op_type in stop_ops or (stop_learned and _is_learned(node, inits)):
            continue
        tainted.update(o for o in node.output if types.get(o) in (FLOAT, HALF))
    return group


def backward_cone(model: onnx.ModelProto, outputs: list[str]) -> set[str]:
    """Nodes computing float values that reach `outputs` without passing a learned layer."""
    inits = {i.name for i in model.graph.initializer}
    types = _float_types(model)
    producer = {o: n for n in model.graph.node for o in n.output}
    group, stack = set(), [o for o in outputs if types.get(o) in (FLOAT, HALF)]
    seen = set()
    while stack:
        name = stack.pop()
        if name in seen or name not in producer:
            continue
        seen.add(name)
        node = producer[name]
        if _is_learned(node, inits):
            continue
        group.add(node.name)
        stack.extend(i for i in node.input if types.get(i) in (FLOAT, HALF))
    return group


def range_guard(model: onnx.ModelProto) -> dict[str, str]:
    """{node: reason} for nodes that must stay FP32 because a constant outside the FP16 range reaches
    them (directly or through nodes that pass such values on)."""
    seeds, reasons = set(), {}
    for init in model.graph.initializer:
        if init.data_type == FLOAT:
            arr = numpy_helper.to_array(init)
            if arr.size and np.isfinite(arr).all() and np.abs(arr).max() > FP16_MAX:
                seeds.add(init.name)
                reasons[init.name] = (
                    f"constant {init.name} holds |x| = {np.abs(arr).max():.3g} > FP16 max 65504"
                )
    group = forward_taint(model, seeds, _BOUNDED_OPS | {"TopK"}, stop_learned=True)
    first = next(iter(reasons.values()), "")
    return {n: first for n in group}


def fp16_unsupported(model: onnx.ModelProto) -> dict[str, str]:
    """{node: reason} for nodes ONNX Runtime's CPU provider cannot run in FP16 at all."""
    out = {}
    for node in model.graph.node:
        attrs = {
            a.name: a.s.decode() if a.type == onnx.AttributeProto.STRING else a.i for a in node.attribute
        }
        if node.op_type in ("ScatterElements", "ScatterND") and attrs.get("reduction", "none") != "none":
            out[node.name] = (
                f"kernel: ONNX Runtime CPU has no FP16 {node.op_type} with reduction={attrs['reduction']!r}"
            )
    return out


def always_fp32(model: onnx.ModelProto) -> dict[str, str]:
    """Nodes kept FP32 without measuring: constants outside the FP16 range, missing FP16 kernels."""
    return {**{n: f"range: {why}" for n, why in range_guard(model).items()}, **fp16_unsupported(model)}


def activation_matmuls(model: onnx.ModelProto) -> set[str]:
    """MatMul nodes with no constant input (an initialiser or a Constant's output): attention's
    products of two activations. In INT8 they run no faster on ONNX Runtime (QLinearMatMul or
    MatMulIntegerToFloat plus a QuantizeLinear per input, on the AVX2 and the AVX-512 VNNI EPYC) and
    move the decoder's detections most (benchmarks/measurements.md), so the INT8 pass keeps them FP32."""
    consts = {i.name for i in model.graph.initializer}
    consts |= {o for n in model.graph.node if n.op_type == "Constant" for o in n.output}
    return {n.name for n in model.graph.node if n.op_type == "MatMul" and not set(n.input) & consts}


def candidate_groups(model: onnx.ModelProto, spec: GraphSpec) -> dict[str, set[str]]:
    """DESIGN's FP32 starting list as node sets of this graph (a node may sit in several)."""
    geo_inputs = {t.name for t in spec.inputs} & GEOMETRY_INPUTS
    float_outputs = [t.name for t in spec.outputs if t.dtype == "float32"]
    groups = {
        "geometry": forward_taint(model, geo_inputs, _BOUNDED_OPS),
        "box_decoding": backward_cone(model, float_outputs) if float_outputs else set(),
        "softmax": {n.name for n in model.graph.node if n.op_type == "Softmax"},
        "layernorm": {n.name for n in model.graph.node if n.op_type == "LayerNormalization"},
    }
    return {k: v for k, v in groups.items() if v}


class _Builder:
    """Accumulates the rewritten node list, caching one Cast per (value, dtype)."""

    def __init__(self):
        self.nodes: list[onnx.NodeProto] = []
        self.casts: dict[tuple[str, int], str] = {}

    def cast(self, name: str, to: int) -> str:
        key = (name, to)
        if key not in self.casts:
            out = f"{name}__as_{'fp16' if to == HALF else 'fp32'}"
            self.nodes.append(helper.make_node("Cast", [name], [out], name=f"cast_{out}", to=to))
            self.casts[key] = out
        return self.casts[key]


def _convert_initializers(model, nodes, keep: set[str]) -> tuple[list, dict[str, int], dict[str, str]]:
    """FP16 copies of float initializers used by FP16 nodes; returns (initializers, dtypes, fp16 alias)."""
    consumers = _consumers(nodes)
    inits, dtypes, half_alias = [], {}, {}
    for init in model.graph.initializer:
        uses = consumers.get(init.name, [])
        if init.data_type != FLOAT:
            inits.append(init)
            dtypes[init.name] = init.data_type
            continue
        half_uses = [
            (i, s)
            for i, s in uses
            if nodes[i].name not in keep and s not in _FIXED_SLOTS.get(nodes[i].op_type, ())
        ]
        arr = numpy_helper.to_array(init)
        if half_uses and len(half_uses) == len(uses):
            inits.append(numpy_helper.from_array(arr.astype(np.float16), init.name))
            dtypes[init.name] = HALF
            continue
        inits.append(init)
        dtypes[init.name] = FLOAT
        if half_uses:
            alias = f"{init.name}__fp16"
            inits.append(numpy_helper.from_array(arr.astype(np.float16), alias))
            dtypes[alias] = HALF
            half_alias[init.name] = alias
    return inits, dtypes, half_alias


def convert_to_fp16(model: onnx.ModelProto, spec16: GraphSpec, keep: set[str]) -> onnx.ModelProto:
    """The FP16 version of an FP32 graph; nodes named in `keep` (plus `range_guard`) stay FP32."""
    keep = set(keep) | set(always_fp32(model))
    orig_types = _float_types(model)
    nodes = list(model.graph.node)
    inits, cur, half_alias = _convert_initializers(model, nodes, keep)
    in_dtype = {t.name: _DTYPE.get(t.dtype) for t in spec16.inputs}
    for v in model.graph.input:
        cur[v.name] = in_dtype.get(v.name) or v.type.tensor_type.elem_type
    b = _Builder()
    for node in nodes:
        p = FLOAT if node.name in keep else HALF
        fixed = _FIXED_SLOTS.get(node.op_type, ())
        new_inputs, any_float = [], False
        for slot, name in enumerate(node.input):
            if name and slot not in fixed and cur.get(name) in (FLOAT, HALF):
                any_float = True
                if p == HALF and name in half_alias:
                    name = half_alias[name]
                elif cur.get(name) != p:
                    name = b.cast(name, p)
            new_inputs.append(name)
        new = onnx.NodeProto()
        new.CopyFrom(node)
        del new.input[:]
        new.input.extend(new_inputs)
        b.nodes.append(new)
        for o in node.output:
            t = orig_types.get(o)
            cur[o] = p if t == FLOAT and any_float and node.op_type not in _TYPED_OUTPUT_OPS else t
    return _finish(model, spec16, b, inits, cur)


def _finish(model, spec16: GraphSpec, b: _Builder, inits, cur: dict[str, int]) -> onnx.ModelProto:
    """Outputs cast to the spec's dtypes; inputs/outputs retyped; value_info re-inferred."""
    out_dtype = {t.name: _DTYPE.get(t.dtype) for t in spec16.outputs}
    renames = {}
    for name, want in out_dtype.items():
        if want is not None and cur.get(name) != want:
            renames[name] = f"{name}__pre_cast"
    for node in b.nodes:
        for i, o in enumerate(node.output):
            if o in renames:
                node.output[i] = renames[o]
        for i, x in enumerate(node.input):
            if x in renames:
                node.input[i] = renames[x]
    for name, pre in renames.items():
        b.nodes.append(
            helper.make_node("Cast", [pre], [name], name=f"cast_output_{name}", to=out_dtype[name])
        )
    graph = helper.make_graph(
        b.nodes,
        model.graph.name,
        [_retyped(v, spec16) for v in model.graph.input],
        [_retyped(v, spec16) for v in model.graph.output],
        initializer=inits,
    )
    out = helper.make_model(
        graph,
        opset_imports=list(model.opset_import),
        ir_version=model.ir_version,
        producer_name=model.producer_name,
        producer_version=model.producer_version,
    )
    out.functions.extend(model.functions)
    return onnx.shape_inference.infer_shapes(out, strict_mode=True)


def _retyped(v: onnx.ValueInfoProto, spec: GraphSpec) -> onnx.ValueInfoProto:
    dtypes = {t.name: t.dtype for t in (*spec.inputs, *spec.outputs)}
    out = onnx.ValueInfoProto()
    out.CopyFrom(v)
    if dtypes.get(v.name) in _DTYPE:
        out.type.tensor_type.elem_type = _DTYPE[dtypes[v.name]]
    return out


def kept_nodes_report(model: onnx.ModelProto, keep: dict[str, str]) -> list[dict]:
    """[{"node", "op_type", "reason"}] in graph order for the manifest."""
    ops = {n.name: n.op_type for n in model.graph.node}
    return [{"node": n, "op_type": ops[n], "reason": keep[n]} for n in ops if n in keep]
