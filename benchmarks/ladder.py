"""The precision ladder's verdicts: which configurations the export's validation lets the benchmark time.

Every (backend, precision) rung of `matrix.build_matrix` gets a `Verdict` from what `sparc-export`
recorded (its manifest) and what `prepare` learnt while exporting (precisions that failed validation and
were left out):

- `passed`: the graphs of the rung passed validation on that backend; timed;
- `not validated`: the graphs exist but nothing judged them (a `--quick-export`, or an export made without
  `--backends openvino`); timed, marked, and never counted as a speed-up;
- `failed validation`: a graph of the rung failed validation (ONNX Runtime: the precision was left out of the export;
  OpenVINO: its record in `backend_validation`); shown as such in the table, not timed;
- `not exported`: the export has no graphs for it (not asked for); shown, not timed;
- `baseline`: a torch configuration (torch eager FP32 is the reference of every agreement figure);
- `compile failed`: a torch.compile configuration whose stages did not compile; listed with torch's
  error, not timed;
- `emulated`: a configuration that needs native kernels this CPU lacks (torch.compile bf16 without
  AMX or AVX512-BF16), left out unless --backends names it; listed, not timed.

`best` runs, per graph, the fastest precision that passed on its backend, so it is timed whenever the
export has validated graphs; `ran_as` reads what each graph actually ran in from the worker's
`describe()`. The detection-level agreement with torch FP32 comes from the export's own validation
(ONNX Runtime chains); OpenVINO's export validation is per graph (tensors), and says so.
"""

from __future__ import annotations

from dataclasses import dataclass

from sparc.benchmarks.matrix import BenchConfig
from sparc.spec import GRAPH_NAMES

PASSED, NOT_VALIDATED, FAILED, NOT_EXPORTED, BASELINE = (
    "passed",
    "not validated",
    "failed validation",
    "not exported",
    "baseline",
)
COMPILE_FAILED, EMULATED = "compile failed", "emulated"
TIMED = (PASSED, NOT_VALIDATED, BASELINE)
# the exported graph precision an OpenVINO rung reads (runtime/engine/backends/openvino.py GRAPH_PRECISION)
OV_GRAPH_PRECISION = {"fp32": "fp32", "bf16": "fp32", "int8": "int8"}
SHORT = {"camera_backbone": "camera", "radar_encoder": "radar", "fusion_decoder": "decoder"}


@dataclass(frozen=True)
class Verdict:
    """What the export's validation says about one configuration."""

    status: str  # one of PASSED, NOT_VALIDATED, FAILED, NOT_EXPORTED, BASELINE
    detail: str  # why, in a few words (the failing graph and its worst metric for FAILED)
    agreement: str = "-"  # detection-level agreement with torch FP32 from the export's validation

    @property
    def timed(self) -> bool:
        return self.status in TIMED

    def to_dict(self) -> dict:
        return {"status": self.status, "detail": self.detail, "agreement": self.agreement}


def export_facts(manifest) -> dict:
    """The parts of a manifest the verdicts read: {"validated", "openvino", "agreement"}.

    openvino: {graph: {precision: {"passed", "worst", "ms"}}} (sparc-export --backends openvino);
    agreement: {graph precision: the ORT chain's gating detection-level check against torch FP32}."""
    validation = manifest.validation
    ov = {
        g: {p: {k: r.get(k) for k in ("passed", "worst", "ms")} for p, r in recs.items()}
        for g, recs in manifest.backend_validation("openvino").items()
    }
    agreement = {
        d["precision"]: {k: d.get(k) for k in ("matched", "detections", "centre_m_p95", "passed")}
        for d in validation.get("detection", [])
        if d.get("gating", True) and d.get("precision")
    }
    return {"validated": validation.get("passed") is True, "openvino": ov, "agreement": agreement}


def agreement_text(a: dict | None) -> str:
    if not a:
        return "-"
    return f"{a['matched']:.1%} of {a['detections']} matched, centre p95 {a['centre_m_p95']:.3g} m"


def verdict(c: BenchConfig, export) -> Verdict:
    """The verdict of `c` on `export` (a prepare.ExportInfo: precisions, failed, facts, mode)."""
    if c.is_torch:
        ref = c.backend == "torch-eager"
        return Verdict(
            BASELINE, "torch FP32 reference" if ref else "torch baseline", "reference" if ref else "-"
        )
    if c.worker_backend == "openvino":
        return _openvino(c.precision, export)
    return _ort(c.precision, export)


def _missing(precision: str, export) -> Verdict | None:
    """FAILED / NOT_EXPORTED when the export lacks `precision` graphs, else None."""
    if precision in export.failed:
        return Verdict(FAILED, f"{precision} failed validation at export: {export.failed[precision]}")
    if precision not in export.precisions:
        return Verdict(NOT_EXPORTED, f"no {precision} graphs in the export")
    return None


def _ort(precision: str, export) -> Verdict:
    facts = export.facts
    if precision == "best":
        status = PASSED if facts.get("validated") else NOT_VALIDATED
        return Verdict(status, "per graph the fastest precision that passed (the export's ORT CPU timings)")
    missing = _missing(precision, export)
    if missing:
        return missing
    if not facts.get("validated"):
        return Verdict(NOT_VALIDATED, f"{export.mode} export: graphs not validated")
    agreement = agreement_text(facts.get("agreement", {}).get(precision))
    return Verdict(PASSED, "passed export validation (tensors and detections)", agreement)


def _openvino(precision: str, export) -> Verdict:
    records = export.facts.get("openvino", {})
    if precision == "best":
        status = PASSED if records else NOT_VALIDATED
        return Verdict(status, "per graph the fastest OpenVINO precision that passed, else ORT fp32")
    missing = _missing(OV_GRAPH_PRECISION[precision], export)
    if missing:
        return missing
    mine = {g: records.get(g, {}).get(precision) for g in GRAPH_NAMES}
    if not records or any(r is None for r in mine.values()):
        return Verdict(
            NOT_VALIDATED, f"not validated on OpenVINO {precision} (sparc-export --backends openvino)"
        )
    unchecked = [f"{g}: {r['worst']}" for g, r in mine.items() if r["passed"] is None]
    if unchecked:  # e.g. bf16 exported on a CPU without native bf16
        return Verdict(NOT_VALIDATED, f"OpenVINO {precision}: " + "; ".join(unchecked[:1]))
    bad = [f"{g}: {r['worst']}" for g, r in mine.items() if not r["passed"]]
    if bad:
        return Verdict(FAILED, f"OpenVINO {precision} failed validation: " + "; ".join(bad))
    worst = mine[GRAPH_NAMES[-1]]["worst"]
    return Verdict(PASSED, f"passed OpenVINO {precision} validation (per graph)", f"tensors only: {worst}")


def ran_as(describe: dict) -> dict[str, str]:
    """{graph: "engine/precision"} of a worker's describe() (OpenVINO plans per graph)."""
    if "graphs" in describe:  # OpenVINO: {"runner", "precision", "reason"} per graph
        return {g: f"{s['runner']}/{s['precision']}" for g, s in describe["graphs"].items()}
    engine = describe.get("backend", "?")
    prec = describe.get("mode") or describe.get("precision", "?")
    return {g: f"{engine}/{prec}" for g in GRAPH_NAMES}


def best_agreement(ran: dict[str, str], export) -> str:
    """The agreement of a `best` row: the export's figure when every graph ran one ORT precision."""
    values = set(ran.values())
    if len(values) == 1 and next(iter(values)).startswith("ort/"):
        prec = next(iter(values)).partition("/")[2]
        return agreement_text(export.facts.get("agreement", {}).get(prec))
    return "-"


def ran_as_text(graphs: dict[str, str]) -> str:
    """ "all ort/fp32", or "camera=openvino/bf16 radar=... decoder=..." when the graphs differ."""
    values = set(graphs.values())
    if len(values) == 1:
        return f"all {values.pop()}"
    return " ".join(f"{SHORT.get(g, g)}={v}" for g, v in graphs.items())
