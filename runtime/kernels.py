"""Native kernels for the `sparc` custom ops, and the automatic fallback when there are none.

An export made with `--ops custom` holds nodes `sparc::KNN`, `sparc::ColumnTopK`,
`sparc::TopKGather` and `sparc::GroupedBagSum`. Every such graph also carries, for each of them, a model-local ONNX function
with the same domain and name whose body is the standard-ONNX decomposition. ONNX Runtime uses a
registered kernel for a node when one exists and otherwise inlines the function (measured on
onnxruntime 1.32: a kernel registered for (domain, op) wins over a model-local function of the same
name). So a graph always runs; a kernel only makes it faster. Torch-free.

Plug-in protocol for a target
-----------------------------
1. Build a kernel that implements the op's semantics (sparc.ops.* is the reference; the ONNX
   function bodies in the graph are the same semantics in standard ONNX) for the op's inputs,
   outputs and attributes as they appear in the exported graph.
2. Describe it with a `Kernel` and call `register_kernel(kernel)` before sessions are made, e.g. in
   the target's package import or a plug-in module the runtime imports:

   - ONNX Runtime custom-op shared library (C/C++ API, domain "sparc"):
     `Kernel(op="KNN", target="onnxruntime", library="/opt/sparc/libsparc_ort.so")`;
     `session_options_for` calls `SessionOptions.register_custom_ops_library(library)`.
   - onnxruntime-extensions Python op (`@onnx_op`), which always lives in the domain
     "ai.onnx.contrib": `Kernel(op="KNN", target="onnxruntime", setup=define_pyop,
     library=onnxruntime_extensions.get_library_path(), domain="ai.onnx.contrib")`; `setup` runs
     once (it defines the op) and `model_for_session` renames the graph's `sparc::KNN` nodes into
     that domain so ORT finds the kernel. (Python ops copy outputs slowly: a correctness hook, not a
     speed path.)
   - TensorRT (later): `Kernel(op="KNN", target="tensorrt", plugin="SparcKNN",
     providers=("TensorrtExecutionProvider",), library="/opt/sparc/libsparc_trt_plugins.so")`; the
     TensorRT EP loads plugin libraries through its `trt_extra_plugin_lib_paths` provider option,
     which `provider_options_for` fills in.
3. `kernel_plan(manifest, providers)` reports, per op, the kernel chosen or "fallback"; the runtime
   prints it. Nothing else changes: graph inputs/outputs are the same either way.
A kernel is chosen for an op when its `providers` intersect the session's providers and (for a
library) the file exists; otherwise the op falls back to its function body.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from sparc.runtime.errors import SparcRuntimeError

if TYPE_CHECKING:
    import onnx

    ModelSource = str | os.PathLike | bytes | onnx.ModelProto  # what create_session takes

CUSTOM_DOMAIN = "sparc"
CUSTOM_OPS = ("KNN", "ColumnTopK", "TopKGather", "GroupedBagSum")
FALLBACK = "fallback (model-local function, standard ONNX)"


class KernelError(SparcRuntimeError, ValueError):
    """A kernel registration is malformed or its library cannot be loaded; the message says which."""


@dataclass(frozen=True)
class Kernel:
    """A native implementation of one `sparc` op for one target (see the module docstring)."""

    op: str  # one of CUSTOM_OPS
    target: str = "onnxruntime"  # "onnxruntime", "tensorrt", ...
    providers: tuple[str, ...] = ("CPUExecutionProvider",)  # execution providers the kernel serves
    library: str | None = None  # shared library with the kernel (ORT custom-op lib or TRT plugin lib)
    setup: Callable[[], None] | None = None  # run once before the first session (e.g. define a PyOp)
    domain: str = CUSTOM_DOMAIN  # domain the kernel answers to; graph nodes are renamed when different
    plugin: str | None = None  # TensorRT plugin name
    name: str = ""  # human-readable description for kernel_plan

    def describe(self) -> str:
        where = self.plugin or (Path(self.library).name if self.library else "python")
        return self.name or f"{self.target}:{self.domain}::{self.op} ({where})"


_REGISTRY: list[Kernel] = []
_SETUP_DONE: set[int] = set()


def register_kernel(kernel: Kernel) -> None:
    """Adds a kernel; a later registration for the same (op, target, providers) replaces the earlier."""
    if kernel.op not in CUSTOM_OPS:
        raise KernelError(f"Kernel.op={kernel.op!r}: sparc ops are {CUSTOM_OPS}")
    if not kernel.providers:
        raise KernelError(f"Kernel for {kernel.op}: name the execution providers it serves")
    _REGISTRY[:] = [
        k for k in _REGISTRY if (k.op, k.target, k.providers) != (kernel.op, kernel.target, kernel.providers)
    ]
    _REGISTRY.append(kernel)


def unregister_kernel(op: str, target: str | None = None) -> None:
    """Removes the kernels for `op` (of one target, or all)."""
    _REGISTRY[:] = [k for k in _REGISTRY if not (k.op == op and target in (None, k.target))]


def clear_kernels() -> None:
    _REGISTRY.clear()


def registered_kernels() -> list[Kernel]:
    return list(_REGISTRY)


def _manifest_ops(manifest) -> list[str]:
    return [c["name"] for c in manifest.custom_ops if c.get("domain", CUSTOM_DOMAIN) == CUSTOM_DOMAIN]


def _usable(kernel: Kernel, providers: Sequence[str]) -> bool:
    if not set(kernel.providers) & set(providers):
        return False
    return kernel.library is None or os.path.isfile(kernel.library)


def _choose(ops: Iterable[str], providers: Sequence[str]) -> dict[str, Kernel]:
    chosen = {}
    for op in ops:
        for k in reversed(_REGISTRY):
            if k.op == op and _usable(k, providers):
                chosen[op] = k
                break
    return chosen


def kernels_for(manifest, providers: Sequence[str] = ("CPUExecutionProvider",)) -> dict[str, Kernel]:
    """{op: kernel} for the manifest's custom ops that have a usable kernel (latest registration wins)."""
    return _choose(_manifest_ops(manifest), providers)


def kernel_plan(manifest, providers: Sequence[str] = ("CPUExecutionProvider",)) -> dict[str, str]:
    """{op: the kernel that will run it, or FALLBACK} for every custom op in the export."""
    chosen = kernels_for(manifest, providers)
    return {op: chosen[op].describe() if op in chosen else FALLBACK for op in _manifest_ops(manifest)}


def _run_setup(kernel: Kernel) -> None:
    if kernel.setup is not None and id(kernel.setup) not in _SETUP_DONE:
        kernel.setup()
        _SETUP_DONE.add(id(kernel.setup))


def _options(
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
        raise KernelError("shared_arena=True and arena=False contradict each other: choose one")
    so = ort.SessionOptions()
    if shared_arena and _register_shared_cpu_arena():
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
    libraries = []
    for kernel in chosen.values():
        _run_setup(kernel)
        if kernel.library and kernel.target == "onnxruntime" and kernel.library not in libraries:
            libraries.append(kernel.library)
    for lib in libraries:
        try:
            so.register_custom_ops_library(lib)
        except Exception as e:  # ORT raises a plain RuntimeError/Fail here
            raise KernelError(
                f"could not load custom-op library {lib}: {e}; unregister the kernel "
                f"or fix the library (the graphs also run without it)"
            ) from e
    return so


def session_options_for(manifest, providers: Sequence[str] = ("CPUExecutionProvider",), **options):
    """onnxruntime.SessionOptions with the available kernels of the manifest's custom ops registered.

    Ops without a usable kernel need nothing: ORT inlines their model-local functions. `options`:
    intra_op_threads, inter_op_threads, allow_spinning (off when ORT shares cores with other thread
    pools), sequential (ORT_SEQUENTIAL execution), log_severity (ORT's level, 3 = errors only),
    shared_arena, arena, memory_pattern (see create_session).
    """
    return _options(kernels_for(manifest, providers), **options)


def _provider_options(chosen: dict[str, Kernel], providers: Sequence[str]) -> list[dict]:
    out = []
    for p in providers:
        opts = {}
        if p == "TensorrtExecutionProvider":
            libs = sorted({k.library for k in chosen.values() if k.target == "tensorrt" and k.library})
            if libs:
                opts["trt_extra_plugin_lib_paths"] = ";".join(libs)
        out.append(opts)
    return out


def provider_options_for(manifest, providers: Sequence[str]) -> list[dict]:
    """Per-provider options (same order as `providers`) that plug registered plugin libraries in."""
    return _provider_options(kernels_for(manifest, providers), providers)


def _renamed(model: ModelSource, chosen: dict[str, Kernel]) -> str | bytes:
    """The model as ORT takes it (path or bytes), `sparc` nodes renamed into their kernel's domain."""
    renames = {op: k.domain for op, k in chosen.items() if k.domain != CUSTOM_DOMAIN}
    if not renames:
        return _plain(model)
    proto = _proto(model)
    used = set()
    for node in _all_nodes(proto):
        if node.domain == CUSTOM_DOMAIN and node.op_type in renames:
            node.domain = renames[node.op_type]
            used.add(node.domain)
    have = {o.domain for o in proto.opset_import}
    for dom in sorted(used - have):
        proto.opset_import.add(domain=dom, version=1)
    return proto.SerializeToString()


def _plain(model: ModelSource) -> str | bytes:
    if isinstance(model, (str, os.PathLike)):
        return str(model)
    if isinstance(model, (bytes, bytearray)):
        return bytes(model)
    return model.SerializeToString()  # an onnx.ModelProto


def _proto(model: ModelSource):
    import onnx

    if isinstance(model, (str, os.PathLike)):
        return onnx.load(str(model))
    if isinstance(model, (bytes, bytearray)):
        return onnx.load_from_string(bytes(model))
    proto = onnx.ModelProto()
    proto.CopyFrom(model)  # never rename the caller's nodes
    return proto


def model_ops(model: ModelSource) -> list[str]:
    """The `sparc`-domain ops a model's graph and functions call (what a manifest's custom_ops lists)."""
    proto = _proto(model) if isinstance(model, (str, os.PathLike, bytes, bytearray)) else model
    return sorted({n.op_type for n in _all_nodes(proto) if n.domain == CUSTOM_DOMAIN})


def model_for_session(
    manifest, graph: str, precision: str, providers: Sequence[str] = ("CPUExecutionProvider",)
) -> str | bytes:
    """What to hand to onnxruntime.InferenceSession: the graph path, or (when a chosen kernel answers
    to another domain, e.g. an onnxruntime-extensions PyOp) the serialized model with those nodes
    renamed into the kernel's domain."""
    return _renamed(manifest.graph_path(graph, precision), kernels_for(manifest, providers))


def _all_nodes(model):
    yield from model.graph.node
    for fn in model.functions:
        yield from fn.node


log = logging.getLogger(__name__)

_SHARED_ARENA: list[bool] = []  # [registered?] once per process; the ORT environment holds the allocator


def _register_shared_cpu_arena() -> bool:
    """One CPU arena for every session of the process that asks (`shared_arena=True`), growing by what is
    requested rather than to the next power of two. The runtime's three graph sessions otherwise keep
    three arenas, each at its own peak: tiny ORT fp32 pipelined peaks at 1118 MB with them, 938 MB with
    one shared arena, at the same frame time (708 vs 697 ms); the arena off entirely gives 731 MB but
    +15% per frame. False (and private arenas) where this onnxruntime cannot register one."""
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
    process, see _register_shared_cpu_arena), arena (False: no CPU arena, every run's memory goes back
    when it ends) and memory_pattern (False: no ORT memory pattern, tensors allocated one by one; see
    sparc.runtime.sessions.MEMORY_PATTERN for why the runtime's sessions run without it).
    """
    import onnxruntime as ort

    if ops is None:
        ops = model_ops(model) if _REGISTRY else ()
    chosen = _choose(ops, providers)
    so = _options(chosen, **options)
    popts = _provider_options(chosen, providers)
    for mine, extra in zip(popts, provider_options or ()):
        mine.update(extra)
    return ort.InferenceSession(
        _renamed(model, chosen), so, providers=list(providers), provider_options=popts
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
        manifest.graph_path(graph, precision, points), providers, ops=_manifest_ops(manifest), **session_kw
    )
