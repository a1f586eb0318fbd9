"""`OrtBackend`: the export's ONNX graphs in ONNX Runtime sessions (the edge path; no torch), and its "best"
plan: per graph the fastest precision that passed the export's ONNX Runtime validation, timed on this CPU
(`choice.best_plan`; re-timed by the warm-up where the CPU is not the export's)."""

from __future__ import annotations

import numpy as np

from sparc.runtime.engine.backends.base import Backend, bucket_slots
from sparc.runtime.engine.backends.choice import ORT, RUNNERS, best_plan
from sparc.runtime.engine.backends.custom_ops import kernel_plan
from sparc.runtime.engine.backends.ort_sessions import GraphSession, open_bucket_sessions, open_sessions
from sparc.runtime.engine.execution import CPU, ThreadBudget, cpu_cores, resolve_providers
from sparc.spec import GRAPH_NAMES

ORT_KEY = ORT  # the manifest's backend_validation key of ONNX Runtime CPU's per-graph timings
# The precisions this backend runs ("best": per graph the fastest that passed validation).
PRECISIONS = ("fp32", "fp16", "int8", "best")


def ort_plan(
    manifest, precision: str, providers: list[str], budget: ThreadBudget | None = None
) -> dict[str, dict]:
    """Per graph {"precision", "reason"} for ONNX Runtime. An explicit precision runs every graph.
    "best" on the CPU provider: per graph `choice.best_plan` among ONNX Runtime's passing records
    (`backend_validation.ort`, recorded by sparc-export's validation; precisions whose graphs hand on FP32
    features), re-timed on this CPU at `budget`'s threads where it is not the export's; fp32 without
    records or on another provider (nothing timed there)."""
    if precision != "best":
        return {g: {"precision": precision, "reason": "requested"} for g in GRAPH_NAMES}
    if providers != [CPU]:
        why = f"best on {providers[0]}: fp32 (the export's timings are ONNX Runtime CPU's)"
        return {g: {"precision": "fp32", "reason": why} for g in GRAPH_NAMES}
    from sparc.runtime.engine.backends.warmup import best_measure

    budget = budget or ThreadBudget(dict.fromkeys(GRAPH_NAMES, cpu_cores()))
    steps = best_plan(manifest, RUNNERS[ORT], best_measure(manifest, budget))
    out = {}
    for g, step in steps.items():
        if step is None:
            out[g] = {"precision": "fp32", "reason": "no ONNX Runtime timings in the manifest: fp32"}
        else:
            out[g] = {k: v for k, v in step.items() if k != "runner"}
    return out


class OrtBackend(Backend):
    """The export's ONNX graphs in ONNX Runtime sessions (providers and threads explicit)."""

    name = "ort"

    def __init__(
        self,
        manifest,
        precision: str = "fp32",
        providers: list[str] | None = None,
        budget: ThreadBudget | None = None,
        buckets_ahead: bool = True,
    ):
        """buckets_ahead: open every radar bucket's sessions now, else each at its first frame."""
        self.precision = precision
        self.providers = resolve_providers(providers)
        self.budget = budget or ThreadBudget({g: cpu_cores() for g in GRAPH_NAMES})
        self.plan = ort_plan(manifest, precision, self.providers, self.budget)
        per_graph = {g: s["precision"] for g, s in self.plan.items()}
        self.sessions: dict[str, GraphSession] = open_sessions(
            manifest, per_graph, self.providers, self.budget
        )
        self.buckets = open_bucket_sessions(manifest, per_graph, self.providers, self.budget, buckets_ahead)
        self.radar_buckets = tuple(self.buckets)
        self.specs = {g: s.spec for g, s in self.sessions.items()}
        self.kernel_plan = kernel_plan(manifest, self.providers)

    def run(self, graph: str, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        slots = bucket_slots(graph, feeds, self.buckets)
        return (self.sessions if slots is None else self.buckets[slots])[graph].run(feeds)

    def describe(self) -> dict:
        return {
            "backend": self.name,
            "precision": self.precision,
            "requested_providers": self.providers,
            "providers": {g: s.providers for g, s in self.sessions.items()},
            "graphs": {g: {"runner": self.name, **s} for g, s in self.plan.items()},
            "threads": self.budget.to_dict(),
            "custom_ops": self.kernel_plan,
            "radar_buckets": list(self.radar_buckets),
            "radar_buckets_opened": list(self.buckets.opened),
        }

    def label(self) -> str:
        """camera_backbone=ort/int8 radar_encoder=ort/fp32 ... (the latency report's title)."""
        return " ".join(f"{g}={self.name}/{s['precision']}" for g, s in self.plan.items())

    def close(self) -> None:
        self.sessions.clear()
        self.buckets.clear()


def _kernel_plan(manifest, providers: list[str]) -> dict[str, str]:
    from sparc.runtime.engine.backends import custom_ops as kernels

    return kernels.kernel_plan(manifest, providers)
