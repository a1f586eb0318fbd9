"""INT8 graphs: static QDQ post-training quantisation, calibrated on recorded frames, by measurement.

`quantize_graph` runs onnxruntime.quantization.quantize_static on a graph's standard-op form (sparc
domain nodes inlined to their model-local function bodies first: the quantiser does not know them):
QDQ format, per-channel INT8 weights, UINT8 activations (the x86 U8S8 path ORT's CPU provider and
OpenVINO's low-precision transformations both run), MinMax calibration. The calibration feeds
(`FrameReader`) are the validation frames through the runtime's own preprocessing
(sparc.export.frames.recording_frames), and for the radar encoder and fusion decoder the upstream
graphs' torch FP32 outputs on those frames (the same `Case`s the FP16 pass measures with).

`choose_int8` decides per graph, like the FP16 pass: DESIGN's sensitive groups
(sparc.export.precision.candidate_groups: geometry, box decoding, softmax, LayerNorm; plus the
kNN / top-k inputs and the nodes a constant outside the FP16 range reaches) stay FP32 without trying;
then each op-type group (MatMul/Gemm, Conv, Add/Mul) is tried in INT8 in turn (MinMax, then Percentile
calibration, then with the group's first and output nodes left FP32: `VARIANTS`), and it is kept INT8
when the graph still meets the INT8 tolerance (sparc.export.validate.TOLERANCES["int8"], per output)
and the group adds little error of its own. The upstream graphs (camera backbone, radar encoder) are
also judged at detection level through the FP32 decoder, as validation judges the INT8 chain; the
decoder is judged at detection level on the INT8 upstream graphs' features.
Every excluded node is recorded with its reason (`kept_nodes_report`).
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import onnx
import onnx.inliner

from sparc.export import fp16
from sparc.export.fp16 import GROWTH_LIMIT, GROWTH_SLACK, NOISE_MARGIN, Case, Measurement
from sparc.export.precision import always_fp32, candidate_groups
from sparc.spec import GraphSpec

# Op-type groups tried in INT8, in this order; every other op type stays FP32 (QDQ only around these).
OP_GROUPS = {
    "camera_backbone": (("conv", ("Conv",)), ("matmul", ("MatMul", "Gemm")), ("add", ("Add",))),
    "radar_encoder": (("matmul", ("MatMul", "Gemm")), ("conv", ("Conv",)), ("add_mul", ("Add", "Mul"))),
    "fusion_decoder": (("matmul", ("MatMul", "Gemm")), ("conv", ("Conv",)), ("add_mul", ("Add", "Mul"))),
}
# Element-wise groups go INT8 only next to an INT8 Conv/MatMul group: alone they add Q/DQ pairs, no speed.
ELEMENTWISE = {"Add", "Mul"}
# The kNN / per-column top-k / top-k inputs (after inlining: TopK) and the index arithmetic feeding them.
_SELECTION_OPS = {"TopK", "ArgMax", "ArgMin", "KNN", "ColumnTopK", "TopKGather"}


def measure(model: onnx.ModelProto, graph: str, spec: GraphSpec, cases: list[Case]) -> Measurement:
    """The FP16 pass's measurement (sparc.export.fp16.measure) against the "int8" tolerance set."""
    return fp16.measure(model, graph, spec, cases, precision="int8")


def combined(own: Measurement, chain: Measurement | None) -> Measurement:
    """The worse of a graph's own output error and the detection-level error it leads to."""
    if chain is None or own.score >= chain.score:
        return own
    return Measurement(chain.score, f"through the FP32 decoder: {chain.worst}")


class FrameReader:
    """A CalibrationDataReader over a graph's feeds on the recording frames (one dict per frame)."""

    def __init__(self, feeds: list[dict[str, np.ndarray]]):
        self.feeds, self._it = feeds, iter(feeds)
        self.served = 0

    def get_next(self) -> dict[str, np.ndarray] | None:
        item = next(self._it, None)
        self.served += item is not None
        return item

    def rewind(self) -> None:
        self._it = iter(self.feeds)


def calibration_feeds(spec: GraphSpec, cases: list[Case]) -> list[dict[str, np.ndarray]]:
    """Per frame, the graph's inputs in its spec dtypes (state: the torch chain's memory of that frame)."""
    return [
        {t.name: np.ascontiguousarray(c.inputs[t.name], dtype=t.dtype) for t in spec.inputs} for c in cases
    ]


def standard_form(model: onnx.ModelProto) -> onnx.ModelProto:
    """The graph with sparc-domain nodes inlined to their standard-op bodies; every node named."""
    out = onnx.inliner.inline_local_functions(model) if model.functions else model
    seen: set[str] = set()
    for i, node in enumerate(out.graph.node):
        if not node.name or node.name in seen:
            node.name = f"{node.op_type}_{i}"
        seen.add(node.name)
    return out


def selection_inputs(model: onnx.ModelProto) -> set[str]:
    """Nodes whose float outputs reach a top-k / kNN selection without a learned layer in between."""
    from sparc.export.precision import backward_cone

    feeds = [i for n in model.graph.node if n.op_type in _SELECTION_OPS for i in n.input if i]
    sel = {n.name for n in model.graph.node if n.op_type in _SELECTION_OPS}
    return backward_cone(model, feeds) | sel


def fixed_fp32(model: onnx.ModelProto, spec: GraphSpec) -> dict[str, str]:
    """{node: reason} kept FP32 without trying INT8 (DESIGN's sensitive parts)."""
    keep: dict[str, str] = {}
    for group, nodes in candidate_groups(model, spec).items():
        for n in nodes:
            keep.setdefault(n, f"{group}: sensitive (DESIGN), not quantised")
    for n in selection_inputs(model):
        keep.setdefault(n, "selection: top-k / kNN input, not quantised")
    for n, why in always_fp32(model).items():
        keep.setdefault(n, why)
    return keep


def quantize_graph(
    model: onnx.ModelProto,
    spec: GraphSpec,
    reader: FrameReader,
    op_types: tuple[str, ...],
    exclude: set[str],
    calibration: str = "MinMax",
    activation: str = "QUInt8",
    overrides: dict[str, list[dict]] | None = None,
) -> onnx.ModelProto:
    """Static QDQ INT8 of `model` (standard-op form), quantising only `op_types` nodes not in `exclude`;
    `overrides`: fixed (scale, zero point) of some tensors (a QAT checkpoint's, sparc.export.qat)."""
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static

    reader.rewind()
    with tempfile.TemporaryDirectory(prefix="sparc-int8-") as tmp:
        src, dst = Path(tmp) / "fp32.onnx", Path(tmp) / "int8.onnx"
        onnx.save(model, str(src))
        quantize_static(
            str(src),
            str(dst),
            reader,
            quant_format=QuantFormat.QDQ,
            op_types_to_quantize=list(op_types),
            per_channel=True,
            activation_type=getattr(QuantType, activation),
            weight_type=QuantType.QInt8,
            nodes_to_exclude=sorted(exclude),
            calibrate_method=getattr(CalibrationMethod, calibration),
            calibration_providers=["CPUExecutionProvider"],
            extra_options={
                "ActivationSymmetric": False,
                "WeightSymmetric": True,
                "TensorQuantOverrides": overrides or {},
            },
        )
        out = onnx.load(str(dst))
    _restore_interface(out, model)
    return out


def _restore_interface(out: onnx.ModelProto, model: onnx.ModelProto) -> None:
    """Keep the FP32 graph's input/output value infos (the quantiser may drop shape details)."""
    del out.graph.input[:]
    out.graph.input.extend(model.graph.input)
    del out.graph.output[:]
    out.graph.output.extend(model.graph.output)


# Tried in turn for an op-type group until one is accepted: MinMax calibration, then Percentile (clips
# the activation outliers that stretch a MinMax range), then each with the group's edge nodes (its first
# node in graph order and the nodes writing graph outputs) left FP32.
VARIANTS = (("MinMax", False), ("Percentile", False), ("MinMax", True), ("Percentile", True))
# ...only for a near miss: measured, the variants moved a group's error/tolerance by at most ~0.4
# (reduced tiny camera Conv 1.40 -> 1.04-2.00; full-size tiny camera Conv 9.17 -> 9.37-9.63).
NEAR_MISS = 2.0


def edge_nodes(model: onnx.ModelProto, op_types: tuple[str, ...], fixed) -> set[str]:
    """The first node of `op_types` in graph order and those writing a graph output."""
    nodes = [n for n in model.graph.node if n.op_type in op_types and n.name not in fixed]
    outputs = {o.name for o in model.graph.output}
    return {nodes[0].name, *(n.name for n in nodes if set(n.output) & outputs)} if nodes else set()


def choose_int8(
    model32: onnx.ModelProto,
    graph: str,
    spec: GraphSpec,
    cases: list[Case],
    log: Callable[[str], None] = print,
    judged: list[Case] | None = None,
    chain: Callable[[onnx.ModelProto], Measurement] | None = None,
    qat: dict | None = None,
) -> tuple[onnx.ModelProto, dict[str, str], list[dict], int]:
    """(INT8 graph, {node: reason} kept FP32, per-group decisions, calibration frames served).
    Calibrated on `cases`; measured on `judged` (default: `cases`) and, with `chain` (an upstream graph),
    also at detection level through the FP32 decoder: a group is judged by the worse of the two.
    `qat`: a QAT checkpoint's meta["qat"]; its activation scales replace calibration where it has them."""
    from sparc.export.qat import qat_overrides

    judged = judged or cases
    model = standard_form(model32)
    overrides = qat_overrides(qat, model, graph)
    fixed = fixed_fp32(model, spec)
    reader = FrameReader(calibration_feeds(spec, cases))
    groups = OP_GROUPS.get(graph, OP_GROUPS["fusion_decoder"])
    present = {n.op_type for n in model.graph.node}

    def trial(m: onnx.ModelProto) -> Measurement:
        return combined(measure(m, graph, spec, judged), chain(m) if chain else None)

    m_fp32 = trial(model)
    decisions = [{"group": "all FP32 (standard-op form)", "measured": m_fp32.describe()}]
    log(f"    int8 {graph}: all FP32 -> {m_fp32.describe()}")
    if overrides:
        log(f"    int8 {graph}: QAT scales for {len(overrides)} activation tensors (the checkpoint's)")
    chosen: list[str] = []
    calibration = None  # one calibration method per graph: the first accepted group's
    edges_fp32: set[str] = set()
    group_reason: dict[str, str] = {}
    best_model, best = None, m_fp32
    served = 0
    for name, ops in groups:
        ops = tuple(o for o in ops if o in present)
        nodes = [n.name for n in model.graph.node if n.op_type in ops and n.name not in fixed]
        if not nodes or (set(ops) <= ELEMENTWISE and not chosen):
            continue
        edges = edge_nodes(model, ops, fixed)
        tried = []
        for cal, keep_edges in VARIANTS:
            if (calibration and cal != calibration) or (keep_edges and len(nodes) <= len(edges)):
                continue
            exclude = set(fixed) | edges_fp32 | (edges if keep_edges else set())
            q = quantize_graph(model, spec, reader, tuple(chosen) + ops, exclude, cal, overrides=overrides)
            served = max(served, reader.served)
            m = trial(q)
            growth = best_model is None or m.score <= max(
                best.score * GROWTH_LIMIT, best.score + GROWTH_SLACK
            )
            to_int8 = m.score <= 1.0 and (growth or m.score <= NOISE_MARGIN * m_fp32.score)
            what = f"{cal}" + (f", {len(edges)} edge nodes FP32" if keep_edges else "")
            log(
                f"    int8 {graph}: + {name} ({len(nodes)} nodes; {what}) in INT8 -> {m.describe()}: "
                f"{'INT8' if to_int8 else 'stays FP32'}"
            )
            tried.append({"calibration": cal, "edges_fp32": keep_edges, "measured_in_int8": m.describe()})
            if to_int8 or m.score > NEAR_MISS:
                break
        decisions.append(
            {
                "group": name,
                "op_types": list(ops),
                "nodes": len(nodes),
                "trials": tried,
                "decision": "int8" if to_int8 else "fp32",
            }
        )
        if to_int8:
            chosen += ops
            calibration = cal
            best_model, best = q, m
            if keep_edges:
                edges_fp32 |= edges
                whole = next(t for t in tried if t["calibration"] == cal and not t["edges_fp32"])
                for n in edges:
                    group_reason[n] = f"{name}: edge node; with it in INT8 {whole['measured_in_int8']}"
        else:
            for n in nodes:
                group_reason[n] = f"{name}: in INT8 {tried[-1]['measured_in_int8']}"
    keep = dict(fixed)
    for node in model.graph.node:
        if node.name not in keep and node.name in group_reason:
            keep[node.name] = group_reason[node.name]
    if best_model is None:  # nothing passed: an all-FP32 graph in the int8 slot, and the manifest says why
        best_model = model
    decisions.append(
        {
            "group": "chosen",
            "op_types": sorted(chosen),
            "calibration": calibration,
            "measured": best.describe(),
        }
    )
    return best_model, keep, decisions, served


def upstream_int8(cases: dict[str, list[Case]], models8: dict[str, onnx.ModelProto], specs) -> list[Case]:
    """The decoder's cases with its feature inputs from the INT8 upstream graphs (as the INT8 chain
    runs): the decoder's INT8 error is measured on top of the upstream graphs' own."""
    from sparc.export.fp16 import _session

    sessions = {g: _session(m) for g, m in models8.items()}
    out = []
    for i, case in enumerate(cases["fusion_decoder"]):
        inputs = dict(case.inputs)
        for g, s in sessions.items():
            up = cases[g][i].inputs
            feeds = {t.name: np.ascontiguousarray(up[t.name], dtype=t.dtype) for t in specs[g].inputs}
            names = [o.name for o in s.get_outputs()]
            inputs.update({n: v for n, v in zip(names, s.run(names, feeds)) if n in inputs})
        out.append(Case(inputs, case.outputs))
    return out


def kept_nodes_report(model32: onnx.ModelProto, keep: dict[str, str]) -> list[dict]:
    """[{"node", "op_type", "reason"}] of nodes left FP32 (standard-op form), in graph order; only the
    nodes of the op types that could be quantised (the rest never leave FP32 in a QDQ graph)."""
    model = standard_form(model32)
    quantisable = {o for groups in OP_GROUPS.values() for _, ops in groups for o in ops}
    return [
        {"node": n.name, "op_type": n.op_type, "reason": keep[n.name]}
        for n in model.graph.node
        if n.name in keep and n.op_type in quantisable
    ]
