"""Native kernels of the `sparc` ops for OpenVINO: a C++ extension library built on this machine.

`sparc::NeighbourAttention` (neighbour_attention.cpp), the decoder's local self-attention: per query,
every head's dot products with its valid neighbours' key rows (each row read once for all heads, where
it lies), the masked softmax and the values' rows added with the weights, nothing gathered; the queries
split over OpenVINO's threads. And two ops of perspective aggregation's sample-and-sum, each an OpenVINO
operation whose bags are split over OpenVINO's threads: `sparc::BilinearBagSum` (bilinear_bag_sum.cpp), the four corners of each
sample computed in the kernel and their rows read once where they lie, the group and corner weights
applied in registers, samples and corners that weigh nothing never read; and `sparc::GroupedBagSum`
(grouped_bag_sum.cpp), the same sum over given rows (exports made before BilinearBagSum). The ONNX
frontend maps the export's `sparc` nodes onto them (extension.cpp). Without the library BilinearBagSum
runs as its corner rows into OpenVINO's EmbeddingBagPackedSum (openvino_graph.py); under ONNX Runtime
the ops always run their ONNX function bodies (docs/architecture.md, "Native kernels").

`openvino_kernels()` says whether the library is there and why, once per process, by the mode in
`$SPARC_NATIVE_KERNELS`:
- "build" (default): a cached library, else built now on first use (cmake + a C++ compiler; about a
  minute, once per OpenVINO version, CPU and source change), else the fallback with the reason;
- "load": a cached library only (built by `sparc-build-kernels`), never a build at run time;
- "off": always the fallback.
"""

from __future__ import annotations

import os

from sparc.runtime.engine.backends.native.build import NativeStatus, build, cached
from sparc.runtime.errors import SparcRuntimeError

MODE_ENV = "SPARC_NATIVE_KERNELS"
MODES = ("build", "load", "off")
OPS = ("GroupedBagSum", "BilinearBagSum", "NeighbourAttention")  # the sparc ops the library implements
_STATUS: dict[str, NativeStatus] = {}  # mode -> this process's answer


class NativeError(SparcRuntimeError, ValueError):
    """A bad $SPARC_NATIVE_KERNELS value; the message lists the valid ones."""


def mode() -> str:
    value = os.environ.get(MODE_ENV, "build").strip().lower() or "build"
    if value not in MODES:
        raise NativeError(f"{MODE_ENV}={value!r}: use one of {MODES} (or leave it unset: build)")
    return value


def openvino_kernels() -> NativeStatus:
    """The extension library for this machine by `mode()`, or the reason the ops run their fallbacks."""
    m = mode()
    if m == "off":
        return NativeStatus(None, f"{MODE_ENV}=off")
    if m not in _STATUS:
        found = cached()
        if found is None and m == "load":
            found = NativeStatus(None, f"not built ({MODE_ENV}=load): run sparc-build-kernels")
        _STATUS[m] = found or build(verbose=True)
    return _STATUS[m]


def forget() -> None:
    """Drops this process's answer (the next `openvino_kernels()` looks again)."""
    _STATUS.clear()


__all__ = ["MODE_ENV", "OPS", "NativeError", "NativeStatus", "build", "forget", "mode", "openvino_kernels"]
