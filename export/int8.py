"""INT8 graphs: static QDQ post-training quantisation, calibrated on recorded frames, by measurement.

`quantize_graph` runs onnxruntime.quantization.quantize_static on a graph's standard-op form (sparc
domain nodes inlined to their model-local function bodies first, except KEPT_WHOLE, which the quantiser
passes through and OpenVINO runs natively):
QDQ format and SCHEME (per-channel symmetric INT8 weights, per-tensor asymmetric UINT8 activations:
the x86 U8S8 path ORT's CPU provider and OpenVINO's low-precision transformations both run) on the
nodes `qdq_nodes` selects, with activation ranges read from a calibration cache
(sparc.export.calibration: one pass over >= 64 recorded frames of several scenes gives every method's
ranges).

`choose_int8` decides per graph by the verdict `trial` gives (build.export_int8: the chain at
detection level), on the standard-op form with every Conv -> BatchNormalization pair folded into one
Conv first (sparc.export.batchnorm): the quantised Conv output is then the post-BN tensor the next
layer reads. DESIGN's sensitive groups (sparc.export.precision.candidate_groups: geometry, box decoding,
softmax, LayerNorm; plus the kNN / top-k inputs, the nodes a constant outside the FP16 range reaches and
attention's products of two activations, no faster in INT8) stay FP32 without trying. Each op-type group
(OP_GROUPS) is tried in INT8 in turn; on the graph's first group every calibration method
(calibration.CALIBRATION_METHODS: MinMax, Percentile 99.99 / 99.999, Entropy) is measured and the best
kept for the graph. A group that misses the verdict gets a sensitivity sweep (`sweep`: one unit of it in
INT8 at a time, the error through the chain) and its worst units are kept FP32, 1, 2, 4, ... of them,
until it passes (`keep_worst`). The decoder's MatMuls whose inputs have outlier channels are smoothed
first (sparc.export.smoothquant). Every excluded node is recorded with its reason (`kept_nodes_report`).
"""

from __future__ import annotations

import ast
import re
import tempfile
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import onnx
import onnx.inliner

from sparc.export import fp16
from sparc.export.batchnorm import fold_batchnorm
from sparc.export.calibration import CALIBRATION_METHODS, activation_ranges
from sparc.export.fp16 import GROWTH_LIMIT, GROWTH_SLACK, NOISE_MARGIN, Case, Measurement
from sparc.export.logs import quiet_logger
from sparc.export.ops import COMPANIONS
from sparc.export.precision import activation_matmuls, always_fp32, candidate_groups
from sparc.export.prune import prune
from sparc.spec import GRAPH_NAMES, GraphSpec

# sparc ops kept as nodes (OpenVINO runs their native kernels): nothing in them is quantised, and the
# quantiser passes a node it does not know through
KEPT_WHOLE = ("BilinearBagSum", "NeighbourAttention")
# Op-type groups tried in INT8, in this order; every other op type stays FP32 (QDQ only around these).
OP_GROUPS = {
    "camera_backbone": (("conv", ("Conv",)), ("matmul", ("MatMul", "Gemm")), ("add", ("Add",))),
    "radar_encoder": (("matmul", ("MatMul", "Gemm")), ("conv", ("Conv",)), ("add_mul", ("Add", "Mul"))),
    "fusion_decoder": (("matmul", ("MatMul", "Gemm")), ("conv", ("Conv",)), ("add_mul", ("Add", "Mul"))),
}
# Activations quantised with the Conv before them (onnxruntime's QDQ "removable activation"): a ReLU
# read only from a quantised Conv goes with it, the Conv's quantised output is the ReLU's (its zero
# point 0 clamps as the ReLU does, with the whole UINT8 range above zero) and the ReLU node is gone.
FUSED_ACTIVATIONS = ("Relu",)
# Element-wise groups go INT8 only next to an INT8 Conv/MatMul group: alone they add Q/DQ pairs, no speed.
ELEMENTWISE = {"Add", "Mul"}
# The kNN / per-column top-k / top-k inputs (after inlining: TopK) and the index arithmetic feeding them.
_SELECTION_OPS = {"TopK", "ArgMax", "ArgMin", "KNN", "ColumnTopK", "TopKGather"}
# The name suffix of a kept-FP32 node's float copy of an initialiser the quantiser quantised.
FLOAT_COPY_SUFFIX = "_float"


def measure(model: onnx.ModelProto, graph: str, spec: GraphSpec, cases: list[Case]) -> Measurement:
    """The FP16 pass's measurement (sparc.export.fp16.measure) against the "int8" tolerance set."""
    return fp16.measure(model, graph, spec, cases, precision="int8")


def standard_form(model: onnx.ModelProto) -> onnx.ModelProto:
    """The graph with sparc nodes inlined to their bodies, but KEPT_WHOLE (and what their bodies call)."""
    whole = set(KEPT_WHOLE) | {c for op in KEPT_WHOLE for c in COMPANIONS.get(op, ())}
    inline = [(f.domain, f.name) for f in model.functions if f.name not in whole]
    out = onnx.inliner.inline_selected_functions(model, inline, exclude=False) if inline else model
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
    for n in activation_matmuls(model):
        keep.setdefault(n, "speed: a product of two activations (attention), no faster in INT8")
    for n, why in always_fp32(model).items():
        keep.setdefault(n, why)
    return keep


@dataclass(frozen=True)
class QdqScheme:
    """How the QDQ pass quantises a node it selects (quantisation-aware training fakes the same)."""

    weights: str = "QInt8"  # per output channel, symmetric (zero point 0)
    activations: str = "QUInt8"  # per tensor, asymmetric (the x86 U8S8 path of ORT and OpenVINO)
    per_channel: bool = True
    weight_symmetric: bool = True
    activation_symmetric: bool = False


SCHEME = QdqScheme()


def qdq_nodes(
    model: onnx.ModelProto, op_types: tuple[str, ...], exclude: set[str], fused: bool = True
) -> list[str]:
    """The names of the nodes the QDQ pass quantises in `model` (standard-op form), in graph order:
    every node of `op_types` not in `exclude` and (`fused`) the activations fused into a selected
    Conv (`fused_activations`). The one place the selection is made: quantize_graph passes exactly
    these to the quantiser."""
    picked = {n.name for n in model.graph.node if n.op_type in op_types and n.name not in exclude}
    if fused:
        picked |= fused_activations(model, picked, exclude)
    return [n.name for n in model.graph.node if n.name in picked]


def fused_activations(model: onnx.ModelProto, picked: set[str], exclude: set[str]) -> set[str]:
    """The FUSED_ACTIVATIONS nodes (not in `exclude`) whose input is a `picked` Conv's output read by
    nothing else."""
    readers = Counter(i for n in model.graph.node for i in n.input)
    convs = {o for n in model.graph.node if n.op_type == "Conv" and n.name in picked for o in n.output}
    return {
        n.name
        for n in model.graph.node
        if n.op_type in FUSED_ACTIVATIONS
        and n.name not in exclude
        and n.input[0] in convs
        and readers[n.input[0]] == 1
    }


def quantize_graph(
    model: onnx.ModelProto,
    op_types: tuple[str, ...],
    exclude: set[str],
    ranges: Path,
    method: str = "MinMax",
    overrides: dict[str, list[dict]] | None = None,
    float_reads: set[str] | None = None,
) -> onnx.ModelProto:
    """Static QDQ INT8 of `model` (standard-op form): the `qdq_nodes` of `op_types` not in `exclude`,
    with SCHEME, activation ranges from the calibration cache `ranges` (calibration.activation_ranges;
    `method` its CALIBRATION_METHODS label); `overrides`: fixed (scale, zero point) of some tensors
    (a QAT checkpoint's, sparc.export.qat), in place of their calibrated ranges. The nodes of
    `float_reads` (choose_int8: the fixed_fp32 ones) read the unquantised tensors
    (`unquantised_reads`)."""
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static

    nodes = qdq_nodes(model, op_types, exclude)
    by_name = {n.name: n for n in model.graph.node}
    if not nodes:
        return model
    # the quantiser warns on the root logger at every call that the graph was not pre-processed
    with tempfile.TemporaryDirectory(prefix="sparc-int8-") as tmp, quiet_logger():
        src, dst = Path(tmp) / "fp32.onnx", Path(tmp) / "int8.onnx"
        onnx.save(model, str(src))
        quantize_static(
            str(src),
            str(dst),
            None,
            quant_format=QuantFormat.QDQ,
            op_types_to_quantize=sorted(set(op_types) | {by_name[n].op_type for n in nodes}),
            per_channel=SCHEME.per_channel,
            activation_type=getattr(QuantType, SCHEME.activations),
            weight_type=getattr(QuantType, SCHEME.weights),
            nodes_to_quantize=nodes,
            calibrate_method=getattr(CalibrationMethod, CALIBRATION_METHODS[method][0]),
            calibration_cache_path=str(ranges),
            extra_options={
                "ActivationSymmetric": SCHEME.activation_symmetric,
                "WeightSymmetric": SCHEME.weight_symmetric,
                "TensorQuantOverrides": overrides or {},
            },
        )
        out = onnx.load(str(dst))
    _restore_interface(out, model)
    unquantised_reads(out, float_reads or set(), model)
    return out


def unquantised_reads(model: onnx.ModelProto, nodes: set[str], original: onnx.ModelProto) -> None:
    """Rewires every input of `nodes` that reads a DequantizeLinear to the float tensor it stands
    for: an activation's QuantizeLinear -> DequantizeLinear pair to the tensor the pair quantises, a
    quantised initialiser to a float copy of `original`'s (the graph given to the quantiser). The
    quantiser gives a tensor one Q/DQ pair (a constant: one quantised initialiser) for all its
    readers, so a node kept FP32 (geometry, LayerNorm, index arithmetic, top-k inputs) that shares
    an input with a quantised node would otherwise compute on the INT8 grid. Q/DQ nodes left unread
    are removed (`prune`)."""
    producer = {o: n for n in model.graph.node for o in n.output}
    before = {n.name: n for n in original.graph.node}
    constants = {i.name: i for i in original.graph.initializer}
    restored: dict[str, str] = {}  # original initialiser -> its float copy's name in `model`
    for n in model.graph.node:
        if n.name not in nodes or n.name not in before:
            continue
        for slot, name in enumerate(n.input):
            dq = producer.get(name)
            if dq is None or dq.op_type != "DequantizeLinear":
                continue
            q = producer.get(dq.input[0])
            if q is not None and q.op_type == "QuantizeLinear":
                n.input[slot] = q.input[0]
            elif before[n.name].input[slot] in constants:
                n.input[slot] = _float_copy(model, constants[before[n.name].input[slot]], restored)
    prune(model, ("DequantizeLinear", "QuantizeLinear"))


def _float_copy(model: onnx.ModelProto, init: onnx.TensorProto, restored: dict[str, str]) -> str:
    """The name of a float copy of `init` in `model` (added once; under a new name where the
    quantiser gave the original name to a DequantizeLinear output)."""
    if init.name not in restored:
        taken = {o for n in model.graph.node for o in n.output} | {i.name for i in model.graph.initializer}
        name = init.name if init.name not in taken else f"{init.name}{FLOAT_COPY_SUFFIX}"
        copy = onnx.TensorProto()
        copy.CopyFrom(init)
        copy.name = name
        model.graph.initializer.append(copy)
        restored[init.name] = name
    return restored[init.name]


def _restore_interface(out: onnx.ModelProto, model: onnx.ModelProto) -> None:
    """Keep the FP32 graph's input/output value infos (the quantiser may drop shape details)."""
    del out.graph.input[:]
    out.graph.input.extend(model.graph.input)
    del out.graph.output[:]
    out.graph.output.extend(model.graph.output)


# The sensitivity sweep measures at most this many units of a group (one node each; for a larger group one
# unit per module kind when it has at most this many, `module_units`, else runs of consecutive nodes in
# graph order); it keeps at most SWEEP_KEEP_FRACTION of the group's nodes FP32 (worst units first).
SWEEP_UNITS = 24
SWEEP_KEEP_FRACTION = 0.25
# Graphs whose groups get the sweep. Each unit costs one quantisation and one chain trial: on 2 shared cores
# 10-20 s for the camera and 4-5 s for the decoder (about 21 module units of its MatMuls: ~90 s).
SWEEP_GRAPHS = ("camera_backbone", "fusion_decoder")
# The torch exporter's record, per node, of the module scopes it was traced in (a list, the last entry
# the op itself); a module kind is its innermost module with the layer indices folded, at most
# MODULE_DEPTH dotted parts ("layers.0.rar.q_proj" -> "layers.#.rar").
NAME_SCOPES_KEY = "pkg.torch.onnx.name_scopes"
MODULE_DEPTH = 3


@dataclass
class Trials:
    """What choose_int8 measures with: the graph, its calibration caches, the trial function."""

    model: onnx.ModelProto
    ranges: dict[str, Path]
    trial: Callable[[onnx.ModelProto], Measurement]
    log: Callable[[str], None]
    graph: str
    methods: tuple[str, ...]  # the CALIBRATION_METHODS labels tried
    # a QAT checkpoint's fixed activation scales (sparc.export.qat.qat_overrides); {}: all calibrated
    overrides: dict[str, list[dict]] = field(default_factory=dict)

    # the nodes kept FP32 without trying (fixed_fp32): they read unquantised tensors
    float_reads: set[str] = field(default_factory=set)

    def quantize(self, ops: tuple[str, ...], exclude: set[str], method: str) -> onnx.ModelProto:
        r = self.ranges[method]
        return quantize_graph(self.model, ops, exclude, r, method, self.overrides, self.float_reads)

    def run(self, ops: tuple[str, ...], exclude: set[str], method: str) -> Measurement:
        return self.trial(self.quantize(ops, exclude, method))


def accepted(m: Measurement, best: Measurement, m_fp32: Measurement, first: bool) -> bool:
    """INT8 when the graph meets the INT8 verdict and the group adds little error of its own."""
    growth = first or m.score <= max(best.score * GROWTH_LIMIT, best.score + GROWTH_SLACK)
    return m.score <= 1.0 and (growth or m.score <= NOISE_MARGIN * m_fp32.score)


def try_methods(t: Trials, ops, exclude: set[str], name: str, n: int) -> list[dict]:
    """Every calibration method on one group: [{"calibration", "measured_in_int8", "score"}]."""
    tried = []
    for method in t.methods:
        m = t.run(ops, exclude, method)
        t.log(f"    int8 {t.graph}: + {name} ({n} nodes; {method}) in INT8 -> {m.describe()}")
        tried.append({"calibration": method, "measured_in_int8": m.describe(), "score": m.score})
    return tried


def module_of(node: onnx.NodeProto) -> str:
    """The module kind a node was traced in ("layers.#.ffn"; NAME_SCOPES_KEY); "" for a node without
    the record (an inlined function body, a node added after export) or at the top level."""
    scopes = next((p.value for p in node.metadata_props if p.key == NAME_SCOPES_KEY), None)
    try:
        modules = [m for m in ast.literal_eval(scopes)[:-1] if m] if scopes else []
    except (ValueError, SyntaxError):
        return ""
    if not modules:
        return ""
    return ".".join(re.sub(r"\.\d+(?=\.|$)", ".#", str(modules[-1])).split(".")[:MODULE_DEPTH])


def module_units(model: onnx.ModelProto, nodes: list[str]) -> dict[str, list[str]]:
    """{module kind: its nodes among `nodes`, in graph order}, kinds in order of first appearance."""
    kind = {n.name: module_of(n) for n in model.graph.node}
    out: dict[str, list[str]] = {}
    for n in nodes:
        out.setdefault(kind.get(n, ""), []).append(n)
    return out


def sensitivity_units(nodes: list[str], model: onnx.ModelProto | None = None) -> list[list[str]]:
    """The sweep's units: one node each; for more than SWEEP_UNITS nodes one unit per module kind of
    `model` (`module_units`) when there are at most SWEEP_UNITS kinds, else SWEEP_UNITS runs of
    consecutive nodes."""
    if len(nodes) <= SWEEP_UNITS:
        return [[n] for n in nodes]
    modules = module_units(model, nodes) if model is not None else {}
    if 1 < len(modules) <= SWEEP_UNITS:
        return list(modules.values())
    return [list(c) for c in np.array_split(np.array(nodes, dtype=object), SWEEP_UNITS)]


def unit_label(model: onnx.ModelProto, unit: list[str]) -> str:
    """How the log and the manifest name a unit: its module kind (or its first and last node) with its
    node, or its node count."""
    kinds = list(module_units(model, unit))
    name = (kinds[0] or "top level") if len(kinds) == 1 else f"{unit[0]}..{unit[-1]}"
    return f"{name} ({unit[0] if len(unit) == 1 else f'{len(unit)} nodes'})"


def sweep(t: Trials, ops, base: set[str], nodes: list[str], method: str, chosen: tuple, name: str):
    """Per unit of `nodes`: the verdict with only that unit of the group in INT8 (the groups chosen
    before stay INT8). Returns [(score, unit, description)], worst first."""
    out = []
    for unit in sensitivity_units(nodes, t.model):
        m = t.run(chosen + ops, base | (set(nodes) - set(unit)), method)
        out.append((m.score, unit, m.describe()))
    out.sort(key=lambda r: -r[0])
    t.log(
        f"    int8 {t.graph}: {name} sensitivity ({method}, {len(out)} units alone in INT8), worst: "
        + "; ".join(f"{unit_label(t.model, u)} {s:.2f}" for s, u, _ in out[:4])
    )
    return out


def keep_worst(t: Trials, ops, base: set[str], ranked, method: str, nodes: list[str], best, m_fp32, first):
    """The fewest worst units kept FP32 (1, 2, 4, ... up to SWEEP_KEEP_FRACTION of the nodes) with
    which the group passes: (model, measurement, kept units, trials) or (None, ...) when none does."""
    trials, k = [], 1
    while k <= len(ranked):
        kept = [u for _, u, _ in ranked[:k]]
        flat = {n for u in kept for n in u}
        if len(flat) > SWEEP_KEEP_FRACTION * len(nodes):
            break
        q = t.quantize(ops, base | flat, method)
        m = t.trial(q)
        ok = accepted(m, best, m_fp32, first)
        names = ", ".join(unit_label(t.model, u) for u in kept)
        t.log(f"    int8 {t.graph}: FP32 {names} -> {m.describe()}: {'INT8' if ok else '-'}")
        trials.append({"calibration": method, "nodes_fp32": sorted(flat), "measured_in_int8": m.describe()})
        if ok:
            return q, m, kept, trials
        k *= 2
    return None, None, [], trials


def choose_int8(
    model32: onnx.ModelProto,
    graph: str,
    spec: GraphSpec,
    calibration: Callable[[], Iterable[dict[str, np.ndarray]]],
    cache: Path,
    trial: Callable[[onnx.ModelProto], Measurement],
    log: Callable[[str], None] = print,
    methods: tuple[str, ...] = tuple(CALIBRATION_METHODS),
    qat: dict | None = None,
) -> tuple[onnx.ModelProto, dict[str, str], list[dict]]:
    """(INT8 graph, {node: reason} kept FP32, per-group decisions). `calibration()`: the graph's feeds
    (a fresh calibration.CalibrationSet.feeds each call), ranges cached under `cache`; `trial` judges
    a candidate graph (build.export_int8: through the chain at detection level). Per op-type group:
    every calibration method tried, the best kept; when it misses the verdict (SWEEP_GRAPHS), a
    sensitivity sweep and the worst units kept FP32. The decoder's MatMuls with outlier input
    channels are smoothed first (smoothquant). `qat`: a QAT checkpoint's meta["qat"]; its activation
    scales replace calibration where it has them."""
    from sparc.export.qat import qat_overrides
    from sparc.export.smoothquant import smooth_outliers

    model, folded = fold_batchnorm(standard_form(model32))
    overrides = qat_overrides(qat, model, graph, {f.conv for f in folded}, log)
    fixed = fixed_fp32(model, spec)
    groups = OP_GROUPS.get(graph, OP_GROUPS["fusion_decoder"])
    present = {n.op_type for n in model.graph.node}
    # the ranges of every tensor a group may quantise, a Conv's fused activation's output among them
    fusable = set(FUSED_ACTIVATIONS) if "Conv" in present else set()
    all_ops = tuple(sorted(({o for _, ops in groups for o in ops} | fusable) & present))
    decisions: list[dict] = []
    if folded:
        decisions.append({"group": "batchnorm folded", "convs": [f.conv for f in folded]})
        log(f"    int8 {graph}: {len(folded)} BatchNormalization nodes folded into their Convs")
    if graph == GRAPH_NAMES[-1]:
        model, smoothed = smooth_outliers(model, fixed, calibration)
        fixed.update({s["mul"]: "smoothquant: the activation scale of a migrated MatMul" for s in smoothed})
        decisions.append({"group": "smoothquant", "matmuls": smoothed})
        log(f"    int8 {graph}: {len(smoothed)} MatMuls smoothed (SmoothQuant)")
    ranges = activation_ranges(model, calibration, all_ops, cache)
    t = Trials(model, ranges, trial, log, graph, methods, overrides, set(fixed))
    m_fp32 = trial(model)
    decisions.append({"group": "all FP32 (standard-op form)", "measured": m_fp32.describe()})
    log(f"    int8 {graph}: all FP32 -> {m_fp32.describe()}")
    if overrides:
        log(f"    int8 {graph}: QAT scales for {len(overrides)} activation tensors (the checkpoint's)")
    return _choose_groups(t, groups, present, fixed, m_fp32, decisions)


def _choose_groups(t: Trials, groups, present, fixed: dict[str, str], m_fp32, decisions):
    chosen: tuple[str, ...] = ()
    method = None  # one calibration method per graph: the best on its first INT8 group
    best_model, best = None, m_fp32
    kept_fp32: set[str] = set()
    reasons: dict[str, str] = {}
    for name, ops in groups:
        ops = tuple(o for o in ops if o in present)
        nodes = qdq_nodes(t.model, ops, set(fixed), fused=False)
        if not nodes or (set(ops) <= ELEMENTWISE and not chosen):
            continue
        base = set(fixed) | kept_fp32
        if method is None:
            tried = try_methods(t, chosen + ops, base, name, len(nodes))
            pick = min(tried, key=lambda r: r["score"])
        else:
            m = t.run(chosen + ops, base, method)
            pick = {"calibration": method, "measured_in_int8": m.describe(), "score": m.score}
            tried = [pick]
        cal, m = pick["calibration"], Measurement(pick["score"], pick["measured_in_int8"])
        record = {"group": name, "op_types": list(ops), "nodes": len(nodes), "trials": tried}
        first = best_model is None
        q, units = None, []
        if accepted(m, best, m_fp32, first):
            q = t.quantize(chosen + ops, base, cal)
        elif set(ops) - ELEMENTWISE and t.graph in SWEEP_GRAPHS:
            ranked = sweep(t, ops, base, nodes, cal, chosen, name)
            record["sensitivity"] = [
                {"unit": unit_label(t.model, u), "nodes": u, "alone_in_int8": d} for _, u, d in ranked
            ]
            q, m2, units, more = keep_worst(t, chosen + ops, base, ranked, cal, nodes, best, m_fp32, first)
            record["trials"] = tried + more
            m = m2 or m
        record["decision"] = "int8" if q is not None else "fp32"
        t.log(f"    int8 {t.graph}: {name} -> {record['decision'].upper()} ({cal}: {m.describe()})")
        decisions.append(record)
        if q is None:
            reasons.update({n: f"{name}: in INT8 {m.describe()}" for n in nodes})
            continue
        chosen, method, best_model, best = chosen + ops, cal, q, m
        for u in units:
            alone = next(d for _, uu, d in ranked if uu == u)
            for n in u:
                kept_fp32.add(n)
                reasons[n] = (
                    f"{name}: sensitivity sweep, {unit_label(t.model, u)} one of the worst alone in "
                    f"INT8 ({alone})"
                )
    keep = {**fixed, **{n: r for n, r in reasons.items() if n not in fixed}}
    decisions.append(
        {"group": "chosen", "op_types": sorted(chosen), "calibration": method, "measured": best.describe()}
    )
    return best_model or t.model, keep, decisions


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
