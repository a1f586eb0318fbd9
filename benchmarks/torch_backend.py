"""The torch configurations the benchmark compares ONNX Runtime against, behind the runtime's `Backend`.

- `eager`: the checkpoint's stage modules in FP32 eager mode, what a user of the research code runs
  (this is the runtime's own `TorchBackend`);
- `bf16`: bfloat16 autocast with the camera stream in channels_last memory format (AMX/AVX-512 BF16
  kernels through oneDNN);
- `compile`: `bf16` with each stage module compiled by `torch.compile` (mode "default": inductor's C++/
  OpenMP kernels; "max-autotune" would benchmark GEMM templates per shape at set-up, far longer on a
  2-core CPU), the strongest torch CPU configuration here. The compiling happens at set-up, on synthetic
  frames (a scene start, then frames with memory) until a frame compiles nothing new, so no timed frame
  pays for it; the compile time, recompiles (at set-up and after) and graph breaks are counted from
  torch._dynamo and reported. A graph that fails to compile (at `torch.compile` or at a call) runs eager
  bf16 from then on, and the report says which and why (never a silent fallback);
- `cuda-fp16`: FP16 weights on a CUDA device, the camera and the radar branch each on its own CUDA stream
  (the runtime's concurrent/pipelined schedules call the two branches from two threads, so the streams
  overlap on the GPU).

All run the same preprocessed numpy arrays as the ORT backend, so a frame costs the same outside the
graphs. `--device cuda` without a CUDA device is an error, never a silent CPU run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from sparc.runtime.backends import Backend, BackendError, TorchBackend, find_checkpoint
from sparc.runtime.sessions import cpu_cores
from sparc.spec import GRAPH_NAMES, initial_state

TORCH_MODES = ("eager", "bf16", "compile", "cuda-fp16")
COMPILE_MODE = "default"  # torch.compile mode (see the module docstring)
# synthetic frames the compile warm-up runs: at least a scene start and a frame with memory (the memory
# path may recompile), then until a frame compiles nothing new, at most the second number
WARMUP_FRAMES = (2, 6)
REASONS_KEPT = 3  # recompile reasons kept per graph


def require_cuda(torch) -> None:
    """Raises BackendError unless torch sees a CUDA device (the message says what is missing)."""
    if not torch.cuda.is_available():
        raise BackendError(
            f"--device cuda: torch {torch.__version__} sees no CUDA device (built with CUDA "
            f"{torch.version.cuda or 'none'}); run on a machine with an NVIDIA GPU and a CUDA "
            f"build of torch, or use --device cpu"
        )


class BenchTorchBackend(Backend):
    """torch bf16-autocast + channels_last on the CPU, or FP16 on CUDA with one stream per branch."""

    name = "torch"

    def __init__(self, manifest, mode: str, threads: int | None = None):
        if mode not in ("bf16", "cuda-fp16"):
            raise BackendError(f"torch mode {mode!r}: use one of {TORCH_MODES}")
        import torch

        from sparc.checkpoint import load_model
        from sparc.reference import TorchReference
        from sparc.spec import graph_specs

        self.mode = mode
        self.threads = threads or cpu_cores()
        torch.set_num_threads(self.threads)
        if mode == "cuda-fp16":
            require_cuda(torch)
        self.checkpoint = find_checkpoint(manifest)
        model = load_model(self.checkpoint)
        if model.cfg != manifest.config:
            raise BackendError(f"{self.checkpoint}: its config differs from the export's ({manifest.path})")
        if mode == "bf16":
            self.precision, self.device = "bf16", "cpu"
            self.reference = TorchReference(model, dtype=torch.bfloat16)
            self.reference.model.stage("camera_backbone").to(memory_format=torch.channels_last)
            self.streams = {}
        else:
            self.precision, self.device = "fp16", "cuda"
            self.reference = TorchReference(model, dtype=torch.float16, device="cuda")
            self.streams = {g: torch.cuda.Stream() for g in ("camera_backbone", "radar_encoder")}
        self.specs = graph_specs(manifest.config, "fp32")  # torch hands features on as float32
        self.torch = torch
        self.cfg = manifest.config

    def run(self, graph: str, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        stream = self.streams.get(graph)
        if stream is None:
            return self.reference.run_graph(graph, feeds)
        with self.torch.cuda.stream(stream):
            out = self.reference.run_graph(graph, feeds)  # .cpu() synchronises this stream
        return out

    def describe(self) -> dict:
        return {
            "backend": "torch",
            "mode": self.mode,
            "precision": self.precision,
            "device": self.device,
            "threads": {"torch": self.threads},
            "channels_last": self.precision == "bf16",
            "cuda_streams": sorted(self.streams),
            "checkpoint": str(self.checkpoint),
            "torch": self.torch.__version__,
        }


@dataclass(frozen=True)
class DynamoCounts:
    """A snapshot of torch._dynamo's global counters; differences attribute work to one graph call (the
    sequential schedule calls one graph at a time; concurrent branches may mix their attributions)."""

    last_metric: object  # the newest torch._dynamo CompilationMetrics record (identity marks the place)
    graph_breaks: int
    cache_hits: int  # inductor FX graph cache
    cache_misses: int

    @classmethod
    def now(cls) -> DynamoCounts:
        from torch._dynamo.utils import counters, get_compilation_metrics

        metrics = get_compilation_metrics()
        inductor = counters["inductor"]
        return cls(
            metrics[-1] if metrics else None,
            sum(counters["graph_break"].values()),
            inductor["fxgraph_cache_hit"],
            inductor["fxgraph_cache_miss"],
        )

    def metrics_since(self) -> list:
        """The CompilationMetrics records (one per compiled frame) newer than this snapshot's."""
        from torch._dynamo.utils import get_compilation_metrics

        metrics = get_compilation_metrics()
        start = next((i + 1 for i in range(len(metrics) - 1, -1, -1) if metrics[i] is self.last_metric), 0)
        return metrics[start:]


@dataclass
class GraphCompile:
    """What torch.compile did for one graph, accumulated over its calls."""

    compiled: bool = True  # False: the graph runs eager bf16 since `fallback`
    fallback: str = ""  # why it fell back (the exception), "" while compiled
    compile_s: float = 0.0  # dynamo + inductor time of its compiled frames (torch._dynamo metrics)
    frames_compiled: int = 0  # frames dynamo compiled (attempts; graph-break resumes, recompiles included)
    recompiles: int = 0  # frames compiled again because a guard failed (shape, dtype, value, ...)
    recompiles_after_warmup: int = 0  # of those, after the set-up warm-up (in timed or accuracy frames)
    graph_breaks: int = 0  # pieces dynamo left to eager inside the compiled module
    recompile_reasons: list[str] = field(default_factory=list)  # the first REASONS_KEPT

    def add(self, before: DynamoCounts, after: DynamoCounts, warming: bool) -> None:
        for m in before.metrics_since():
            self.frames_compiled += 1
            self.compile_s += m.entire_frame_compile_time_s or 0.0
            if m.recompile_reason:
                self.recompiles += 1
                self.recompiles_after_warmup += 0 if warming else 1
                if len(self.recompile_reasons) < REASONS_KEPT:
                    self.recompile_reasons.append(" ".join(m.recompile_reason.split())[:200])
        self.graph_breaks += after.graph_breaks - before.graph_breaks

    def to_dict(self) -> dict:
        return {
            "compiled": self.compiled,
            "fallback": self.fallback,
            "compile_s": self.compile_s,
            "frames_compiled": self.frames_compiled,
            "recompiles": self.recompiles,
            "recompiles_after_warmup": self.recompiles_after_warmup,
            "graph_breaks": self.graph_breaks,
            "recompile_reasons": list(self.recompile_reasons),
        }


def _reason(e: BaseException, when: str) -> str:
    first = (str(e).strip().splitlines() or [""])[0]
    return f"{when}: {type(e).__name__}: {first[:300]}"


class CompiledTorchBackend(BenchTorchBackend):
    """torch-compile: the bf16 + channels_last modules, each compiled by torch.compile at set-up."""

    def __init__(self, manifest, threads: int | None = None):
        super().__init__(manifest, "bf16", threads)
        import torch._dynamo

        from sparc.model import STAGE_ATTRS

        self.mode = "compile"
        # hitting the recompile limit raises (and falls back, reported) instead of running eager silently
        torch._dynamo.config.fail_on_recompile_limit_hit = True
        self.attrs = STAGE_ATTRS
        self.eager = {g: self.reference.model.stage(g) for g in GRAPH_NAMES}
        self.compiled: dict[str, object] = {}
        self.records = {g: GraphCompile() for g in GRAPH_NAMES}
        self.warming = True
        for g in GRAPH_NAMES:
            try:
                self.compiled[g] = torch.compile(self.eager[g], mode=COMPILE_MODE)
            except Exception as e:  # reported with the graph's row, never silent
                self._fall_back(g, _reason(e, "torch.compile"))
                continue
            self._install(g, compiled=True)
        cache = DynamoCounts.now()
        start = time.perf_counter()
        self.warmup_frames = self._warm_up()
        self.warmup_s = time.perf_counter() - start
        after = DynamoCounts.now()
        self.cache = {
            "hit": after.cache_hits - cache.cache_hits,
            "miss": after.cache_misses - cache.cache_misses,
        }
        self.warming = False

    def _install(self, graph: str, compiled: bool) -> None:
        """Puts the compiled (or the eager) module of `graph` where TorchReference.run_graph finds it."""
        module = self.compiled[graph] if compiled else self.eager[graph]
        setattr(self.reference.model, self.attrs[graph], module)

    def _fall_back(self, graph: str, reason: str) -> None:
        rec = self.records[graph]
        rec.compiled, rec.fallback = False, reason
        self._install(graph, compiled=False)

    def _warm_up(self) -> int:
        """Runs synthetic frames through the three graphs, memory carried, until a frame after the first
        WARMUP_FRAMES[0] compiles nothing new; returns the frames run."""
        from sparc.synth.frames import synthetic_frames

        low, high = WARMUP_FRAMES
        state = initial_state(self.specs["fusion_decoder"])
        for i, frame in enumerate(synthetic_frames(self.cfg, high, seed=0)):
            before = sum(r.frames_compiled for r in self.records.values())
            feeds = {**frame, **state}
            for g in GRAPH_NAMES:
                feeds.update(self.run(g, feeds))
            state = {s_in: feeds[s_out] for s_in, s_out in self.specs["fusion_decoder"].state_pairs()}
            if i + 1 >= low and sum(r.frames_compiled for r in self.records.values()) == before:
                return i + 1
        return high

    def run(self, graph: str, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        rec = self.records[graph]
        if not rec.compiled:
            return self.reference.run_graph(graph, feeds)
        before = DynamoCounts.now()
        try:
            out = self.reference.run_graph(graph, feeds)
        except Exception as e:
            out = self._eager_after_failure(graph, feeds, e)
        rec.add(before, DynamoCounts.now(), self.warming)
        return out

    def _eager_after_failure(self, graph: str, feeds, error: Exception) -> dict[str, np.ndarray]:
        """The compiled call raised: the eager module runs the same feeds; when it succeeds the graph
        falls back for good (reported), when it fails too the input is at fault and its error propagates."""
        self._install(graph, compiled=False)
        try:
            out = self.reference.run_graph(graph, feeds)
        except Exception:
            self._install(graph, compiled=True)
            raise
        when = "compiling at set-up" if self.warming else "a call after the warm-up"
        self._fall_back(graph, _reason(error, when))
        return out

    def compile_record(self) -> dict:
        """The report's "compile" object: mode, set-up time, warm-up frames, inductor cache use, and per
        graph whether it compiled (else why not), its compile time, recompiles and graph breaks."""
        recs = self.records.values()
        return {
            "mode": COMPILE_MODE,
            "warmup_s": self.warmup_s,
            "compile_s": sum(r.compile_s for r in recs),
            "warmup_frames": self.warmup_frames,
            "recompiles": sum(r.recompiles for r in recs),
            "recompiles_after_warmup": sum(r.recompiles_after_warmup for r in recs),
            "graph_breaks": sum(r.graph_breaks for r in recs),
            "fx_graph_cache": dict(self.cache),
            "graphs": {g: r.to_dict() for g, r in self.records.items()},
        }

    def describe(self) -> dict:
        how = f"torch.compile (mode {COMPILE_MODE}) + bf16 autocast"
        graphs = {
            g: {
                "runner": "torch",
                "precision": "compile" if r.compiled else "bf16",
                "reason": r.fallback or how,
            }
            for g, r in self.records.items()
        }
        return {**super().describe(), "mode": "compile", "graphs": graphs, "compile": self.compile_record()}


def make_torch_backend(manifest, mode: str, threads: int | None = None, device: str = "cpu") -> Backend:
    """eager -> the runtime's TorchBackend (FP32 on `device`); bf16 / cuda-fp16 -> BenchTorchBackend;
    compile -> CompiledTorchBackend."""
    if mode == "eager":
        if device == "cuda":
            import torch

            require_cuda(torch)
        return TorchBackend(manifest, "fp32", threads=threads or cpu_cores(), device=device)
    if mode == "compile":
        return CompiledTorchBackend(manifest, threads)
    return BenchTorchBackend(manifest, mode, threads)
