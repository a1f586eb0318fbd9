"""What every backend is: `Backend.run(graph, feeds)` takes numpy arrays named as in `sparc.spec` and returns
the graph's outputs by spec name, whatever runs underneath; and the rules "best" uses to pick a precision
per graph from an export's validation records.

Radar shape buckets: a backend lists in `radar_buckets` the radar slot counts below max_radar_points it
can run the radar encoder and decoder at (the export's buckets), and `run` picks the graph by the slot
count of the feeds' `radar_valid` (`bucket_slots`), so the radar preprocessing alone decides which bucket
a frame uses.
"""

from __future__ import annotations

import functools
import threading
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Mapping

import numpy as np

from sparc.runtime.errors import SparcRuntimeError
from sparc.spec import BUCKET_GRAPHS, GraphSpec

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
    show what the buckets save: measured, the decoder at full size 371 vs 279 ms bucketed), and not bf16
    on a CPU without native bf16 (`native_bf16`): OpenVINO computes the bf16 hint in f32 there, the same
    arithmetic as fp32 (AVX2 EPYC: equal detections), so the two timings differ only by noise."""
    source = graph_precision or {}
    out = []
    for p in precisions:
        src = source.get(p, p)
        if p == "bf16" and not native_bf16():
            continue
        if src == "int8" and not int8_quantised(manifest, graph):
            continue
        if graph in BUCKET_GRAPHS and "fp32" in manifest.precisions and src in manifest.precisions:
            if set(manifest.radar_buckets("fp32")) - set(manifest.radar_buckets(src)):
                continue
        out.append(p)
    return out


NATIVE_BF16_FLAGS = frozenset({"amx_bf16", "avx512_bf16"})  # CPU flags of bf16 dot products


@functools.cache
def native_bf16() -> bool:
    """Whether this CPU has bf16 dot products (NATIVE_BF16_FLAGS, from /proc/cpuinfo; read once)."""
    from sparc.runtime.engine.backends.native.build import cpu_flags

    return bool(NATIVE_BF16_FLAGS & set(cpu_flags()))


def int8_quantised(manifest, graph: str) -> bool:
    """Whether the export's int8 graph of `graph` has INT8 nodes (its INT8 decisions' chosen op types);
    True where the manifest does not say."""
    decisions = manifest.data.get("validation", {}).get("int8_decisions", {}).get(graph) or []
    chosen = next((d for d in decisions if d.get("group") == "chosen"), None)
    return chosen is None or bool(chosen.get("op_types"))


class RadarBuckets(Mapping):
    """{slots: {graph: runner}} of a backend's radar buckets, each opened by `open_bucket(slots)` when
    the backend is built (`ahead`) or when the first frame that needs it runs. Ahead costs memory for
    buckets a recording may never use (OpenVINO compiles ~200 MB per tiny decoder bucket); on first
    use moves a compile into that frame (~2 s for a tiny decoder bucket on OpenVINO, 0.5 s on ONNX
    Runtime), which a live run feels and a recorded one does not."""

    def __init__(self, sizes, open_bucket: Callable[[int], dict], ahead: bool = True):
        self.sizes = tuple(sorted(sizes))
        self._open, self._opened = open_bucket, {}
        self._lock = threading.Lock()  # the concurrent schedules run bucket graphs from two threads
        if ahead:
            for slots in self.sizes:
                self[slots]

    def __getitem__(self, slots: int) -> dict:
        if slots not in self.sizes:
            raise KeyError(slots)
        with self._lock:
            if slots not in self._opened:
                self._opened[slots] = self._open(slots)
            return self._opened[slots]

    def __iter__(self) -> Iterator[int]:
        return iter(self.sizes)

    def __len__(self) -> int:
        return len(self.sizes)

    def __contains__(self, slots) -> bool:
        return slots in self.sizes

    @property
    def opened(self) -> tuple[int, ...]:
        """The buckets opened so far, ascending."""
        return tuple(sorted(self._opened))

    def clear(self) -> None:
        """Releases the opened buckets' runners."""
        with self._lock:
            self._opened.clear()


def bucket_slots(graph: str, feeds: dict, buckets) -> int | None:
    """The radar bucket (slot count) a BUCKET_GRAPHS graph runs for these feeds: the length of
    `radar_valid` when it is one of `buckets`, else None (the full-size graph, whose feed check
    names a wrong shape)."""
    if graph not in BUCKET_GRAPHS:
        return None
    slots = getattr(feeds.get("radar_valid"), "shape", (None,))[:1]
    return slots[0] if slots and slots[0] in buckets else None
