"""The validation as text: `format_summary` gives one table per precision (graph, worst metric against
its tolerance, PASS/FAIL, detection agreement) and `format_verdict` the one verdict line: what
`sparc-export` prints. `format_checks` / `format_detection` give every output row: the validation
report file (validation.txt in the export) and `sparc-export --verbose`."""

from __future__ import annotations

from sparc.export.checks import ORT_SOURCE, OutputCheck, Report
from sparc.export.tolerance import DETECTION_TOLERANCE
from sparc.spec import GRAPH_NAMES


def _fmt(x, spec=".2e") -> str:
    return "-" if x is None else format(x, spec)


def format_checks(checks: list[OutputCheck]) -> str:
    """Optimum-style table: one line per graph output."""
    lines = []
    header = f"  {'':3}{'output':16}{'shape':18}{'max abs':>10}{'max rel':>10}{'cosine':>10}  {'tolerance':28}result"
    current = None
    for c in checks:
        key = (c.source, c.graph)
        if key != current:
            lines.append(f"Validating {c.graph} [{c.source}]:")
            lines.append(header)
            current = key
        mark = "✓" if c.passed else "✗"
        vals = (
            f"{'mismatch ' + str(c.mismatches):>20}{'':>10}"
            if c.mismatches is not None
            else f"{_fmt(c.max_abs):>10}{_fmt(c.max_rel):>10}{_fmt(c.cosine, '.6f'):>10}"
        )
        verdict = ("PASS" if c.passed else "FAIL") + ("" if c.gating else " (not gating)")
        note = f"  {c.note}" if c.note else ""
        lines.append(f"  [{mark}]{c.output:16}{str(c.shape):18}{vals}  {c.tol:28}{verdict}{note}")
    return "\n".join(lines)


def format_detection(d: dict) -> str:
    verdict = ("PASS" if d["passed"] else "FAIL") + ("" if d.get("gating", True) else " (not gating)")
    return (
        f"Detections [{d['source']}]: {d['detections']} torch fp32 detections, matched "
        f"{d['matched']:.1%}, centre dist mean {d['centre_m_mean']:.3g} m p95 {d['centre_m_p95']:.3g} m "
        f"max {d['centre_m_max']:.3g} m, "
        f"score delta mean {d['score_delta_mean']:.3g} p99 {d['score_delta_p99']:.3g} "
        f"max {d['score_delta_max']:.3g} "
        f"(tol {d['tol']}) {verdict}"
    )


def detection_failure(d: dict) -> str:
    """The detection-level criteria `d` misses, e.g. "score delta p99 0.031 (max 0.02)"."""
    tol, out = d.get("tolerance", DETECTION_TOLERANCE), []
    if d["matched"] < tol["matched"]:
        out.append(f"matched {d['matched']:.1%} (min {tol['matched']:.0%})")
    if d["centre_m_p95"] > tol.get("centre_m_p95", float("inf")):
        out.append(f"centre p95 {d['centre_m_p95']:.3g} m (max {tol['centre_m_p95']} m)")
    if d["score_delta_p99"] > tol.get("score_p99", float("inf")):
        out.append(f"score delta p99 {d['score_delta_p99']:.3g} (max {tol['score_p99']})")
    return "; ".join(out) or "within tolerance"


def _gating_detection(report: Report, precision: str) -> dict | None:
    return next(
        (d for d in report.detection if d.get("precision") == precision and d.get("gating", True)), None
    )


def summary_rows(report: Report, precision: str) -> list[dict]:
    """One row per graph of `precision`: the worst gating check (error against its tolerance), the
    verdict over the graph's gating checks (the decoder's with its detection-level gate) and, for the
    decoder, the detection agreement of the ONNX Runtime chain."""
    rows = []
    for graph in GRAPH_NAMES:
        checks = [c for c in report.checks if c.precision == precision and c.graph == graph]
        if not checks:
            continue
        judged = [c for c in checks if c.gating]
        # Nothing of this graph gates (a reduced-precision graph judged through the decoder's detections):
        # show ONNX Runtime's own worst row, never an informational torch autocast row.
        shown = judged or [c for c in checks if c.source.startswith(ORT_SOURCE)] or checks
        worst = max(shown, key=lambda c: c.score)
        passed = all(c.passed for c in judged)
        det = _gating_detection(report, precision) if graph == GRAPH_NAMES[-1] else None
        what = f"{worst.output}: {worst.worst}"
        if det is not None:
            if worst.passed and not det["passed"]:  # the tensors pass: name what failed the detections
                what = f"detections: {detection_failure(det)}"
            passed = passed and det["passed"]
        rows.append(
            {
                "graph": graph,
                "worst": what,
                "score": worst.score,
                "passed": passed,
                "detection": det,
                "informational_outside": sum(not c.passed for c in checks if not c.gating),
                "gates": bool(judged) or det is not None,  # False: nothing of it gates (see `shown`)
            }
        )
    return rows


def format_summary(report: Report, precision: str, report_file: str = "the report file") -> str:
    """The table `sparc-export` prints for one precision: one row per graph, then (for FP16) the
    informational torch-autocast line; every output row is in the report file (format_checks)."""
    head = (
        f"  {'graph':17}{'worst metric (against its tolerance)':52}{'result':8}"
        f"{'dets matched':>14}{'centre p95':>12}{'score Δ p99':>13}"
    )
    lines = [f"{precision}: onnxruntime {precision} vs torch fp32", head]
    informational = ungated = 0
    for r in summary_rows(report, precision):
        d = r["detection"]
        det = (
            (
                f"{d['matched']:>8.1%} ({d['detections']})".rjust(14) + f"{d['centre_m_p95']:>10.3g} m"
                f"{d['score_delta_p99']:>13.3g}"
            )
            if d
            else f"{'-':>14}{'-':>12}{'-':>13}"
        )
        verdict = ("PASS" if r["passed"] else "FAIL") if r["gates"] else "info"
        lines.append(f"  {r['graph']:17}{r['worst'][:51]:52}{verdict:8}{det}")
        ungated += not r["gates"]
        informational += r["informational_outside"]
    for d in report.detection:
        if d.get("precision") == precision and not d.get("gating", True):
            lines.append(
                f"  info, not gating: {d['source']}: detections matched {d['matched']:.1%}, centre p95 "
                f"{d['centre_m_p95']:.3g} m, score delta p99 {d['score_delta_p99']:.3g} "
                f"(max {d['score_delta_max']:.3g})"
            )
    if ungated:
        lines.append(
            "  info: a graph whose result reads info has no gating output at this precision; it is judged "
            "through the decoder's detections"
        )
    if informational:
        lines.append(
            f"  info, not gating: {informational} output rows outside their tolerance (memory state, "
            f"chained tensors, torch autocast, counters), judged through the detections; see {report_file}"
        )
    return "\n".join(lines)


def format_verdict(report: Report, precisions) -> str:
    """The one verdict line."""
    failed = sorted(
        {f"{c.precision} {c.graph}" for c in report.checks if c.gating and not c.passed}
        | {
            f"{d.get('precision', '?')} detections"
            for d in report.detection
            if d.get("gating", True) and not d["passed"]
        }
    )
    if not failed:
        return f"validation PASSED: the {' and '.join(precisions)} graphs reproduce the torch model within tolerance"
    return (
        "VALIDATION FAILED: the exported graphs do not reproduce the torch model within tolerance: "
        + ", ".join(failed)
    )


def failure_reason(report: Report, precision: str) -> str:
    """Why `precision` failed validation, one clause per failed graph or detection record, e.g.
    "fusion_decoder detections: matched 85.0% (min 90%)"; "" when it passed."""
    out = []
    for c in report.checks:
        if c.precision == precision and c.gating and not c.passed:
            out.append(f"{c.graph} {c.output}: {c.worst}")
    for d in report.detection:
        if d.get("precision") == precision and d.get("gating", True) and not d["passed"]:
            out.append(f"detections [{d['source']}]: {detection_failure(d)}")
    return "; ".join(dict.fromkeys(out))


def format_outcome(published: list[str], failed: dict[str, str]) -> str:
    """The line that says which rungs an export publishes and which failed, with each reason."""
    if not failed:
        return f"published: {' '.join(published)}"
    why = "; ".join(f"{p}: {r}" for p, r in failed.items())
    if not published:
        return f"nothing published (fp32 failed): {why}"
    return f"published: {' '.join(published)}; NOT published (failed): {why}"
