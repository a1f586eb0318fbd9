"""What every `sparc-run` ends with, one process or sharded: the latency table and title, the report JSON,
the paths line and the exit code, written once for both.

Exit codes: 0 every frame ran (some may be degraded); 2 the run could not start (export, recording,
options); 3 every frame failed; 4 stopped by --on-error fail; 130 interrupted (Ctrl-C / SIGTERM).
"""

from __future__ import annotations

import json
import platform
import sys
from dataclasses import dataclass, field

import numpy as np

from sparc.atomic import atomic_write
from sparc.runtime.engine.execution import cpu_cores
from sparc.runtime.engine.realtime import format_summary as realtime_line
from sparc.runtime.engine.scheduler import views_dropped_summary
from sparc.runtime.engine.status import Status
from sparc.runtime.engine.timing import format_table
from sparc.runtime.io.recording import TABLE_FORMATS
from sparc.runtime.preprocess.memory import FAULTS, memory_events

EXIT_OK, EXIT_SETUP, EXIT_ALL_FAILED, EXIT_STOPPED, EXIT_INTERRUPTED = 0, 2, 3, 4, 130


@dataclass
class RunSummary:
    """A finished run as the report tells it, from one Detector or merged from the workers."""

    ended: str  # "complete", "interrupted" or "stopped (<why>)"
    variant: str
    schedule: str
    backend: dict  # the backend's describe()
    runner: str  # the title's account of what ran (per-graph plan, or workers x threads)
    scenes: list[str]
    total: int  # frames selected
    frames: list[dict]  # FrameStatus.to_dict() per frame run
    latency: dict  # Timings.summary() schema
    max_views: int  # the model's max_views_per_point (the views-dropped warning)
    input_notes: list[str] = field(default_factory=list)  # what reading the input changed, without an error
    tracking: dict | None = None  # --track: the tracker's stats
    tracking_line: str = ""  # --track: the stats in one line
    extra: dict = field(default_factory=dict)  # report blocks only this kind of run has (load, scaleout)
    tables: list[tuple[dict, str]] = field(default_factory=list)  # further latency tables (per worker)
    rate: str = ""  # the title's throughput, when measured over the whole run

    def counts(self) -> dict[str, int]:
        return {s.value: sum(f["status"] == s.value for f in self.frames) for s in Status}


def machine() -> dict:
    import onnxruntime as ort

    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cores": cpu_cores(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "onnxruntime": ort.__version__,
    }


def title(args, s: RunSummary) -> str:
    c = s.counts()
    return (
        f"sparc-run {s.variant} {args.precision} backend={s.backend.get('backend', args.backend)} "
        f"schedule={s.schedule} {s.runner}frames={len(s.frames)}/{s.total} ok={c['ok']} "
        f"degraded={c['degraded']} failed={c['failed']} ({s.ended}){s.rate}"
    )


def report(args, s: RunSummary) -> dict:
    """The report JSON: the keys every run has, in their order, then the run's own blocks."""
    out = {
        "command": sys.argv,
        "ended": s.ended,
        "export_dir": str(args.export_dir),
        "variant": s.variant,
        "precision": args.precision,
        "schedule": s.schedule,
        "backend": s.backend,
        "machine": machine(),
        "data": {
            "dataroot": args.data,
            "version": args.version if args.format in TABLE_FORMATS else None,  # a bag has no table folder
            "format": args.format,
            "split": args.split,
            "scenes": list(s.scenes),
        },
        "input_options": {  # what changes how the recording is read, as given
            "decode": args.decode,
            "intrinsic_scale": args.intrinsic_scale,
            "radar_buckets": args.radar_buckets,
            "on_error": args.on_error,
        },
        "input_notes": list(s.input_notes),
        "frames_total": s.total,
        "counts": s.counts(),
        "views_dropped": views_dropped_summary(s.frames),
        # what the temporal memory did: frames carried, resets by kind (time and pose faults included)
        "memory": memory_events(f.get("memory", "") for f in s.frames),
        "results": str(args.out),
        "latency": s.latency,
        "frames": s.frames,
    }
    if s.tracking is not None:
        out["tracks"], out["tracking"] = str(args.tracks), s.tracking
    return out | s.extra


def finish(args, s: RunSummary) -> int:
    """Prints the tables and warnings, writes the report, prints where the outputs are; the exit code."""
    print(format_table(s.latency, title(args, s)))
    for table, name in s.tables:
        print(format_table(table, name))
    if "realtime" in s.extra:
        print(realtime_line(s.extra["realtime"]))
    for note in s.input_notes:
        print(f"note: {note}", file=sys.stderr)
    rep = report(args, s)
    _print_views_dropped(rep, s.max_views)
    _print_memory_faults(rep["memory"])
    atomic_write(args.latency, json.dumps(rep, indent=1, default=str))
    print(
        f"results: {args.out}  report: {args.latency}"
        + (f"  tracks: {args.tracks} ({s.tracking_line})" if s.tracking is not None else "")
        + (f"  trace: {args.trace}" if getattr(args, "trace", None) else "")
    )
    return exit_code(s)


def exit_code(s: RunSummary) -> int:
    if s.ended == "interrupted":
        return EXIT_INTERRUPTED
    if s.ended != "complete":
        return EXIT_STOPPED
    failed = s.counts()[Status.FAILED.value]
    return EXIT_ALL_FAILED if s.frames and failed == len(s.frames) else EXIT_OK


def _print_views_dropped(rep: dict, max_views: int) -> None:
    """One line on stderr when perspective aggregation lost visible views in any frame of the run."""
    lost = rep["views_dropped"]
    if lost["total"]:
        print(
            f"warning: {lost['total']} perspective-aggregation sampling points in {lost['frames_affected']} "
            f"of {len(rep['frames'])} frames were visible in more cameras than the model samples "
            f"(max_views_per_point={max_views}) and lost a view (per frame: views_dropped in the report)",
            file=sys.stderr,
        )


def _print_memory_faults(memory: dict[str, int]) -> None:
    """One line on stderr when time or pose faults reset the temporal memory (per frame: its reasons)."""
    faults = {k: n for k, n in memory.items() if k in FAULTS}
    if faults:
        kinds = ", ".join(f"{k} {n}" for k, n in faults.items())
        print(
            f"warning: the temporal memory was reset on {sum(faults.values())} time or pose faults ({kinds}); "
            "each frame's reasons say what happened",
            file=sys.stderr,
        )
