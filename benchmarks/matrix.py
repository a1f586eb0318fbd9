"""Which configurations a benchmark run measures: the one declaration of the configuration list.

A configuration is (variant, backend, precision, schedule, device). `BACKEND_KINDS` below declares every
backend once, with the precision ladder it runs:

- `ort`: the exported graphs in ONNX Runtime (the CPU provider, or CUDA/TensorRT with `--device cuda`),
  ladder fp32 / fp16 / int8 / best (the runtime's `BACKEND_PRECISIONS["ort"]`);
- `openvino`: the exported graphs compiled by OpenVINO for the CPU, ladder f32 / bf16 / int8 / best
  (`BACKEND_PRECISIONS["openvino"]`; fp32 is OpenVINO's f32 inference precision);
- `torch-eager`: the checkpoint's torch modules in FP32 eager mode (what a research-code user runs);
- `torch-bf16`: bfloat16 autocast + channels_last on the CPU (the strongest torch CPU configuration
  where bf16 is native; emulated elsewhere, and then left out like torch-compile-bf16);
- `torch-fp16`: FP16 on CUDA with one stream per branch (`--device cuda` only);
- `torch-compile`: torch.compile (inductor) FP32, the configuration a PyTorch user tries first;
- `torch-compile-bf16`: torch.compile with bf16 autocast + channels_last; timed where the CPU has native
  bf16 (AMX, AVX512-BF16), elsewhere listed as emulated unless `--backends` names it (`emulated`).

`best` is, per graph, the fastest precision that passed validation on that backend (the runtime's
`--precision best`); the row says which precision each graph ran in.

The default matrix keeps the run short: every ladder rung and torch baseline under the first schedule
given (sequential: rungs compare with each other and with the research-code loop on clean stage
times); the reference rung (ORT fp32) and each backend's `best` also under every other schedule (the
schedule comparison, and the pipelined throughput of the fastest configuration). `full=True` crosses
everything.
"""

from __future__ import annotations

from dataclasses import dataclass

from sparc.benchmarks.cpu_class import NATIVE_FLAGS
from sparc.benchmarks.errors import BenchmarkError
from sparc.runtime.engine.backends import BACKEND_PRECISIONS


@dataclass(frozen=True)
class BackendKind:
    """How one sparc-bench backend runs."""

    worker: str  # the worker's engine: "ort", "openvino" or "torch"
    mode: str  # the torch mode (benchmarks.torch_backend.TORCH_MODES), else the engine's name
    ladder: tuple[str, ...]  # the precisions it runs; a torch baseline has exactly one
    devices: tuple[str, ...]  # --device values it runs on
    native: str = ""  # a precision it needs native kernels for; elsewhere left out unless asked for


BACKEND_KINDS = {
    "ort": BackendKind("ort", "ort", BACKEND_PRECISIONS["ort"], ("cpu", "cuda")),
    "openvino": BackendKind("openvino", "openvino", BACKEND_PRECISIONS["openvino"], ("cpu",)),
    "torch-eager": BackendKind("torch", "eager", ("fp32",), ("cpu", "cuda")),
    "torch-bf16": BackendKind("torch", "bf16", ("bf16",), ("cpu",), native="bf16"),
    "torch-fp16": BackendKind("torch", "cuda-fp16", ("fp16",), ("cuda",)),
    "torch-compile": BackendKind("torch", "compile", ("fp32",), ("cpu",)),
    "torch-compile-bf16": BackendKind("torch", "compile-bf16", ("bf16",), ("cpu",), native="bf16"),
}
BACKENDS = tuple(BACKEND_KINDS)
LADDER_BACKENDS = tuple(b for b, k in BACKEND_KINDS.items() if k.worker != "torch")
# every precision some backend runs, in ladder order (the --precisions choices)
LADDER = tuple(dict.fromkeys(p for k in BACKEND_KINDS.values() for p in k.ladder if p != "best")) + ("best",)
REFERENCE = ("ort", "fp32")  # the rung measured under every schedule
CPU_BACKENDS = tuple(b for b, k in BACKEND_KINDS.items() if "cpu" in k.devices)
CUDA_BACKENDS = tuple(b for b, k in BACKEND_KINDS.items() if "cuda" in k.devices)
TORCH_BACKENDS = tuple(b for b, k in BACKEND_KINDS.items() if k.worker == "torch")


class MatrixError(BenchmarkError, ValueError):
    """A backend that does not fit the device, or an empty matrix."""


@dataclass(frozen=True)
class BenchConfig:
    """One measured configuration."""

    variant: str
    backend: str  # one of BACKENDS
    precision: str  # a rung of the backend's ladder
    schedule: str
    device: str = "cpu"

    @property
    def label(self) -> str:
        return f"{self.variant} {self.backend} {self.precision} {self.schedule}"

    @property
    def short(self) -> str:
        """The label without the variant (table rows within one variant)."""
        return f"{self.backend} {self.precision} {self.schedule}"

    @property
    def kind(self) -> BackendKind:
        return BACKEND_KINDS[self.backend]

    @property
    def worker_backend(self) -> str:
        return self.kind.worker

    @property
    def mode(self) -> str:
        return self.kind.mode

    @property
    def is_torch(self) -> bool:
        return self.kind.worker == "torch"

    def to_dict(self) -> dict:
        return {
            "variant": self.variant,
            "backend": self.backend,
            "precision": self.precision,
            "schedule": self.schedule,
            "device": self.device,
            "label": self.label,
        }


def default_backends(device: str, openvino_installed: bool) -> list[str]:
    """--backends when none are given: every backend of the device (openvino only when installed)."""
    return [
        b for b, k in BACKEND_KINDS.items() if device in k.devices and (b != "openvino" or openvino_installed)
    ]


def check_backends(backends: list[str], device: str) -> None:
    allowed = CUDA_BACKENDS if device == "cuda" else CPU_BACKENDS
    bad = [b for b in backends if b not in allowed]
    if bad:
        raise MatrixError(
            f"--backends {' '.join(bad)}: not available with --device {device} (use {', '.join(allowed)})"
        )


def _schedules_of(backend: str, precision: str, schedules: list[str], full: bool) -> list[str]:
    if full:
        return list(schedules)
    if (backend, precision) == REFERENCE or (precision == "best" and backend in LADDER_BACKENDS):
        return list(schedules)
    return list(schedules[:1])


def build_matrix(
    variants: list[str],
    backends: list[str],
    precisions: list[str],
    schedules: list[str],
    device: str = "cpu",
    full: bool = False,
) -> list[BenchConfig]:
    """The configurations to measure, grouped by variant, in a stable order: per backend its ladder
    rungs among `precisions` (a torch baseline runs its own precision whatever `precisions` says)."""
    check_backends(backends, device)
    if not (variants and backends and precisions and schedules):
        raise MatrixError("variants, backends, precisions and schedules must each name at least one")
    out: list[BenchConfig] = []
    for v in variants:
        for b in backends:
            kind = BACKEND_KINDS[b]
            rungs = kind.ladder if kind.worker == "torch" else [p for p in kind.ladder if p in precisions]
            for p in rungs:
                out += [BenchConfig(v, b, p, s, device) for s in _schedules_of(b, p, schedules, full)]
    return out


def emulated(configs: list[BenchConfig], native: tuple[str, ...], asked: list[str]) -> dict[str, str]:
    """{label: why} of the configurations that need native kernels this CPU lacks (`native`: the CPU
    class's native precisions) and whose backend `asked` (the --backends given) does not name: their
    times would say what emulation costs, not what the configuration gives where it is meant to run."""
    out = {}
    for c in configs:
        need = c.kind.native
        if need and need not in native and c.backend not in asked:
            out[c.label] = (
                f"{need} is emulated on this CPU (none of {', '.join(sorted(NATIVE_FLAGS[need]))}): "
                f"not timed; name {c.backend} in --backends to time it anyway"
            )
    return out


def export_precisions(configs: list[BenchConfig], graph_precisions: tuple[str, ...]) -> tuple[str, ...]:
    """The graph precisions an export needs for `configs` (fp32 always: OpenVINO f32/bf16 compile the fp32
    graphs and the torch baselines share their interface); `best` asks for every graph precision."""
    want = {"fp32"}
    for c in configs:
        if c.is_torch:
            continue
        want |= set(graph_precisions) if c.precision == "best" else {c.precision}
    return tuple(p for p in graph_precisions if p in want)
