"""`Detector`: the runtime as a library; `sparc-run` is a shell over it.

    from sparc.runtime import Detector, open_recording

    with Detector.from_export(EXPORT_DIR, schedule="pipelined") as det:
        for frame in open_recording(DATAROOT, "v1.0-mini", config=det):
            dets = det.step(frame)              # boxes (D, 9), scores, labels, status, reasons
            submission = dets.to_nuscenes()     # exactly what sparc-run writes for this sample
        print(det.timings.summary())

`det.run(frames, sinks=[...])` runs an iterator of frames under the configured schedule (sequential, concurrent or
pipelined: the next frame is read and preprocessed during inference) and yields each frame's
`Detections` in order; `step(frame)` runs one frame on the calling thread. Both go through the one
frame loop (`scheduler.Runner`), with one memory and one `Timings` for the Detector's life, so
`sparc-run`, the benchmark and an embedding program measure and detect the same way.
"""

from __future__ import annotations

import logging
import os
import threading
from collections import deque
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from sparc.config import SpaRCConfig
from sparc.runtime.engine.backends import make_backend
from sparc.runtime.engine.backends.autoschedule import auto_budget, auto_schedule
from sparc.runtime.engine.backends.base import Backend
from sparc.runtime.engine.detections import Detections
from sparc.runtime.engine.execution import parse_threads, resolve_providers
from sparc.runtime.engine.manifest import Manifest
from sparc.runtime.engine.options import DetectorConfig
from sparc.runtime.engine.scheduler import FrameStatus, Runner
from sparc.runtime.engine.schedules import Schedule, schedule_of
from sparc.runtime.engine.sinks import Sink
from sparc.runtime.engine.timing import Timings
from sparc.runtime.engine.tracker import Tracker
from sparc.runtime.errors import RunError
from sparc.runtime.preprocess.camera import CameraPreprocessor
from sparc.runtime.preprocess.memory import MemoryPolicy, MemorySnapshot, MemoryState
from sparc.runtime.preprocess.radar import RadarPreprocessor
from sparc.runtime.procstats import release_free_heap

log = logging.getLogger(__name__)


@dataclass
class _Loop:
    """The Detector's state across step()/run() calls: memory, timings, statuses, next frame index."""

    state: MemoryState
    timings: Timings
    statuses: list[FrameStatus] | deque[FrameStatus] = field(default_factory=list)  # deque: bounded
    next_index: int = 0


class Detector:
    """An export ready to run: backend sessions, preprocessors, the temporal memory and the timers.

    Thread-safety: a Detector holds one memory state and one set of sessions, and `step()` is not
    reentrant. Use one Detector per thread (each is independent; give each a thread budget with
    `threads=` so they do not oversubscribe the cores), or hold a lock around `step()` / a whole
    `run()`. Within `run()` the Detector uses worker threads of its own (schedules concurrent and
    pipelined); `stop()` may be called from any thread or a signal handler.
    """

    def __init__(self, manifest: Manifest, backend: Backend, options: DetectorConfig):
        """For a backend built elsewhere (e.g. the benchmark's torch modes); use `from_export` otherwise.
        options.schedule must be resolved (not AUTO)."""
        self.manifest, self.backend, self.options = manifest, backend, options.check()
        if self.options.execution.schedule == Schedule.AUTO:
            raise RunError("Detector(...) needs a resolved schedule; Detector.from_export resolves 'auto'")
        self.config: SpaRCConfig = manifest.config
        inputs = self.options.inputs
        self.camera_pre = CameraPreprocessor.from_config(
            self.config,
            on_error=inputs.on_error,
            decode_scale=inputs.decode,
            intrinsic_scale=inputs.intrinsic_scale,
        )
        self.radar_pre = RadarPreprocessor.from_config(
            self.config,
            on_error=inputs.on_error,
            buckets=getattr(backend, "radar_buckets", ()) if self.options.execution.radar_buckets else (),
        )
        self.tracker = None if self.options.tracker is None else Tracker(self.options.tracker)
        self._loop = self._new_loop()
        self._lock = threading.Lock()  # guards against reentrant use (see the class docstring)
        self._active: Runner | None = None
        self._closed = False
        self._views_warned = False  # views_dropped is logged once

    @classmethod
    def from_export(
        cls, export_dir: str | os.PathLike, config: DetectorConfig | None = None, **overrides
    ) -> Detector:
        """Loads EXPORT_DIR (manifest.json and graphs written by sparc-export) and opens its sessions.

        config: how to run (default `DetectorConfig()`); overrides: fields of any of its groups by name
        (e.g. precision="int8", schedule="pipelined", tracker=TrackerConfig()). Raises `ManifestError`
        (not an export, or one of another code version), `SessionError` (providers, threads, graphs ONNX
        Runtime cannot load), `BackendError` (torch or checkpoint missing) or `RunError` (a bad option);
        all derive from `SparcRuntimeError`.
        """
        options = (config or DetectorConfig()).with_overrides(**overrides).check()
        manifest = Manifest.load(export_dir)
        ex = options.execution
        resolved = resolve_providers(list(ex.providers))
        auto = auto_schedule(manifest, ex, resolved) if ex.schedule == Schedule.AUTO else None
        if auto is not None:  # measured: the schedule and its threads, with the reason for describe()
            ex = replace(ex, schedule=auto.schedule)
            options = replace(options, execution=ex)
        budget = auto_budget(auto, ex.threads) if auto else parse_threads(ex.threads, ex.schedule)
        model = make_backend(
            ex.backend,
            manifest,
            ex.precision,
            providers=resolved,
            budget=budget,
            checkpoint=ex.checkpoint,
            buckets_ahead=ex.buckets_ahead,
        )
        det = cls(manifest, model, options)
        det.schedule_choice = auto
        return det

    # --- running --------------------------------------------------------------------------------
    @property
    def schedule(self) -> Schedule:
        return self.options.execution.schedule

    @property
    def export_dir(self) -> Path:
        return self.manifest.export_dir

    @property
    def memory_policy(self) -> MemoryPolicy:
        """When the temporal memory is carried or reset (options.inputs: max_gap, max_speed,
        max_yaw_rate); every frame of step() and run(), from any source, goes through it."""
        return self.options.inputs.memory_policy()

    @property
    def timings(self) -> Timings:
        """Per-stage spans of every frame run so far; `.summary()` is the table sparc-run prints."""
        return self._loop.timings

    @property
    def statuses(self) -> list[FrameStatus]:
        """What happened to each frame run so far (the report's "frames"; with history_frames=N, the
        latest N frames)."""
        held = self._loop.statuses
        return held if isinstance(held, list) else list(held)

    def step(self, frame) -> Detections:
        """One frame in (from a recording or `Frame.from_arrays`), its detections out; the temporal
        memory is carried from the previous step (reset at a scene start, a new scene, and on a time or pose
        fault of `memory_policy`, which is then reported on the frame).
        Runs every stage on the calling thread. Not reentrant (see the class docstring)."""
        with self._use():
            runner = self._runner((), Schedule.SEQUENTIAL)
            dets = runner.step(frame, self._loop.next_index)
            self._loop.next_index += 1
            self._warn_views_dropped(dets)
            return dets

    def run(
        self, frames: Iterable, *, sinks: Sequence[Sink] = (), schedule: str | Schedule | None = None
    ) -> Iterator[Detections]:
        """Runs `frames` under the schedule (default: the Detector's), yielding each frame's Detections
        in order. sinks: each gets `add(frame, detections)` for every frame, after tracking, timed as
        its stage (e.g. a ResultsWriter: "write"; a renderer: "render"). Frames of a repeated pass
        (`open_recording(..., repeat=N)`, frame.loop > 0) are run and reported but not handed to the
        sinks again (one entry per sample: the first pass's). Stop early with `stop()` (after the frame
        in progress) or by closing the iterator."""
        chosen = self.options.execution.schedule if schedule is None else schedule_of(schedule)
        with self._use():
            runner = self._runner(sinks, chosen)
            self._active = runner
            try:
                for dets in runner.iter(frames):
                    self._loop.next_index = dets.index + 1
                    self._warn_views_dropped(dets)
                    yield dets
            finally:
                self._active = None

    def stop(self) -> None:
        """Ends a run() after the frame in progress (thread- and signal-handler-safe)."""
        runner = self._active
        if runner is not None:
            runner.stop()

    @property
    def stopped(self) -> bool:
        """True when the current (or last) run() was ended by stop()."""
        return self._last is not None and self._last.stopped

    def reset(self, *, timings: bool = False) -> None:
        """Forgets the temporal memory (as at the start of a drive); timings=True also starts new
        Timings and statuses (frame numbering starts again at 0)."""
        if timings:
            self._loop = self._new_loop()
        else:
            self._loop.state.reset()

    def memory_snapshot(self) -> MemorySnapshot:
        """A copy of the temporal memory between frames (what the next step() or run() frame is fed)."""
        return self._loop.state.snapshot()

    def restore_memory(self, snap: MemorySnapshot) -> None:
        """Makes `snap` (a `memory_snapshot()` of a Detector of the same export, on any backend) the
        temporal memory of the next frame: e.g. to run one frame on another Detector's memory, or to
        go on with a drive after a restart."""
        self._loop.state.restore(snap)

    def describe(self) -> dict:
        """What runs, for a report: backend, precision, providers, threads, custom-op kernels, and what
        `auto` chose for the schedule and why (schedule_choice)."""
        auto = self.schedule_choice
        return {**self.backend.describe(), **({"schedule_choice": auto.to_dict()} if auto else {})}

    def close(self) -> None:
        """Releases the sessions (the Detector cannot run afterwards)."""
        if not self._closed:
            self.backend.close()
            self._closed = True
            release_free_heap()  # the C heap the sessions freed, back to the system

    def __enter__(self) -> Detector:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- internals ------------------------------------------------------------------------------
    _last: Runner | None = None
    schedule_choice = None  # the ScheduleChoice of schedule="auto" (from_export), None otherwise

    def _new_loop(self) -> _Loop:
        bound = self.options.telemetry.history_frames
        return _Loop(
            MemoryState(self.backend.specs["fusion_decoder"], policy=self.memory_policy),
            Timings(self.options.telemetry.warmup, history=bound),
            [] if bound is None else deque(maxlen=bound),
        )

    def _warn_views_dropped(self, dets: Detections) -> None:
        """Logs the first frame whose perspective aggregation lost visible views (once per Detector)."""
        if not dets.views_dropped or self._views_warned:
            return
        self._views_warned = True
        log.warning(
            "frame %d (%s): %d perspective-aggregation sampling points were visible in more cameras than "
            "the model samples (max_views_per_point=%d) and lost a view: this rig's cameras overlap more "
            "than the model's config allows (the weights do not depend on it: export a checkpoint saved "
            "with a larger max_views_per_point). Every frame's count is in its report as views_dropped; "
            "this warning is not repeated.",
            dets.index,
            dets.sample_token,
            dets.views_dropped,
            self.config.max_views_per_point,
        )

    def _runner(self, sinks: Sequence[Sink], schedule: Schedule) -> Runner:
        if self._closed:
            raise RunError("this Detector was closed; create a new one with Detector.from_export")
        loop = self._loop
        runner = Runner(
            self.backend,
            self.camera_pre,
            self.radar_pre,
            loop.state,
            self.config.class_names,
            sinks=sinks,
            tracker=self.tracker,
            schedule=schedule,
            timings=loop.timings,
            score_threshold=self.options.outputs.score_threshold,
            max_boxes=self.options.outputs.max_boxes,
            first_index=loop.next_index,
        )
        runner.statuses = loop.statuses  # one status list across steps and runs
        self._last = runner
        return runner

    def _use(self):
        if not self._lock.acquire(blocking=False):
            raise RunError(
                "Detector.step()/run() called while another step or run is in progress on this "
                "Detector: use one Detector per thread or hold a lock"
            )
        return _Release(self._lock)


class _Release:
    def __init__(self, lock: threading.Lock):
        self._lock = lock

    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc) -> None:
        self._lock.release()
