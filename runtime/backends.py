"""The two ways to run the three stages, behind one small interface.

`Backend.run(graph, feeds)` takes numpy arrays named as in `sparc.spec` and returns the graph's
outputs by spec name, whatever runs underneath:

- `OrtBackend`: the exported ONNX graphs in ONNX Runtime (the edge path; no torch);
- `OpenVinoBackend` (runtime/openvino.py): the FP32 graphs compiled by OpenVINO for the CPU, f32 or
  bf16 per graph as validated (imported only when chosen: the `openvino` extra);
- `TorchBackend`: the torch stage modules of the checkpoint the export came from, on the same
  preprocessed arrays, so reference detections and timings come from the same frames. torch is
  imported only when this backend is built.

Radar shape buckets: a backend lists in `radar_buckets` the radar slot counts below max_radar_points it
can run the radar encoder and decoder at (the export's buckets), and `run` picks the
graph by the slot count of the feeds' `radar_valid` (`bucket_slots`), so the radar preprocessing alone
decides which bucket a frame uses.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from pathlib import Path

import numpy as np

from sparc.runtime.errors import SparcRuntimeError
from sparc.runtime.manifest import file_sha256
from sparc.runtime.sessions import (
    CPU,
    GraphSession,
    ThreadBudget,
    cpu_cores,
    open_bucket_sessions,
    open_sessions,
    resolve_providers,
)
from sparc.spec import BUCKET_GRAPHS, GRAPH_NAMES, GraphSpec, feature_dtype, graph_specs

BACKENDS = ("ort", "openvino", "torch")
ORT_KEY = "ort"  # the manifest's backend_validation key of ONNX Runtime CPU's per-graph timings

# "best" takes another precision over a passing fp32 only when its recorded time is this much lower: one
# validation run's timing is noisy (3 frames; a graph timed 11.4 vs 11.9 ms against itself), and fp32 keeps
# what the time does not show, such as the native OpenVINO ops of the custom-op graph (the radar buckets
# are kept by `best_candidates`).
BEST_MARGIN = 0.1


class BackendError(SparcRuntimeError, RuntimeError):
    """A backend cannot be built (missing torch, checkpoint, precision); the message says what to do."""


class Backend(ABC):
    """Runs camera_backbone / radar_encoder / fusion_decoder on spec-named numpy arrays."""

    name: str = ""
    precision: str = "fp32"
    specs: dict[str, GraphSpec]
    radar_buckets: tuple[int, ...] = ()  # radar slot counts below max_radar_points it also runs

    @abstractmethod
    def run(self, graph: str, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Outputs of `graph` by spec name; feeds may hold extra arrays (only the graph's are used)."""

    def describe(self) -> dict:
        """What runs, for the report (backend, precision, providers/device, threads)."""
        return {"backend": self.name, "precision": self.precision}

    def close(self) -> None:  # noqa: B027 - optional hook, nothing to release by default
        """Releases sessions or models."""


def fastest_passed(records: dict[str, dict], allowed=None) -> str | None:
    """The precision "best" runs one graph in, from its validation records {precision: {"passed", "ms"}}
    (only those in `allowed`, when given): the fastest that passed, fp32 unless another is more than
    BEST_MARGIN faster; None when none passed."""
    passed = sorted(
        (r["ms"], p) for p, r in records.items() if r.get("passed") and (allowed is None or p in allowed)
    )
    if not passed:
        return None
    fp32 = records.get("fp32", {})
    if fp32.get("passed") and passed[0][0] > fp32["ms"] * (1.0 - BEST_MARGIN):
        return "fp32"
    return passed[0][1]


def best_candidates(manifest, graph: str, precisions, graph_precision=None) -> list[str]:
    """The precisions "best" may pick for `graph` (graph_precision: which exported graph a runtime
    precision reads, default itself): not one whose graph is the FP32 graph again (an int8 slot in which
    the export quantised nothing: its timing differs from fp32's only by noise), and for the radar bucket
    graphs not one that lacks fp32's radar buckets (the validation times full-size graphs, so it cannot
    show what the buckets save: measured, the decoder at full size 371 vs 279 ms bucketed)."""
    source = graph_precision or {}
    out = []
    for p in precisions:
        src = source.get(p, p)
        if src == "int8" and not int8_quantised(manifest, graph):
            continue
        if graph in BUCKET_GRAPHS and "fp32" in manifest.precisions and src in manifest.precisions:
            if set(manifest.radar_buckets("fp32")) - set(manifest.radar_buckets(src)):
                continue
        out.append(p)
    return out


def int8_quantised(manifest, graph: str) -> bool:
    """Whether the export's int8 graph of `graph` has INT8 nodes (its INT8 decisions' chosen op types);
    True where the manifest does not say."""
    decisions = manifest.data.get("validation", {}).get("int8_decisions", {}).get(graph) or []
    chosen = next((d for d in decisions if d.get("group") == "chosen"), None)
    return chosen is None or bool(chosen.get("op_types"))


def ort_plan(manifest, precision: str, providers: list[str]) -> dict[str, dict]:
    """Per graph {"precision", "reason"} for ONNX Runtime. An explicit precision runs every graph.
    "best" on the CPU provider: per graph `fastest_passed` of the export's ONNX Runtime timings
    (`backend_validation.ort`, recorded by sparc-export's validation), among the precisions whose graphs
    hand on FP32 features (fp32, int8: ORT CPU computes the fp16 graphs in FP32, never faster, and they
    hand on float16) and `best_candidates`; fp32 without records or on another provider (nothing timed
    there)."""
    if precision != "best":
        return {g: {"precision": precision, "reason": "requested"} for g in GRAPH_NAMES}
    records = manifest.backend_validation(ORT_KEY)
    if providers != [CPU]:
        why = f"best on {providers[0]}: fp32 (the export's timings are ONNX Runtime CPU's)"
        return {g: {"precision": "fp32", "reason": why} for g in GRAPH_NAMES}
    fp32_features = [p for p in manifest.precisions if feature_dtype(p) == "float32"]
    out = {}
    for g in GRAPH_NAMES:
        rec = records.get(g, {})
        p = fastest_passed(rec, best_candidates(manifest, g, fp32_features))
        if p is None:
            out[g] = {"precision": "fp32", "reason": "no ONNX Runtime timings in the manifest: fp32"}
        else:
            out[g] = {"precision": p, "reason": f"fastest that passed: {rec[p]['ms']:.1f} ms"}
    return out


def bucket_slots(graph: str, feeds: dict, buckets) -> int | None:
    """The radar bucket (slot count) a BUCKET_GRAPHS graph runs for these feeds: the length of
    `radar_valid` when it is one of `buckets`, else None (the full-size graph, whose feed check
    names a wrong shape)."""
    if graph not in BUCKET_GRAPHS:
        return None
    slots = getattr(feeds.get("radar_valid"), "shape", (None,))[:1]
    return slots[0] if slots and slots[0] in buckets else None


class OrtBackend(Backend):
    """The export's ONNX graphs in ONNX Runtime sessions (providers and threads explicit)."""

    name = "ort"

    def __init__(
        self,
        manifest,
        precision: str = "fp32",
        providers: list[str] | None = None,
        budget: ThreadBudget | None = None,
    ):
        self.precision = precision
        self.providers = resolve_providers(providers)
        self.budget = budget or ThreadBudget({g: cpu_cores() for g in GRAPH_NAMES})
        self.plan = ort_plan(manifest, precision, self.providers)
        per_graph = {g: s["precision"] for g, s in self.plan.items()}
        self.sessions: dict[str, GraphSession] = open_sessions(
            manifest, per_graph, self.providers, self.budget
        )
        self.buckets = open_bucket_sessions(manifest, per_graph, self.providers, self.budget)
        self.radar_buckets = tuple(self.buckets)
        self.specs = {g: s.spec for g, s in self.sessions.items()}
        self.kernel_plan = _kernel_plan(manifest, self.providers)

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
        }

    def label(self) -> str:
        """camera_backbone=ort/int8 radar_encoder=ort/fp32 ... (the latency report's title)."""
        return " ".join(f"{g}={self.name}/{s['precision']}" for g, s in self.plan.items())

    def close(self) -> None:
        self.sessions.clear()
        self.buckets.clear()


def _kernel_plan(manifest, providers: list[str]) -> dict[str, str]:
    from sparc.runtime import kernels

    return kernels.kernel_plan(manifest, providers)


def find_checkpoint(manifest, checkpoint: str | None = None) -> Path:
    """The checkpoint the export came from: `checkpoint` if given, else the manifest's recorded path
    (as recorded, then relative to the export directory); its SHA-256 must match the manifest's."""
    recorded = manifest.checkpoint
    if checkpoint:
        candidates = [Path(checkpoint)]
    else:
        rec = Path(recorded.get("path", ""))
        candidates = [rec, manifest.export_dir / rec, manifest.export_dir / rec.name] if rec.name else []
    path = next((c for c in candidates if c.is_file()), None)
    if path is None:
        raise BackendError(
            f"--backend torch needs the checkpoint the export was made from; not found at "
            f"{[str(c) for c in candidates] or 'no recorded path'}: pass --checkpoint PATH"
        )
    want = recorded.get("sha256")
    if want and file_sha256(path) != want:
        raise BackendError(
            f"{path} is not the checkpoint this export was made from (SHA-256 differs from "
            f"{manifest.path}); pass the right --checkpoint or re-export"
        )
    return path


class TorchBackend(Backend):
    """The torch stage modules (sparc.reference.TorchReference) of the export's checkpoint."""

    name = "torch"

    def __init__(
        self,
        manifest,
        precision: str = "fp32",
        checkpoint: str | None = None,
        threads: int | None = None,
        device: str | None = None,
    ):
        try:
            import torch

            from sparc.checkpoint import load_model
            from sparc.model import with_radar_points
            from sparc.reference import TorchReference
        except ImportError as e:
            raise BackendError(
                f"--backend torch needs torch ({e}); install the export extra "
                f"(pip install 'sparc-deploy[export]') or use --backend ort"
            ) from e
        self.precision = precision
        self.threads = threads or cpu_cores()
        torch.set_num_threads(self.threads)
        self.device = device or ("cuda" if torch.cuda.is_available() else "cpu")
        self.checkpoint = find_checkpoint(manifest, checkpoint)
        model = load_model(self.checkpoint)
        if model.cfg != manifest.config:
            raise BackendError(
                f"{self.checkpoint}: its config differs from the export's ({manifest.path}); "
                f"pass the checkpoint the export was made from"
            )
        dtype = torch.float16 if precision == "fp16" else torch.float32
        self.reference = TorchReference(model, dtype=dtype, device=self.device)
        # the export's radar buckets, so frames run at the slot counts the ONNX backends run them at
        self.radar_buckets = manifest.radar_buckets("fp32") if "fp32" in manifest.precisions else ()
        self.buckets = {
            p: TorchReference(with_radar_points(model, p), dtype=dtype, device=self.device)
            for p in self.radar_buckets
        }
        self.specs = graph_specs(manifest.config, "fp32")  # torch hands features on as float32
        self.torch_version = torch.__version__

    def run(self, graph: str, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        slots = bucket_slots(graph, feeds, self.buckets)
        return (self.reference if slots is None else self.buckets[slots]).run_graph(graph, feeds)

    def describe(self) -> dict:
        return {
            "backend": self.name,
            "precision": self.precision,
            "device": self.device,
            "threads": {"torch": self.threads},
            "checkpoint": str(self.checkpoint),
            "torch": self.torch_version,
            "radar_buckets": list(self.radar_buckets),
        }


def make_backend(
    kind: str,
    manifest,
    precision: str = "fp32",
    *,
    providers: list[str] | None = None,
    budget: ThreadBudget | None = None,
    checkpoint: str | None = None,
) -> Backend:
    """--backend ort | openvino | torch. precision "best": per graph the fastest that passed validation
    on this backend (ort: `ort_plan`; torch: fp32)."""
    if kind == "openvino":
        from sparc.runtime.openvino import OpenVinoBackend

        return OpenVinoBackend(manifest, precision, budget)
    if kind == "ort":
        return OrtBackend(manifest, precision, providers, budget)
    precision = "fp32" if precision == "best" else precision
    if kind == "torch":
        threads = max(budget.intra.values()) if budget and budget.intra else None
        return TorchBackend(manifest, precision, checkpoint, threads)
    raise BackendError(f"backend={kind!r}: use one of {BACKENDS}")
