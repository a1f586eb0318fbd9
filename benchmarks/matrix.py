"""Which configurations a benchmark run measures.

A configuration is (variant, backend, precision, schedule, device). Backends on the command line:

- `ort`: the exported graphs in ONNX Runtime (the CPU provider, or CUDA/TensorRT with `--device cuda`);
- `torch-eager`: the checkpoint's torch modules in FP32 eager mode (what a research-code user runs);
- `torch-bf16`: bfloat16 autocast + channels_last on the CPU (the strongest torch CPU configuration);
- `torch-fp16`: FP16 on CUDA with one stream per branch (`--device cuda` only).

The default matrix keeps the run short: ONNX Runtime FP32 under every schedule, every other ORT
precision under the last schedule given (the runtime's default, pipelined), and each torch backend
under the first schedule (sequential: the research-code loop). `full=True` crosses everything.
"""

from __future__ import annotations

from dataclasses import dataclass

from sparc.benchmarks.errors import BenchmarkError

BACKENDS = ("ort", "torch-eager", "torch-bf16", "torch-fp16")
CPU_BACKENDS = ("ort", "torch-eager", "torch-bf16")
CUDA_BACKENDS = ("ort", "torch-eager", "torch-fp16")
# backend -> (worker backend, torch mode, precision it runs at; None = the --precisions)
_BACKEND_KIND = {
    "ort": ("ort", "ort", None),
    "torch-eager": ("torch", "eager", "fp32"),
    "torch-bf16": ("torch", "bf16", "bf16"),
    "torch-fp16": ("torch", "cuda-fp16", "fp16"),
}


class MatrixError(BenchmarkError, ValueError):
    """A backend that does not fit the device, or an empty matrix."""


@dataclass(frozen=True)
class BenchConfig:
    """One measured configuration."""

    variant: str
    backend: str  # one of BACKENDS
    precision: str  # fp32 / fp16 (ORT graphs), bf16 / fp16 (torch autocast / half)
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
    def worker_backend(self) -> str:
        return _BACKEND_KIND[self.backend][0]

    @property
    def mode(self) -> str:
        return _BACKEND_KIND[self.backend][1]

    def to_dict(self) -> dict:
        return {
            "variant": self.variant,
            "backend": self.backend,
            "precision": self.precision,
            "schedule": self.schedule,
            "device": self.device,
            "label": self.label,
        }


def check_backends(backends: list[str], device: str) -> None:
    allowed = CUDA_BACKENDS if device == "cuda" else CPU_BACKENDS
    bad = [b for b in backends if b not in allowed]
    if bad:
        raise MatrixError(
            f"--backends {' '.join(bad)}: not available with --device {device} (use {', '.join(allowed)})"
        )


def build_matrix(
    variants: list[str],
    backends: list[str],
    precisions: list[str],
    schedules: list[str],
    device: str = "cpu",
    full: bool = False,
) -> list[BenchConfig]:
    """The configurations to measure, grouped by variant, in a stable order."""
    check_backends(backends, device)
    if not (variants and backends and precisions and schedules):
        raise MatrixError("variants, backends, precisions and schedules must each name at least one")
    out: list[BenchConfig] = []
    for v in variants:
        for b in backends:
            fixed = _BACKEND_KIND[b][2]
            if fixed is not None:  # torch: one precision of its own
                for s in schedules if full else schedules[:1]:
                    out.append(BenchConfig(v, b, fixed, s, device))
                continue
            for p in precisions:
                use = schedules if full or p == precisions[0] else schedules[-1:]
                out += [BenchConfig(v, b, p, s, device) for s in use]
    return out
