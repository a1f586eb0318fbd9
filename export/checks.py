"""The validation's records: one `OutputCheck` per graph output and source, the `Report` of an export
(checks, detection agreement, ONNX Runtime timings) and `ort_records`, the manifest's per-graph
ONNX Runtime verdicts."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sparc.spec import GRAPH_NAMES

ORT_SOURCE = "onnxruntime"  # how the ONNX Runtime rows' `source` begins (ort_records picks them by it)


@dataclass
class OutputCheck:
    """One graph output compared over all frames (worst frame)."""

    graph: str
    output: str
    source: str
    shape: tuple
    max_abs: float | None = None
    max_rel: float | None = None
    cosine: float | None = None
    mismatches: int | None = None  # integer / bool outputs
    tol: str = ""
    passed: bool = True
    gating: bool = True  # False: reported and judged, but does not fail the export
    note: str = ""
    precision: str = ""  # the precision under validation (the summary table it belongs to)
    score: float = 0.0  # worst error / allowed error over frames; <= 1 within tolerance
    worst: str = ""  # the judged metric at its worst, against its limit, e.g. "max abs 3e-05 (limit 1e-04)"

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


@dataclass
class Report:
    checks: list[OutputCheck] = field(default_factory=list)
    detection: list[dict] = field(default_factory=list)
    frames: str = ""
    # {precision: {graph: [ms per call]}}: ONNX Runtime CPU's times of each chain run (ort_records)
    timings: dict[str, dict[str, list[float]]] = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks if c.gating) and all(
            d["passed"] for d in self.detection if d.get("gating", True)
        )

    def precision_passed(self, precision: str) -> bool:
        """Whether every gating check and detection record of `precision` passed (its own rung); a
        record that names no precision counts for every rung."""
        return all(c.passed for c in self.checks if c.gating and c.precision == precision) and all(
            d["passed"]
            for d in self.detection
            if d.get("gating", True) and d.get("precision", precision) == precision
        )

    def to_dict(self) -> dict:
        return {
            "frames": self.frames,
            "passed": self.passed,
            "checks": [c.to_dict() for c in self.checks],
            "detection": self.detection,
        }


def ort_records(report: Report) -> dict[str, dict[str, dict]]:
    """{graph: {precision: {"passed", "ms", "worst"}}} of the ONNX Runtime chains, for the manifest's
    `backend_validation.ort` (where `--backend ort --precision best` reads them): a graph passed in a
    precision when its gating ONNX Runtime checks and that chain's detections passed. A graph whose
    checks in that precision are all diagnostics (INT8's tensor errors: the chain's detections are its
    verdict) passed when the chain did. ms is the median call after the first (which pays the one-time
    allocations)."""
    out: dict[str, dict[str, dict]] = {g: {} for g in GRAPH_NAMES}
    for prec, times in report.timings.items():
        ours = [c for c in report.checks if c.precision == prec and c.source.startswith(ORT_SOURCE)]
        chain_ok = all(
            d["passed"]
            for d in report.detection
            if d.get("precision") == prec and d.get("gating", True) and d["source"].startswith(ORT_SOURCE)
        )
        for g in GRAPH_NAMES:
            mine = [c for c in ours if c.graph == g]
            if g not in times or not mine:
                continue
            gating = [c for c in mine if c.gating]
            worst = max(gating or mine, key=lambda c: c.score)
            out[g][prec] = {
                "passed": chain_ok and all(c.passed for c in gating),
                "ms": float(np.median(times[g][1:] or times[g])),
                "worst": f"{worst.output}: {worst.worst}",
            }
    return out
