"""What `--precision best` runs per graph: among every (runner, precision) that passed validation, the
one measured fastest on this machine.

The candidates of a graph are the export's passing records (`Manifest.backend_validation`: ONNX Runtime
CPU's from the validation chains, OpenVINO's from `sparc-export --backends openvino`), restricted to the
runners the backend may use (`RUNNERS`): `--backend ort` runs ONNX Runtime only (the edge path needs
no OpenVINO); `--backend openvino` runs OpenVINO and ONNX Runtime, whichever is faster per graph (the
OpenVINO backend already ran a graph OpenVINO failed in ONNX Runtime). The warm-up times every
candidate of a graph with more than one on the stored check frame, on this CPU, once (cached;
`backends/warmup.py`); the export's times stand only where it cannot (an export without check frames).

`choose` per runner keeps fp32 unless another precision is BEST_MARGIN faster (`fastest_passed`: one
validation run's timing is noisy, and fp32 keeps what the time does not show), then takes the fastest
runner by time, without a margin: `best` is never slower than the single configuration measured fastest.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from sparc.runtime.engine.backends.base import best_candidates, fastest_passed
from sparc.spec import GRAPH_NAMES, feature_dtype

ORT, OPENVINO = "ort", "openvino"  # the manifest's backend_validation keys and the plans' runners
# Which runners `best` may pick a graph's configuration from, per --backend.
RUNNERS: dict[str, tuple[str, ...]] = {ORT: (ORT,), OPENVINO: (OPENVINO, ORT)}
# Which exported graph an OpenVINO precision reads (else fp32); ONNX Runtime reads its own precision's.
OPENVINO_SOURCE = {"int8": "int8"}
EXPORT, WARMUP = "export", "warm-up"  # where a candidate's time was measured


@dataclass(frozen=True)
class Candidate:
    """One way to run a graph that passed validation, and its time per call."""

    runner: str  # ORT or OPENVINO
    precision: str
    ms: float
    measured: str = EXPORT  # EXPORT (the export machine) or WARMUP (this CPU, at run start)

    def to_dict(self) -> dict:
        return {
            "runner": self.runner,
            "precision": self.precision,
            "ms": round(self.ms, 2),
            "measured": self.measured,
        }


def candidates(manifest, graph: str, runners: tuple[str, ...]) -> list[Candidate]:
    """The passing (runner, precision) records of `graph` among `runners`, with the export's times.
    ONNX Runtime: only precisions whose graphs hand on FP32 features (ORT CPU computes fp16 graphs in
    FP32, never faster) and `best_candidates`; OpenVINO: `best_candidates` of the graph files it reads."""
    out = []
    for runner in runners:
        records = manifest.backend_validation(runner).get(graph, {})
        if runner == ORT:
            allowed = best_candidates(manifest, graph, [p for p in records if feature_dtype(p) == "float32"])
        else:
            allowed = best_candidates(manifest, graph, records, OPENVINO_SOURCE)
        for p in allowed:
            r = records[p]
            if r.get("passed") and isinstance(r.get("ms"), (int, float)):
                out.append(Candidate(runner, p, float(r["ms"])))
    return out


def choose(cands: list[Candidate]) -> Candidate | None:
    """The candidate `best` runs: per runner `fastest_passed` (fp32 unless another precision is more
    than BEST_MARGIN faster), then the fastest of those; None without candidates."""
    per_runner = []
    for runner in dict.fromkeys(c.runner for c in cands):
        mine = {c.precision: c for c in cands if c.runner == runner}
        p = fastest_passed({k: {"passed": True, "ms": c.ms} for k, c in mine.items()})
        per_runner.append(mine[p])
    return min(per_runner, key=lambda c: c.ms, default=None)


def retimed(cands: list[Candidate], measure: Callable[[Candidate], float | None]) -> list[Candidate]:
    """The candidates with their times measured now (`measure`: ms on this CPU, None where it cannot
    time one: that candidate keeps the export's time)."""
    out = []
    for c in cands:
        ms = measure(c)
        out.append(c if ms is None else Candidate(c.runner, c.precision, float(ms), WARMUP))
    return out


def plan_step(chosen: Candidate, cands: list[Candidate], why: str) -> dict:
    """A backend plan's entry of one graph: runner, precision, the reason and every candidate timed."""
    others = ", ".join(f"{c.runner}/{c.precision} {c.ms:.1f}" for c in sorted(cands, key=lambda c: c.ms))
    return {
        "runner": chosen.runner,
        "precision": chosen.precision,
        "reason": f"{why}: {chosen.ms:.1f} ms ({chosen.measured}; timed {others} ms)",
        "ms": round(chosen.ms, 2),
        "candidates": [c.to_dict() for c in cands],
    }


def best_plan(
    manifest, runners: tuple[str, ...], measure: Callable[[str, Candidate], float | None] | None = None
) -> dict[str, dict | None]:
    """Per graph the `plan_step` of the chosen candidate (None: no candidate passed). measure(graph,
    candidate): this CPU's time of a candidate, given when the warm-up re-times them."""
    out: dict[str, dict | None] = {}
    for g in GRAPH_NAMES:
        cands = candidates(manifest, g, runners)
        if measure is not None:
            cands = retimed(cands, lambda c, g=g: measure(g, c))
        chosen = choose(cands)
        why = "fastest measured on this CPU" if measure is not None else "fastest that passed"
        out[g] = None if chosen is None else plan_step(chosen, cands, why)
    return out
