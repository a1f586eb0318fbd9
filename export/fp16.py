"""Choosing, by measurement, which nodes of an FP16 graph stay FP32.

Start from DESIGN's list (sparc.export.precision.candidate_groups: geometry, box decoding, softmax,
LayerNorm) all kept in FP32, then try each group in FP16, one after the other: a group goes to FP16
when the graph still meets the FP16 gate on the validation frames, and stays FP32 otherwise.
Every kept node gets the measured reason (which output, how far off, against which tolerance);
constants outside the FP16 range and ops without an FP16 kernel are kept without measuring.

Errors are measured on ONNX Runtime's CPU provider (sessions from the runtime's factory,
sparc.runtime.engine.backends.custom_ops.create_session, as validation's), against the verdict
validation gives the FP16 chain (`chain_judge`): detections of the decoder carrying its own memory
over the frames, each torch FP32 detection matched (sparc.export.validate.detection_match). The graphs
are chosen in chain order: an upstream graph's candidate feeds the FP32 decoder on top of the FP16
graphs already chosen, the decoder's candidate runs on the chosen FP16 upstream graphs' features.
`measure` alone (a graph on torch's inputs of that graph, judged by its own outputs' tolerance when it
has no state) is the default of `choose_fp32_nodes` and the INT8 pass's measure.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import onnx

from sparc.export.precision import always_fp32, candidate_groups, convert_to_fp16
from sparc.export.validate import (
    VALIDATION_SESSION,
    aligned,
    detection_match,
    detection_score,
    judged_error,
    tolerance_for,
)
from sparc.runtime.procstats import release_free_heap
from sparc.spec import GRAPH_NAMES, GraphSpec

DECODER = GRAPH_NAMES[-1]

NOISE_MARGIN = 1.05  # a group may go to FP16 if the error grows by at most 5% over all-FP32
# ...and in any case by at most 25% (or 0.02 of the tolerance) over all-FP32: on ORT's CPU provider FP16
# nodes compute in FP32, so the measured growth understates what FP16 arithmetic on an accelerator does;
# a group whose FP16 storage alone visibly grows the error (geometry, box decoding) stays FP32.
GROWTH_LIMIT, GROWTH_SLACK = 1.25, 0.02
# Graphs whose inputs and outputs all lead with the camera view and whose views never mix (the per-image
# backbone): the trials run them one view at a time, so a trial session holds one image's activations
# (the large preset's FP16 camera: 0.9 GB of them for six views at 512 x 1408).
PER_VIEW = frozenset({GRAPH_NAMES[0]})


@dataclass
class Case:
    """One frame of one graph: its torch FP32 inputs and outputs."""

    inputs: dict[str, np.ndarray]
    outputs: dict[str, np.ndarray]


@dataclass
class Measurement:
    score: float  # worst (error / tolerance) over outputs and frames; <= 1 meets the FP16 tolerance
    worst: str  # "output: max abs X > limit Y" description of the worst output

    def describe(self) -> str:
        return f"{self.worst} (error/tolerance {self.score:.2f})"


def _session(model: onnx.ModelProto):
    """A candidate graph's session from the runtime's factory, set up as validation's (ort_runner)."""
    from sparc.runtime.engine.backends import ort_sessions

    return ort_sessions.create_session(model, **VALIDATION_SESSION)


def measure(
    model16: onnx.ModelProto, graph: str, spec16: GraphSpec, cases: list[Case], precision: str = "fp16"
) -> Measurement:
    """Worst normalised error of a reduced-precision graph over the cases (frames in order), against
    `precision`'s tolerance set (sparc.export.validate.TOLERANCES; the INT8 pass passes "int8").

    A graph with state (the decoder) carries its own state from frame to frame, as deployed, and is
    judged at detection level; its memory outputs are not judged directly (entries near the k-th score
    may trade places; what that does shows in the next frames' detections)."""
    run = trial_runner(graph, model16)
    pairs = spec16.state_pairs()
    state, results = {}, []
    for case in cases:
        available = {**case.inputs, **state}
        feeds = {t.name: np.ascontiguousarray(available[t.name], dtype=t.dtype) for t in spec16.inputs}
        outs = run(feeds)
        state = {s_in: outs[s_out] for s_in, s_out in pairs}
        results.append(outs)
    if pairs:
        return _detection_score([c.outputs for c in cases], results, precision)
    worst, score = "", 0.0
    for case, outs in zip(cases, results):
        for t in spec16.outputs:
            s, what = _normalised_error(t.name, case.outputs[t.name], outs[t.name], precision)
            if s > score:
                score, worst = s, what
    return Measurement(score, worst or "all outputs exact")


def _detection_score(ref: list[dict], test: list[dict], precision: str) -> Measurement:
    """Detection-level error as validation gates a chain (sparc.export.validate.detection_match against
    the `precision` gate, rows near the top-k cut compared as a set): the worst of matched fraction,
    centre p95 and score delta p99 over their limits. The fraction of top-k rows agreeing within
    tolerance is described, not judged (a diagnostic, as in validation)."""
    d = detection_match(None, ref, test, "", judge=precision)
    score, what = detection_score(d)
    agree = min(
        (g.agree for r, t in zip(ref, test) for g in aligned("fusion_decoder", r, t, precision)[1].values()),
        default=1.0,
    )
    what = f"detections {what} (max score delta {d['score_delta_max']:.3g}), rows agreeing {agree:.1%}"
    return Measurement(score, what)


def _normalised_error(name: str, ref: np.ndarray, got: np.ndarray, precision: str) -> tuple[float, str]:
    if ref.dtype.kind in "biu":
        bad = int((ref != got).sum())
        return (float(bad) * 1e3, f"{name}: {bad} of {ref.size} differ") if bad else (0.0, "")
    s, what = judged_error(ref, got, tolerance_for(precision, name))
    return s, f"{name}: {what}"


def choose_fp32_nodes(
    model32: onnx.ModelProto,
    graph: str,
    spec32: GraphSpec,
    spec16: GraphSpec,
    cases: list[Case],
    log: Callable[[str], None] = print,
    judge: Callable[[onnx.ModelProto], Measurement] | None = None,
) -> tuple[dict[str, str], list[dict]]:
    """({node: reason} to keep in FP32, per-group decisions for the manifest). `judge` measures a
    candidate FP16 graph as validation judges it, through the chain (`chain_judge`); default: the
    graph alone on its cases (`measure`)."""
    groups = candidate_groups(model32, spec32)
    keep_groups = dict(groups)
    guard = always_fp32(model32)
    judge = judge or (lambda m16: measure(m16, graph, spec16, cases))

    def trial(gs: dict[str, set[str]]) -> Measurement:
        m = judge(convert_to_fp16(model32, spec16, set().union(*gs.values()) if gs else set()))
        release_free_heap()  # the trial's sessions and candidate graph, freed
        return m

    m_all = trial(keep_groups)
    decisions = [
        {
            "group": "all candidates FP32",
            "nodes": sum(len(g) for g in groups.values()),
            "measured": m_all.describe(),
        }
    ]
    log(f"    fp16 {graph}: all {len(groups)} candidate groups FP32 -> {m_all.describe()}")
    for name in sorted(groups, key=lambda g: len(groups[g])):
        trial_groups = {k: v for k, v in keep_groups.items() if k != name}
        m = trial(trial_groups)
        # FP16 when the graph still meets the tolerance (or is no worse than with every candidate in FP32,
        # when even that misses it) and the group adds little error of its own.
        growth_ok = m.score <= max(m_all.score * GROWTH_LIMIT, m_all.score + GROWTH_SLACK)
        to_fp16 = growth_ok and m.score <= max(1.0, m_all.score * NOISE_MARGIN)
        log(
            f"    fp16 {graph}: {name} ({len(groups[name])} nodes) in FP16 -> {m.describe()}: "
            f"{'FP16' if to_fp16 else 'stays FP32'}"
        )
        decisions.append(
            {
                "group": name,
                "nodes": len(groups[name]),
                "measured_in_fp16": m.describe(),
                "decision": "fp16" if to_fp16 else "fp32",
            }
        )
        if to_fp16:
            keep_groups = trial_groups
    keep = {}
    for name, nodes in keep_groups.items():
        reason = next((d["measured_in_fp16"] for d in decisions if d["group"] == name), "")
        for n in nodes:
            keep.setdefault(n, f"{name}: in FP16 {reason}")
    for n, why in guard.items():
        keep.setdefault(n, why)
    return keep, decisions


def upstream_outputs(
    cases: dict[str, list[Case]],
    models: dict[str, onnx.ModelProto],
    specs: dict[str, GraphSpec],
    base: list[Case] | None = None,
) -> list[Case]:
    """The decoder's cases (default: cases[DECODER]; else `base`) with its feature inputs from `models`
    (upstream graphs in reduced precision, each on its own torch FP32 inputs of each frame, `specs`
    their interfaces), as their chain runs."""
    runners = {g: trial_runner(g, m) for g, m in models.items()}
    out = []
    for i, case in enumerate(base or cases[DECODER]):
        inputs = dict(case.inputs)
        for g, run in runners.items():
            up = cases[g][i].inputs
            feeds = {t.name: np.ascontiguousarray(up[t.name], dtype=t.dtype) for t in specs[g].inputs}
            inputs.update({n: v for n, v in run(feeds).items() if n in inputs})
        out.append(Case(inputs, case.outputs))
    return out


def trial_runner(
    graph: str, model: onnx.ModelProto
) -> Callable[[dict[str, np.ndarray]], dict[str, np.ndarray]]:
    """feeds -> {output: array} of a candidate graph on ONNX Runtime (validation's session set-up); a
    PER_VIEW graph runs one view at a time (its leading axis made free) and its outputs are stacked."""
    if graph not in PER_VIEW:
        sess = _session(model)
        names = [o.name for o in sess.get_outputs()]
        return lambda feeds: dict(zip(names, sess.run(names, feeds)))
    with _free_leading_axis(model):
        sess = _session(model)
    names = [o.name for o in sess.get_outputs()]

    def run(feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        views = len(next(iter(feeds.values())))
        per_view = [sess.run(names, {k: v[i : i + 1] for k, v in feeds.items()}) for i in range(views)]
        # each (1, ...) -> (N_cam, ...)
        return {n: np.concatenate([outs[j] for outs in per_view]) for j, n in enumerate(names)}

    return run


@contextmanager
def _free_leading_axis(model: onnx.ModelProto) -> Iterator[None]:
    """The model with the leading axis of its inputs and outputs symbolic ("views") and no recorded
    intermediate shapes, while the block runs; put back as it was afterwards (candidates are large:
    edited in place, not copied)."""
    ends = [*model.graph.input, *model.graph.output]
    saved = [onnx.TensorShapeProto.Dimension() for _ in ends]
    infos = [onnx.ValueInfoProto() for _ in model.graph.value_info]
    for info, v in zip(infos, model.graph.value_info):
        info.CopyFrom(v)
    for keep, v in zip(saved, ends):
        keep.CopyFrom(v.type.tensor_type.shape.dim[0])
        v.type.tensor_type.shape.dim[0].Clear()
        v.type.tensor_type.shape.dim[0].dim_param = "views"
    del model.graph.value_info[:]
    try:
        yield
    finally:
        for keep, v in zip(saved, ends):
            v.type.tensor_type.shape.dim[0].CopyFrom(keep)
        model.graph.value_info.extend(infos)


def chain_judge(
    graph: str,
    cases: dict[str, list[Case]],
    done16: dict[str, onnx.ModelProto],
    decoder32: onnx.ModelProto,
    specs32: dict[str, GraphSpec],
    specs16: dict[str, GraphSpec],
) -> Callable[[onnx.ModelProto], Measurement]:
    """The FP16 chain's verdict on a candidate graph of `graph`: detection level (`_detection_score`),
    the decoder carrying its own memory over the frames. An upstream candidate runs with the FP16
    graphs chosen before it (`done16`) into the FP32 decoder; a decoder candidate runs on the chosen
    FP16 upstream graphs' features, as the FP16 chain of validation runs."""

    chosen = upstream_outputs(cases, done16, specs16)  # the decoder's inputs from the chosen graphs

    def judge(m16: onnx.ModelProto) -> Measurement:
        if graph == DECODER:
            return measure(m16, graph, specs16[graph], chosen)
        m = measure(
            decoder32, DECODER, specs32[DECODER], upstream_outputs(cases, {graph: m16}, specs16, chosen)
        )
        return Measurement(m.score, f"through the FP32 decoder: {m.worst}")

    return judge
