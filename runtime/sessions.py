"""ONNX Runtime sessions for the three graphs of an export, with explicit providers and threads.

- Providers: TensorRT and CUDA when this onnxruntime build has them, then CPU (always last, so any
  node an accelerator cannot take still runs). `--providers cpu` (or cuda, tensorrt) pins them.
- Thread budgets: an explicit intra-op thread count per graph. Sessions that run at the same time
  (camera and radar branches) must share the cores instead of each taking all of them, and their
  pools stop spinning so an idle pool does not steal the other's core.
- Custom ops: `sparc.runtime.kernels` plugs in registered kernels; without one, ONNX Runtime inlines
  the graph's model-local function (the standard-ONNX fallback), so every export runs.
- Feeds and outputs are dicts keyed by spec name; feeds are checked against the spec (name, dtype,
  shape) with a message naming the graph and tensor, so a wrong array never reaches ORT.
- Radar shape buckets: `open_bucket_sessions` opens the radar encoder and decoder of every radar
  bucket the export has for a precision (one session per bucket and graph, same thread budget).
- Memory: CPU sessions share one arena (sparc.runtime.kernels), run without ORT's memory pattern
  (MEMORY_PATTERN) and hand the heap that loading a graph freed back to the system.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sparc.runtime import kernels
from sparc.runtime.errors import SparcRuntimeError
from sparc.runtime.procstats import release_free_heap
from sparc.runtime.types import SCHEDULES, Schedule
from sparc.spec import BUCKET_GRAPHS, GRAPH_NAMES, GraphSpec

CPU = "CPUExecutionProvider"
CUDA = "CUDAExecutionProvider"
TENSORRT = "TensorrtExecutionProvider"
PROVIDER_ALIASES = {"cpu": CPU, "cuda": CUDA, "tensorrt": TENSORRT, "trt": TENSORRT}
GRAPH_ALIASES = {"camera": "camera_backbone", "radar": "radar_encoder", "decoder": "fusion_decoder"}
# ORT's memory pattern (from a session's second run on, one block per run laid out as its first run
# allocated) stays off in the runtime's sessions: in the shared arena a graph's pattern block comes on top
# of the chunks its first run allocated tensor by tensor, and the arena keeps both. Tiny (256x704, 2048
# radar slots, buckets 256/512/1024), pipelined: peak RSS fp32 936 -> 683 MB, fp16 1229 -> 739 MB; the
# same detections and speed (two Detectors alternated in one process, 48 frames each, median off/on:
# frame latency 1.00, process CPU per frame 1.00; per graph, 15-20 runs: decoder 0.97-0.98, camera
# backbone 0.98-1.00). CPU-only sessions: with an accelerator provider ORT's default stays (not measured).
MEMORY_PATTERN = False


class SessionError(SparcRuntimeError, RuntimeError):
    """A session cannot be created or fed; the message names the graph and says what to do."""


def available_providers() -> list[str]:
    import onnxruntime as ort

    return list(ort.get_available_providers())


def resolve_providers(requested: Sequence[str] | None = None) -> list[str]:
    """The providers to use, in priority order, CPU last.

    requested: None or ["auto"] = every accelerator this build has (TensorRT, CUDA) then CPU;
    otherwise names or aliases (cpu, cuda, tensorrt); an unavailable one is an error."""
    have = available_providers()
    if not requested or list(requested) == ["auto"]:
        return [p for p in (TENSORRT, CUDA) if p in have] + [CPU]
    out = []
    for name in requested:
        prov = PROVIDER_ALIASES.get(name.lower(), name)
        if prov not in have:
            raise SessionError(
                f"execution provider {name!r} is not available in this onnxruntime build "
                f"(available: {have}); install onnxruntime-gpu for cuda/tensorrt or use cpu"
            )
        if prov not in out:
            out.append(prov)
    return out if CPU in out else out + [CPU]


def default_schedule(providers: Sequence[str], cores: int | None = None) -> Schedule:
    """The fastest schedule for this machine: pipelined whenever there are 2+ cores or an accelerator
    (the branches and the next frame's preprocessing overlap inference), sequential on one core, where
    overlapping threads only add switching. (2-core Xeon shared with other jobs, tiny at 256x704:
    overlap saved 0.24 s per frame concurrent and 0.32 s pipelined against the sum of the stages,
    measured within each run; whole-run frame times varied more than that from run to run.)"""
    cores = cores or cpu_cores()
    accel = any(p != CPU for p in providers)
    return Schedule.PIPELINED if accel or cores >= 2 else Schedule.SEQUENTIAL


def cpu_cores() -> int:
    """Cores this process may run on (affinity-aware)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class ThreadBudget:
    """Intra-op threads per graph and whether idle ORT pools spin (busy-wait) for work."""

    intra: dict[str, int] = field(default_factory=dict)
    spinning: bool = True

    def to_dict(self) -> dict:
        return {"intra_op": dict(self.intra), "spinning": self.spinning}


def default_budget(schedule: str, cores: int | None = None) -> ThreadBudget:
    """Thread budget for a schedule on `cores` cores.

    sequential: one graph runs at a time and takes every core; pools spin (nothing else competes).
    concurrent / pipelined: the radar encoder (the light branch) gets a quarter of the cores (at least
    one), the camera backbone the rest; below 4 cores the backbone keeps every core: one backbone
    thread would make the heavy branch alone take about as long as both branches in sequence, while
    an extra radar thread on a shared core only moves work. The decoder runs alone and takes all.
    Pools do not spin, so an idle pool never holds a core the other branch needs. (2-core Xeon, tiny
    at 256x704, other jobs on the machine: camera || radar 1095 ms median vs 1305 ms one after the
    other.)"""
    if schedule not in SCHEDULES:
        raise SessionError(f"schedule={schedule!r}: use one of {list(SCHEDULES)}")
    n = cores or cpu_cores()
    if schedule == "sequential":
        return ThreadBudget({g: n for g in GRAPH_NAMES}, spinning=True)
    radar = max(1, n // 4)
    camera = n if n < 4 else n - radar
    return ThreadBudget(
        {"camera_backbone": camera, "radar_encoder": radar, "fusion_decoder": n}, spinning=False
    )


def parse_threads(text: str | None, schedule: str, cores: int | None = None) -> ThreadBudget:
    """--threads: "" / None = default_budget; "N" = N threads for every graph; or
    "camera=2,radar=1,decoder=2" (graph names or aliases) changing some graphs of the default."""
    budget = default_budget(schedule, cores)
    if not text:
        return budget
    intra = dict(budget.intra)
    try:
        if "=" not in text:
            intra = {g: int(text) for g in GRAPH_NAMES}
        else:
            for part in text.split(","):
                key, val = part.split("=")
                graph = GRAPH_ALIASES.get(key.strip(), key.strip())
                if graph not in GRAPH_NAMES:
                    raise ValueError(f"unknown graph {key!r}")
                intra[graph] = int(val)
    except ValueError as e:
        raise SessionError(f"--threads {text!r}: {e}; use N or camera=N,radar=N,decoder=N") from e
    if any(v < 1 for v in intra.values()):
        raise SessionError(f"--threads {text!r}: thread counts must be >= 1")
    return ThreadBudget(intra, budget.spinning)


def _provider_options(manifest, providers: list[str], precision: str, cache_dir: Path) -> list[dict]:
    opts = kernels.provider_options_for(manifest, providers)
    for p, o in zip(providers, opts):
        if p == TENSORRT:  # engines are slow to build: cache them next to the export
            o.setdefault("trt_engine_cache_enable", "True")
            o.setdefault("trt_engine_cache_path", str(cache_dir))
            o.setdefault("trt_fp16_enable", "True" if precision == "fp16" else "False")
    return opts


class GraphSession:
    """One graph of an export as an ORT session with spec-named, checked feeds and outputs
    (points: the graph of that radar bucket, None: the full-size graph)."""

    def __init__(
        self,
        manifest,
        graph: str,
        precision: str,
        providers: list[str],
        intra_threads: int,
        spinning: bool = True,
        points: int | None = None,
    ):
        self.graph, self.precision, self.points = graph, precision, points
        self.spec: GraphSpec = manifest.graph_spec(graph, precision, points)
        manifest.verify_graph(graph, precision, points)  # SHA-256 against the manifest before loading
        cache = manifest.export_dir / ".trt_cache"
        try:
            self.session = kernels.make_session(
                manifest,
                graph,
                precision,
                providers,
                intra_op_threads=intra_threads,
                inter_op_threads=1,
                allow_spinning=spinning,
                sequential=True,
                shared_arena=True,  # one CPU arena for the graphs, not one each (peak RSS -180 MB on tiny)
                memory_pattern=MEMORY_PATTERN if all(p == CPU for p in providers) else True,
                provider_options=_provider_options(manifest, providers, precision, cache),
                points=points,
            )
        except Exception as e:  # ORT raises its own Fail/InvalidGraph/RuntimeError types
            raise SessionError(
                f"{graph} ({precision}): onnxruntime could not load "
                f"{manifest.graph_path(graph, precision, points)} with {providers}: {e}; re-export "
                f"with sparc-export or choose other --providers"
            ) from e
        release_free_heap()  # what parsing the graph left freed (tiny, 9 sessions: -30 MB resident)
        self.providers = self.session.get_providers()
        self.intra_threads = intra_threads
        self._check_interface()

    def _check_interface(self) -> None:
        ins = [i.name for i in self.session.get_inputs()]
        outs = [o.name for o in self.session.get_outputs()]
        if sorted(ins) != sorted(self.spec.input_names) or sorted(outs) != sorted(self.spec.output_names):
            raise SessionError(
                f"{self.graph}: the graph's inputs {ins} / outputs {outs} differ from its "
                f"spec {self.spec.input_names} / {self.spec.output_names}; re-export"
            )

    def check_feeds(self, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The feeds in spec order, contiguous; raises SessionError naming a wrong tensor."""
        out = {}
        for t in self.spec.inputs:
            if t.name not in feeds:
                raise SessionError(f"{self.graph}: input {t.name!r} was not fed (have {sorted(feeds)})")
            arr = feeds[t.name]
            if not isinstance(arr, np.ndarray) or arr.dtype != np.dtype(t.dtype) or arr.shape != t.shape:
                got = (getattr(arr, "dtype", type(arr).__name__), getattr(arr, "shape", None))
                raise SessionError(
                    f"{self.graph}: input {t.name!r} must be {t.dtype} {t.shape}, got {got[0]} {got[1]}"
                )
            out[t.name] = np.ascontiguousarray(arr)
        return out

    def run(self, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Runs the graph on spec-named arrays; returns every output by spec name."""
        names = self.spec.output_names
        values = self.session.run(names, self.check_feeds(feeds))
        return dict(zip(names, values))


def per_graph_precisions(precision: str | dict[str, str]) -> dict[str, str]:
    """{graph: precision} from one precision for all graphs or such a mapping."""
    return precision if isinstance(precision, dict) else dict.fromkeys(GRAPH_NAMES, precision)


def shared_buckets(manifest, per_graph: dict[str, str]) -> tuple[int, ...]:
    """The radar buckets that the graph files of BUCKET_GRAPHS, in their precisions, all have (ascending;
    () when one has none: the INT8 graphs)."""
    sizes = set.intersection(*(set(manifest.radar_buckets(per_graph[g])) for g in BUCKET_GRAPHS))
    return tuple(sorted(sizes))


def open_sessions(
    manifest, precision: str | dict[str, str], providers: list[str], budget: ThreadBudget
) -> dict[str, GraphSession]:
    """The three graph sessions, each in `precision` (one for all, or {graph: precision}) with its
    thread budget."""
    per_graph = per_graph_precisions(precision)
    for p in dict.fromkeys(per_graph.values()):
        if p not in manifest.precisions:
            raise SessionError(
                f"precision {p!r} is not in this export (have {manifest.precisions}); "
                f"choose --precision {' or '.join(manifest.precisions)} or re-export"
            )
    return {
        g: GraphSession(
            manifest, g, per_graph[g], providers, budget.intra.get(g, cpu_cores()), budget.spinning
        )
        for g in GRAPH_NAMES
    }


def open_bucket_sessions(
    manifest, precision: str | dict[str, str], providers: list[str], budget: ThreadBudget
) -> dict[int, dict[str, GraphSession]]:
    """{slots: {graph: session}} for every radar bucket of `shared_buckets` (precision: one for all, or
    {graph: precision}); {} for an export without buckets."""
    per_graph = per_graph_precisions(precision)
    return {
        points: {
            g: GraphSession(
                manifest,
                g,
                per_graph[g],
                providers,
                budget.intra.get(g, cpu_cores()),
                budget.spinning,
                points,
            )
            for g in BUCKET_GRAPHS
        }
        for points in shared_buckets(manifest, per_graph)
    }
