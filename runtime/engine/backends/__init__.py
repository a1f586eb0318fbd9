"""The three ways to run the graphs, behind one interface (`base.Backend`), and `make_backend`.

`sparc.runtime.engine.backends` is the folder runtime/engine/backends/ (setup.py maps the folders under one
import root).

- ort.py: `OrtBackend`, the exported ONNX graphs in ONNX Runtime (the edge path; no torch);
  ort_sessions.py makes every ORT session, custom_ops.py plugs native kernels of the `sparc` ops in;
- openvino.py: `OpenVinoBackend`, the FP32 or INT8 graphs compiled by OpenVINO for the CPU (the
  `openvino` extra, imported only when chosen);
- torch.py: `TorchBackend`, the checkpoint's torch stage modules (torch imported only when chosen).

Each backend module declares the precisions it runs (`PRECISIONS`); `BACKEND_PRECISIONS` collects them
without importing OpenVINO or torch.
"""

from __future__ import annotations

from sparc.runtime.engine.backends.base import Backend, BackendError
from sparc.runtime.engine.backends.openvino import RUN_PRECISIONS as _OPENVINO_PRECISIONS
from sparc.runtime.engine.backends.ort import PRECISIONS as _ORT_PRECISIONS
from sparc.runtime.engine.backends.torch import PRECISIONS as _TORCH_PRECISIONS
from sparc.runtime.engine.execution import ThreadBudget

# Which precisions each backend runs ("best": per graph the fastest that passed validation).
BACKEND_PRECISIONS: dict[str, tuple[str, ...]] = {
    "ort": _ORT_PRECISIONS,
    "openvino": _OPENVINO_PRECISIONS,
    "torch": _TORCH_PRECISIONS,
}
BACKENDS = tuple(BACKEND_PRECISIONS)


def make_backend(
    kind: str,
    manifest,
    precision: str = "fp32",
    *,
    providers: list[str] | None = None,
    budget: ThreadBudget | None = None,
    checkpoint: str | None = None,
    buckets_ahead: bool = True,
) -> Backend:
    """--backend ort | openvino | torch. precision "best": per graph the fastest that passed validation
    on this backend (ort: `ort_plan`; torch: fp32). buckets_ahead: open the radar buckets' graphs now,
    else each at its first frame (ort, openvino)."""
    if kind == "openvino":
        from sparc.runtime.engine.backends.openvino import OpenVinoBackend

        return OpenVinoBackend(manifest, precision, budget, buckets_ahead)
    if kind == "ort":
        from sparc.runtime.engine.backends.ort import OrtBackend

        return OrtBackend(manifest, precision, providers, budget, buckets_ahead)
    precision = "fp32" if precision == "best" else precision
    if kind == "torch":
        threads = max(budget.intra.values()) if budget and budget.intra else None
        from sparc.runtime.engine.backends.torch import TorchBackend

        return TorchBackend(manifest, precision, checkpoint, threads)
    raise BackendError(f"backend={kind!r}: use one of {BACKENDS}")
