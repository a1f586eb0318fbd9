"""Export validation: ONNX Runtime against torch over consecutive frames, memory carried over.

Two runs per precision on the same preprocessed frames:
- same inputs (FP32): each graph on exactly the torch model's inputs of that graph, the torch chain's
  memory included (frames 1.. carry real memory through ego_delta, dt and the push), judged tightly
  (about 1e-4 absolute on boxes and scores);
- chain: the three graphs as the runtime runs them: features go from the camera and radar graphs into
  the decoder and each backend carries its own memory from frame to frame (ORT's new_mem_* feed ORT's
  next frame), judged end to end.
Per graph and output the worst frame's shape, max abs diff, max rel diff and cosine are compared with
a tolerance, optimum-style (tolerance.py).

Both backends run as deployed: torch through `sparc.reference.TorchReference` (the runtime's torch
backend), ONNX Runtime through the runtime's session factory (chains.py: `ort_runner`, the same kernel
and session set-up `sparc-run` uses). The records are in checks.py, the printed tables in summary.py;
this module compares the chains and re-exports those names for the export's modules.

Sources of numbers (printed with every table):
- "onnxruntime fp32" / "onnxruntime fp16": the exported graphs on ORT's CPU provider, against torch
  FP32. ORT's CPU provider computes most FP16 nodes in FP32 (it inserts casts), so these FP16
  numbers show FP16 storage rounding between nodes, not FP16 arithmetic.
- "torch fp16 autocast": the torch stage modules under CPU autocast to float16, against torch FP32:
  convolutions, matmuls and linear layers really compute in FP16 there (the rest stays FP32, and
  autocast does not keep the geometry layers FP32 as the FP16 graphs do). It is judged and printed;
  it measures the model's FP16 arithmetic fidelity, while the ORT rows judge the exported graphs
  (only ORT failures fail the export).
- detection level (fp16): each torch FP32 detection matched to a same-label detection of the FP16
  run by nearest centre; matched fraction, centre distance and score delta.

Top-k outputs (detections, the pushed memory) are ranked lists: their rows are matched row to row
(alignment.py). The detections are judged as users see them, at detection level (`detection_match`):
each torch detection matched to a same-label one by nearest centre, the matched fraction, centre p95
and score delta p99 against the judge's gate (FP32 same inputs: FP32_DETECTION_TOLERANCE, tight;
chains: DETECTION_TOLERANCE); rows near the top-k cut (score within `cut_band` of the k-th score) are
compared as a set, since a near-tie there may keep another row in either run. Their per-output rows
and the fraction of rows agreeing within tolerance are printed as diagnostics. The pushed memory is
judged through the detections it leads to in the chain over consecutive frames (MEMORY_OUTPUTS), in
every precision; its rows agreeing are printed, and it fails directly only when not finite.

What fails the export: FP32 same-input rows (tensors of the camera and radar features, the decoder's
detections); the detections of every precision's chain. The tensor rows of a reduced
precision's chain are diagnostics (unless non-finite): FP16 and INT8 are judged by their detections.
Report counters (`sparc.spec.COUNTER_OUTPUTS`: `views_dropped`) are compared exactly and printed,
never gating.
"""

from __future__ import annotations

import numpy as np

from sparc.export.alignment import ROW_GROUPS, GroupAgreement, aligned, match_rows
from sparc.export.chains import (
    VALIDATION_SESSION,
    VALIDATION_THREADS,
    Runner,
    ort_runner,
    run_chain,
    run_isolated,
)
from sparc.export.checks import ORT_SOURCE, OutputCheck, Report, ort_records
from sparc.export.summary import (
    detection_failure,
    format_checks,
    format_detection,
    format_summary,
    format_verdict,
    summary_rows,
)
from sparc.export.tolerance import (
    DETECTION_TOLERANCE,
    FP32_DETECTION_TOLERANCE,
    MATCH_RADIUS_M,
    MEMORY_OUTPUTS,
    NEAR_ZERO,
    ROW_AGREEMENT,
    TOLERANCES,
    Tolerance,
    cut_band,
    detection_tolerance,
    judged_error,
    metrics,
    tolerance_for,
)
from sparc.spec import COUNTER_OUTPUTS, GRAPH_NAMES, graph_specs

DECODER = GRAPH_NAMES[-1]
DETECTIONS = "detections"  # the decoder's detection-level row (output name in the tables)
DETECTION_OUTPUTS = ROW_GROUPS[DECODER][0][0]  # the ranked detection list: scores, labels, boxes, box_valid
NON_FINITE = 1e9  # judged_error's score of a tensor with non-finite values

__all__ = [
    "DETECTIONS",
    "DETECTION_TOLERANCE",
    "FP32_DETECTION_TOLERANCE",
    "NEAR_ZERO",
    "MEMORY_OUTPUTS",
    "ORT_SOURCE",
    "ROW_AGREEMENT",
    "ROW_GROUPS",
    "TOLERANCES",
    "VALIDATION_SESSION",
    "VALIDATION_THREADS",
    "GroupAgreement",
    "OutputCheck",
    "Report",
    "Runner",
    "Tolerance",
    "aligned",
    "compare_chains",
    "detection_failure",
    "detection_check",
    "detection_match",
    "detection_score",
    "format_checks",
    "format_detection",
    "format_summary",
    "format_verdict",
    "judged_error",
    "match_rows",
    "metrics",
    "ort_records",
    "ort_runner",
    "run_chain",
    "run_isolated",
    "summary_rows",
    "tolerance_for",
]


def compare_chains(
    cfg,
    ref: list[dict],
    test: list[dict],
    precision: str,
    source: str,
    gating: bool = True,
    judge: str | None = None,
    tensor_gating: bool = True,
) -> list[OutputCheck]:
    """Per graph and output: worst frame of `test` against `ref` with the tolerance set `judge`
    (a TOLERANCES key; default: the precision's). The decoder's detections (a ranked list) are judged
    at detection level (one "detections" row, `detection_check`); their per-output rows and their row
    agreement are diagnostics. tensor_gating=False: every other tensor row is a diagnostic too, unless
    it holds non-finite values (a reduced-precision chain, judged by its detections)."""
    judge = judge or precision
    specs = graph_specs(cfg, precision)
    checks = []
    for graph in GRAPH_NAMES:
        per_frame = [aligned(graph, r, t, judge) for r, t in zip(ref, test)]
        for spec in specs[graph].outputs:
            gate = gating and judge != "fp32-chain"
            gate = gate and spec.name not in COUNTER_OUTPUTS  # report counters: compared, never gating
            gate = gate and spec.name not in DETECTION_OUTPUTS  # judged by the "detections" row
            c = _check(graph, spec.name, source, judge, ref, per_frame, gate)
            if c.gating and (spec.name in MEMORY_OUTPUTS or not tensor_gating):
                c.gating = c.score >= NON_FINITE  # judged through the detections, unless non-finite
            c.precision = precision
            checks.append(c)
        if graph == DECODER:
            c = detection_check(cfg, ref, test, source, judge, gating and judge != "fp32-chain")
            c.precision = precision
            checks.append(c)
    return checks


def detection_check(cfg, ref: list[dict], test: list[dict], source: str, judge: str, gating: bool):
    """The decoder's detections as one OutputCheck: `detection_match` against the judge's gate."""
    d = detection_match(cfg, ref, test, source, gating, judge=judge)
    score, worst = detection_score(d)
    score = score if np.isfinite(score) else NON_FINITE  # non-finite scores or boxes
    c = OutputCheck(DECODER, DETECTIONS, source, (d["detections"],), tol=d["tol"], gating=gating)
    c.passed, c.score, c.worst = d["passed"], score, worst
    c.note = f"{d['excused']} rows near the top-k cut compared as a set" if d["excused"] else ""
    return c


def detection_score(d: dict) -> tuple[float, str]:
    """(error / allowed error, description) of a detection_match record: its worst criterion."""
    tol = d["tolerance"]
    parts = {"matched": (1.0 - d["matched"]) / max(1.0 - tol["matched"], 1e-12)}
    if "centre_m_p95" in tol:  # BOX_MATCH bounds the centre by its match radius instead
        parts["centre"] = d["centre_m_p95"] / tol["centre_m_p95"]
    if "score_p99" in tol:
        parts["score"] = d["score_delta_p99"] / tol["score_p99"]
    what = (
        f"matched {d['matched']:.1%}, centre p95 {d['centre_m_p95']:.3g} m, "
        f"score delta p99 {d['score_delta_p99']:.3g}"
    )
    return max(parts.values()), what


def _check(graph, name, source, precision, ref, per_frame, gating) -> OutputCheck:
    tol = tolerance_for(precision, name)
    r0 = ref[0][name]
    c = OutputCheck(graph, name, source, tuple(r0.shape), tol=tol.describe(), gating=gating)
    groups = [g[name] for _, g in per_frame if name in g]
    if r0.dtype.kind in "biu":
        c.mismatches = int(max((r[name] != t[name]).sum() for r, (t, _) in zip(ref, per_frame)))
        c.tol, c.passed = "exact", c.mismatches == 0
        c.score, c.worst = (
            (0.0, "exact") if c.passed else (1.0 + c.mismatches, f"{c.mismatches} differ (exact)")
        )
    else:
        ms = [metrics(r[name], t[name]) for r, (t, _) in zip(ref, per_frame)]
        c.max_abs, c.max_rel, c.cosine = max(m[0] for m in ms), max(m[1] for m in ms), min(m[2] for m in ms)
        c.score, c.worst = max(judged_error(r[name], t[name], tol) for r, (t, _) in zip(ref, per_frame))
        c.passed = c.score <= 1.0
    if groups and c.score < NON_FINITE:  # a top-k group: judged by the rows that agree after matching
        need = ROW_AGREEMENT[precision]
        agree, moved = min(g.agree for g in groups), max(g.moved for g in groups)
        c.passed = agree >= need
        c.tol += f"; rows agreeing >= {need:.0%}"
        c.note = f"rows agreeing {agree:.1%}" + (f", {moved} reordered" if moved else "")
        c.score, c.worst = (1.0 - agree) / (1.0 - need), f"rows agreeing {agree:.1%} (min {need:.0%})"
    return c


def _valid(outs: dict) -> tuple[np.ndarray, ...]:
    """(boxes, labels, scores) of the valid detections of one frame."""
    keep = outs["box_valid"].astype(bool)
    return outs["boxes"][keep], outs["labels"][keep], outs["scores"][keep]


def _match_frame(
    r: dict,
    t: dict,
    band: float,
    min_score: float = 0.0,
    radius: float = MATCH_RADIUS_M,
    near_radius: float = MATCH_RADIUS_M,
):
    """One frame's detections matched greedily (torch's scoring above `min_score` by descending score;
    same label, nearest centre within `radius`). Rows near the top-k cut (score within `band` of the
    list's k-th score) are compared as a set: a torch row there left unmatched is excused by a row of `t`
    there left unmatched (the two runs kept different near-ties); every other unmatched row counts
    against the match. A torch row near the cut matches only within `near_radius` (the gate's centre
    limit): the other run may hold another query there, and a neighbour's box 0.6 m away is a near-tie
    kept instead, not the same box moved (seeded random-init small, FP16: every score within 0.01 of the
    cut, centre p95 0.61 m of such neighbours)."""
    rb, rl, rs = _valid(r)
    above = rs > min_score
    rb, rl, rs = rb[above], rl[above], rs[above]
    tb, tl, ts = _valid(t)
    used, hit = np.zeros(len(tb), dtype=bool), np.zeros(len(rb), dtype=bool)
    dists, sdelta = [], []
    near_r = rs <= float(r["scores"].min()) + band  # (valid rows,): near the cut of torch's list
    near_t = ts <= float(t["scores"].min()) + band
    for i in np.argsort(-rs, kind="stable"):
        cand = np.where((tl == rl[i]) & ~used)[0]
        if not len(cand):
            continue
        d = np.linalg.norm(tb[cand, :3] - rb[i, :3], axis=1)
        j = cand[int(np.argmin(d))]
        if d.min() <= (near_radius if near_r[i] else radius):
            used[j] = hit[i] = True
            dists.append(float(d.min()))
            sdelta.append(abs(float(ts[j] - rs[i])))
    excused = min(int((~hit & near_r).sum()), int((~used & near_t).sum()))
    return {
        "total": len(rb) - excused,
        "matched": int(hit.sum()),
        "excused": excused,
        "dists": dists,
        "sdelta": sdelta,
    }


def detection_match(
    cfg,
    ref: list[dict],
    test: list[dict],
    source: str,
    gating: bool = True,
    precision: str = "",
    judge: str | None = None,
) -> dict:
    """Detection-level agreement of `test` with `ref` over frames (valid detections of `ref`), against
    the detection gate of `judge` (detection_tolerance; default: the chain's, DETECTION_TOLERANCE).
    Rows near the top-k cut (within the judge's cut_band of the k-th score) are compared as a set."""
    judge = judge or (precision if precision in ("fp16", "int8") else "fp32-chain")
    tol = detection_tolerance(judge)
    radius = tol.get("radius_m", MATCH_RADIUS_M)
    where = (tol.get("min_score", 0.0), radius, min(radius, tol.get("centre_m_p95", radius)))
    frames = [_match_frame(r, t, cut_band(judge), *where) for r, t in zip(ref, test)]
    total, matched = sum(f["total"] for f in frames), sum(f["matched"] for f in frames)
    dists = [x for f in frames for x in f["dists"]]
    sdelta = [x for f in frames for x in f["sdelta"]]
    frac = matched / total if total else 1.0
    out = {
        "source": source,
        "detections": sum(len(_valid(r)[0]) for r in ref),
        "matched": frac,
        "excused": sum(f["excused"] for f in frames),
        "centre_m_mean": float(np.mean(dists)) if dists else 0.0,
        "centre_m_p95": float(np.percentile(dists, 95)) if dists else 0.0,
        "centre_m_max": float(np.max(dists)) if dists else 0.0,
        "score_delta_mean": float(np.mean(sdelta)) if sdelta else 0.0,
        "score_delta_p99": float(np.percentile(sdelta, 99)) if sdelta else 0.0,
        "score_delta_max": float(np.max(sdelta)) if sdelta else 0.0,
        "gating": gating,
        "precision": precision,
        "judge": judge,
    }
    finite = all(np.isfinite(t[k]).all() for t in test for k in ("scores", "boxes"))
    out["passed"] = bool(
        finite
        and frac >= tol["matched"]
        and out["centre_m_p95"] <= tol.get("centre_m_p95", np.inf)
        and out["score_delta_p99"] <= tol.get("score_p99", np.inf)
    )
    out["tolerance"] = dict(tol)
    out["tol"] = describe_detection_tolerance(tol)
    return out


def describe_detection_tolerance(tol: dict) -> str:
    """ "matched>=90%, centre p95<=0.2 m, score delta p99<=0.02" (or the BOX_MATCH form)."""
    if "min_score" in tol:
        return (
            f"boxes scoring >{tol['min_score']:g} matched>={tol['matched']:.0%} "
            f"(same class, centre within {tol['radius_m']:g} m)"
        )
    return (
        f"matched>={tol['matched']:.0%}, centre p95<={tol['centre_m_p95']:g} m, "
        f"score delta p99<={tol['score_p99']:g}"
    )
