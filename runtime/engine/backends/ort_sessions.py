"""The one place ONNX Runtime sessions are made (`create_session`: the runtime, export validation, the FP16
pass and the benchmarks all call it), and the three graphs of an export as checked sessions.

- Providers and thread budgets come from `sparc.runtime.engine.execution`.
- Custom ops: `sparc.runtime.engine.backends.custom_ops` plugs in registered kernels; without one, ONNX Runtime inlines
  the graph's model-local function (the standard-ONNX fallback), so every export runs.
- Feeds and outputs are dicts keyed by spec name; feeds are checked against the spec (name, dtype,
  shape) with a message naming the graph and tensor, so a wrong array never reaches ORT.
- Radar shape buckets: `open_bucket_sessions` opens (ahead, or at each bucket's first frame) the radar encoder and decoder of every radar
  bucket the export has for a precision (one session per bucket and graph, same thread budget).
- Memory: CPU sessions share one arena (sparc.runtime.engine.backends.custom_ops), run without ORT's memory pattern
  (MEMORY_PATTERN) and hand the heap that loading a graph freed back to the system.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from sparc.runtime.engine.backends import custom_ops
from sparc.runtime.engine.backends.base import RadarBuckets
from sparc.runtime.engine.execution import CPU, TENSORRT, SessionError, ThreadBudget, cpu_cores
from sparc.runtime.procstats import release_free_heap
from sparc.spec import BUCKET_GRAPHS, GRAPH_NAMES, GraphSpec

if TYPE_CHECKING:
    from sparc.runtime.engine.backends.custom_ops import Kernel, ModelSource

# ORT's memory pattern (from a session's second run on, one block per run laid out as its first run
# allocated) stays off in the runtime's CPU sessions: in the shared arena a pattern block comes on top of
# the chunks the first run allocated tensor by tensor, and the arena keeps both. Off costs no speed and
# about a third of the peak RSS (benchmarks/measurements.md, "ORT memory"). With an accelerator provider
# ORT's default stays.
MEMORY_PATTERN = False
# Subnormal floats are flushed to zero in every session: softmax weights far below a row's maximum are
# subnormal, and ORT's CPU kernels run ~10x slower on them. A subnormal weight is 0 to float32 precision.
DENORMAL_AS_ZERO = True


log = logging.getLogger(__name__)

_SHARED_ARENA: list[bool] = []  # [registered?] once per process; the ORT environment holds the allocator


def register_shared_cpu_arena() -> bool:
    """One CPU arena for every session of the process that asks (`shared_arena=True`), growing by what is
    requested rather than to the next power of two. The runtime's three graph sessions otherwise keep
    three arenas, each at its own peak (benchmarks/measurements.md, "ORT memory": 16% less peak RSS at
    the same frame time; no arena at all is 15% slower). False (and private arenas) where this
    onnxruntime cannot register one."""
    import onnxruntime as ort

    if not _SHARED_ARENA:
        try:
            info = ort.OrtMemoryInfo(
                "Cpu", ort.OrtAllocatorType.ORT_ARENA_ALLOCATOR, 0, ort.OrtMemType.DEFAULT
            )
            same_as_requested = 1  # OrtArenaCfg arena_extend_strategy: 0 next power of two, 1 as requested
            ort.create_and_register_allocator(info, ort.OrtArenaCfg(0, same_as_requested, -1, -1))
            _SHARED_ARENA.append(True)
        except Exception as e:  # an onnxruntime build without environment allocators
            log.warning("onnxruntime could not register a shared CPU arena (%s); sessions keep their own", e)
            _SHARED_ARENA.append(False)
    return _SHARED_ARENA[0]


def session_options(
    chosen: dict[str, Kernel],
    *,
    intra_op_threads: int | None = None,
    inter_op_threads: int | None = None,
    allow_spinning: bool | None = None,
    sequential: bool = False,
    log_severity: int | None = None,
    shared_arena: bool = False,
    arena: bool = True,
    memory_pattern: bool = True,
):
    import onnxruntime as ort

    if shared_arena and not arena:
        raise SessionError("shared_arena=True and arena=False contradict each other: choose one")
    so = ort.SessionOptions()
    if shared_arena and register_shared_cpu_arena():
        so.add_session_config_entry("session.use_env_allocators", "1")
    so.enable_cpu_mem_arena = arena
    so.enable_mem_pattern = memory_pattern
    if intra_op_threads is not None:
        so.intra_op_num_threads = int(intra_op_threads)
    if inter_op_threads is not None:
        so.inter_op_num_threads = int(inter_op_threads)
    if allow_spinning is not None:
        so.add_session_config_entry("session.intra_op.allow_spinning", "1" if allow_spinning else "0")
    if sequential:
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    if log_severity is not None:
        so.log_severity_level = int(log_severity)
    if DENORMAL_AS_ZERO:
        so.add_session_config_entry("session.set_denormal_as_zero", "1")
    custom_ops.register_libraries(so, chosen)
    return so


def create_session(
    model: ModelSource,
    providers: Sequence[str] = ("CPUExecutionProvider",),
    *,
    ops: Iterable[str] | None = None,
    provider_options: Sequence[dict] | None = None,
    **options,
):
    """The one place an onnxruntime.InferenceSession is made (runtime, export validation, FP16 pass,
    benchmarks), so every caller gets the same kernel and thread set-up.

    `model`: a graph file, serialized bytes or an onnx.ModelProto (candidate graphs held in memory).
    `ops`: the `sparc` ops it uses (a manifest's custom_ops); None reads them from the model, which
    costs a parse only while a kernel is registered. Registered kernels for those ops are plugged in
    (custom-op libraries, setup hooks, domain renames, TensorRT plugin paths); ops without one run
    their model-local function. `provider_options`: extra per-provider options (same order as
    `providers`), merged over the kernels'. `options` go to the SessionOptions: intra_op_threads,
    inter_op_threads, allow_spinning, sequential, log_severity, shared_arena (one CPU arena for the
    process, see register_shared_cpu_arena), arena (False: no CPU arena, every run's memory goes back
    when it ends) and memory_pattern (False: no ORT memory pattern, tensors allocated one by one; see
    MEMORY_PATTERN for why the runtime's sessions run without it).
    """
    import onnxruntime as ort

    if ops is None:
        ops = custom_ops.model_ops(model) if custom_ops.any_registered() else ()
    chosen = custom_ops.choose(ops, providers)
    so = session_options(chosen, **options)
    popts = custom_ops.plugin_provider_options(chosen, providers)
    for mine, extra in zip(popts, provider_options or ()):
        mine.update(extra)
    return ort.InferenceSession(
        custom_ops.renamed(model, chosen), so, providers=list(providers), provider_options=popts
    )


def make_session(
    manifest,
    graph: str,
    precision: str,
    providers: Sequence[str] = ("CPUExecutionProvider",),
    points: int | None = None,
    **session_kw,
):
    """An onnxruntime.InferenceSession for one graph of an export (points: its radar bucket with that
    many slots), kernels plugged in where available. `session_kw` go to `create_session`
    (provider_options, intra_op_threads, inter_op_threads, allow_spinning, sequential, log_severity,
    shared_arena, arena, memory_pattern)."""
    return create_session(
        manifest.graph_path(graph, precision, points),
        providers,
        ops=custom_ops.manifest_ops(manifest),
        **session_kw,
    )


def _provider_options(manifest, providers: list[str], precision: str, cache_dir: Path) -> list[dict]:
    opts = custom_ops.provider_options_for(manifest, providers)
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
            self.session = make_session(
                manifest,
                graph,
                precision,
                providers,
                intra_op_threads=intra_threads,
                inter_op_threads=1,
                allow_spinning=spinning,
                sequential=True,
                shared_arena=True,  # one CPU arena for the graphs, not one each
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
        release_free_heap()  # what parsing the graph left freed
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
    manifest,
    precision: str | dict[str, str],
    providers: list[str],
    budget: ThreadBudget,
    ahead: bool = True,
) -> RadarBuckets:
    """{slots: {graph: session}} for every radar bucket of `shared_buckets` (precision: one for all, or
    {graph: precision}), opened now (`ahead`) or at each bucket's first frame; empty for an export
    without buckets."""
    per_graph = per_graph_precisions(precision)

    def open_bucket(points: int) -> dict[str, GraphSession]:
        return {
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

    return RadarBuckets(shared_buckets(manifest, per_graph), open_bucket, ahead)
