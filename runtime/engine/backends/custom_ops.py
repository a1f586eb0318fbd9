"""Native kernels for the `sparc` custom ops, and the automatic fallback when there are none.

An export made with `--ops custom` holds nodes `sparc::KNN`, `sparc::ColumnTopK`,
`sparc::TopKGather`, `sparc::BilinearBagSum` (`sparc::GroupedBagSum` in exports made before it) and
`sparc::NeighbourAttention` (exports made before it hold its standard ops).
Every such graph also carries, for each of them, a model-local ONNX function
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
     `create_session` calls `SessionOptions.register_custom_ops_library(library)`.
   - onnxruntime-extensions Python op (`@onnx_op`), which always lives in the domain
     "ai.onnx.contrib": `Kernel(op="KNN", target="onnxruntime", setup=define_pyop,
     library=onnxruntime_extensions.get_library_path(), domain="ai.onnx.contrib")`; `setup` runs
     once (it defines the op) and `renamed` renames the graph's `sparc::KNN` nodes into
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

import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from sparc.runtime.errors import SparcRuntimeError

if TYPE_CHECKING:
    import onnx

    ModelSource = str | os.PathLike | bytes | onnx.ModelProto  # a graph file, its bytes or its proto

CUSTOM_DOMAIN = "sparc"
CUSTOM_OPS = ("KNN", "ColumnTopK", "TopKGather", "GroupedBagSum", "BilinearBagSum", "NeighbourAttention")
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


def any_registered() -> bool:
    """Whether any kernel is registered (reading a model's ops is needed only then)."""
    return bool(_REGISTRY)


def clear_kernels() -> None:
    _REGISTRY.clear()


def registered_kernels() -> list[Kernel]:
    return list(_REGISTRY)


def manifest_ops(manifest) -> list[str]:
    return [c["name"] for c in manifest.custom_ops if c.get("domain", CUSTOM_DOMAIN) == CUSTOM_DOMAIN]


def _usable(kernel: Kernel, providers: Sequence[str]) -> bool:
    if not set(kernel.providers) & set(providers):
        return False
    return kernel.library is None or os.path.isfile(kernel.library)


def choose(ops: Iterable[str], providers: Sequence[str]) -> dict[str, Kernel]:
    chosen = {}
    for op in ops:
        for k in reversed(_REGISTRY):
            if k.op == op and _usable(k, providers):
                chosen[op] = k
                break
    return chosen


def kernels_for(manifest, providers: Sequence[str] = ("CPUExecutionProvider",)) -> dict[str, Kernel]:
    """{op: kernel} for the manifest's custom ops that have a usable kernel (latest registration wins)."""
    return choose(manifest_ops(manifest), providers)


def kernel_plan(manifest, providers: Sequence[str] = ("CPUExecutionProvider",)) -> dict[str, str]:
    """{op: the kernel that will run it, or FALLBACK} for every custom op in the export."""
    chosen = kernels_for(manifest, providers)
    return {op: chosen[op].describe() if op in chosen else FALLBACK for op in manifest_ops(manifest)}


def _run_setup(kernel: Kernel) -> None:
    if kernel.setup is not None and id(kernel.setup) not in _SETUP_DONE:
        kernel.setup()
        _SETUP_DONE.add(id(kernel.setup))


def register_libraries(so, chosen: dict[str, Kernel]) -> None:
    """Runs the chosen kernels' setup hooks and registers their ONNX Runtime custom-op libraries on the
    SessionOptions `so`; KernelError naming a library ORT cannot load."""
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


def plugin_provider_options(chosen: dict[str, Kernel], providers: Sequence[str]) -> list[dict]:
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
    return plugin_provider_options(kernels_for(manifest, providers), providers)


def renamed(model: ModelSource, chosen: dict[str, Kernel]) -> str | bytes:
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


def _all_nodes(model):
    yield from model.graph.node
    for fn in model.functions:
        yield from fn.node
