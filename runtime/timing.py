"""One timer API for every stage of the frame loop (DESIGN.md, "Latency breakdown").

Every stage of every frame is recorded as a `Span` (stage, frame, thread, start, end) on one
monotonic clock, from whichever thread runs it. From the spans come:

- per stage: mean, p50, p90, p99 and max over the frames after warm-up;
- `frame_wall`: the time one frame costs the run, i.e. from the end of the previous frame's last
  stage to the end of this frame's last stage (the steady-state period; for the first frame, from the
  start of the run); this is what a pipelined schedule shortens;
- `frame_latency`: from this frame's first stage start to its last stage end (pipelined: includes
  the time a prefetched frame waits for the previous frame's inference);
- `sum_of_stages`: the time the stages of the frame would take one after the other;
- `concurrency_saved`: sum_of_stages - frame_wall (positive when stages overlapped).

The table printed at the end of a run and the latency JSON come from the same `summary()`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

# Stages in the order data flows (DESIGN.md); unknown stage names are listed after these.
STAGES = (
    "read",
    "camera_preprocess",
    "radar_preprocess",
    "camera_backbone",
    "radar_encoder",
    "fusion_decoder",
    "postprocess",
    "write",
)
DERIVED = ("sum_of_stages", "frame_latency", "frame_wall", "concurrency_saved")
STAT_KEYS = ("mean", "p50", "p90", "p99", "max")


@dataclass(frozen=True)
class Span:
    """One timed stage of one frame; times are seconds on `time.perf_counter`'s clock."""

    stage: str
    frame: int
    thread: str
    start: float
    end: float

    @property
    def duration(self) -> float:
        return self.end - self.start


def stats_ms(values_s: list[float]) -> dict[str, float]:
    """mean, p50, p90, p99, max (milliseconds) and n of a list of durations in seconds."""
    if not values_s:
        return {"n": 0, **{k: float("nan") for k in STAT_KEYS}}
    v = np.asarray(values_s, dtype=np.float64) * 1e3
    p50, p90, p99 = np.percentile(v, [50, 90, 99])
    return {
        "n": int(v.size),
        "mean": float(v.mean()),
        "p50": float(p50),
        "p90": float(p90),
        "p99": float(p99),
        "max": float(v.max()),
    }


class Timings:
    """Thread-safe recorder of stage spans; `warmup` = frames left out of the statistics.

    Frames are identified by their index in the run (0, 1, ...). A frame is complete once
    `frame_done(index)` was called; only complete frames enter the statistics.
    """

    def __init__(self, warmup: int = 1):
        if warmup < 0:
            raise ValueError(f"warmup={warmup}: use 0 or more frames")
        self.warmup = warmup
        self.spans: list[Span] = []
        self.done: list[int] = []  # frame indices in completion order
        self.t0 = time.perf_counter()
        self._lock = threading.Lock()

    @contextmanager
    def stage(self, name: str, frame: int) -> Iterator[None]:
        """Times the body as stage `name` of frame `frame` (recorded even when the body raises)."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self.add(name, frame, start, time.perf_counter())

    def add(self, name: str, frame: int, start: float, end: float, thread: str | None = None) -> None:
        span = Span(name, frame, thread or threading.current_thread().name, start, end)
        with self._lock:
            self.spans.append(span)

    def frame_done(self, frame: int) -> None:
        with self._lock:
            self.done.append(frame)

    # --- statistics -----------------------------------------------------------------------------
    def _by_frame(self) -> dict[int, list[Span]]:
        out: dict[int, list[Span]] = {}
        with self._lock:
            for s in self.spans:
                out.setdefault(s.frame, []).append(s)
        return out

    def per_frame(self) -> dict[int, dict[str, float]]:
        """{frame: {stage: seconds, ..., derived quantities}} for every complete frame."""
        by_frame, out, prev_end = self._by_frame(), {}, self.t0
        for f in self.done:
            spans = by_frame.get(f, [])
            if not spans:
                continue
            row: dict[str, float] = {}
            for s in spans:
                row[s.stage] = row.get(s.stage, 0.0) + s.duration
            first, last = min(s.start for s in spans), max(s.end for s in spans)
            row["sum_of_stages"] = sum(s.duration for s in spans)
            row["frame_latency"] = last - first
            row["frame_wall"] = max(last - prev_end, 0.0)
            row["concurrency_saved"] = row["sum_of_stages"] - row["frame_wall"]
            out[f] = row
            prev_end = max(prev_end, last)
        return out

    def stage_names(self) -> list[str]:
        with self._lock:
            seen = {s.stage for s in self.spans}
        return [s for s in STAGES if s in seen] + sorted(seen - set(STAGES))

    def summary(self) -> dict:
        """{"warmup", "frames", "frames_measured", "stages": {stage: stats}, derived: stats}.

        Statistics use the complete frames after the first `warmup` completed ones; when a run has
        no frame after warm-up, all complete frames are used and "warmup_applied" is False."""
        rows = self.per_frame()
        order = [f for f in self.done if f in rows]
        measured = order[self.warmup :] or order
        names = self.stage_names()
        return {
            "warmup": self.warmup,
            "warmup_applied": len(order) > self.warmup,
            "frames": len(order),
            "frames_measured": len(measured),
            "stages": {n: stats_ms([rows[f][n] for f in measured if n in rows[f]]) for n in names},
            **{d: stats_ms([rows[f][d] for f in measured]) for d in DERIVED},
        }


def format_table(summary: dict, title: str = "") -> str:
    """The latency table printed at the end of a run (milliseconds)."""
    head = f"{'stage':<20}" + "".join(f"{k:>10}" for k in STAT_KEYS) + f"{'n':>6}"
    lines = [title] if title else []
    note = "" if summary["warmup_applied"] else " (too few frames: warm-up not excluded)"
    lines.append(
        f"latency in ms over {summary['frames_measured']} of {summary['frames']} frames after "
        f"{summary['warmup']} warm-up{note}"
    )
    lines += [head, "-" * len(head)]

    def row(name: str, st: dict) -> str:
        return f"{name:<20}" + "".join(f"{st[k]:>10.2f}" for k in STAT_KEYS) + f"{st['n']:>6}"

    lines += [row(n, st) for n, st in summary["stages"].items()]
    lines.append("-" * len(head))
    lines += [row(d, summary[d]) for d in DERIVED]
    return "\n".join(lines)
