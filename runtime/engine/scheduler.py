"""The frame loop: the one place that wires and times the stages (docs/architecture.md, "One frame, end to end").

Per frame: read -> camera preprocess -> radar preprocess -> camera backbone -> radar encoder ->
fusion decoder (with the memory state) -> postprocess (global boxes) -> write. Schedules
(`sparc.runtime.engine.status.Schedule`):

- `sequential`: every stage on the calling thread, one after the other.
- `concurrent`: the camera branch (preprocess + backbone) and the radar branch (preprocess + encoder)
  run at the same time on two worker threads; the decoder waits for both.
- `pipelined`: a prefetch thread reads and preprocesses frame i+1 while frame i is inferred; the
  backbone and the radar encoder run at the same time as under `concurrent`.

ONNX Runtime (and torch) release the GIL while they compute, so threads overlap for real. Every
schedule computes the same function of the same arrays, so detections are identical; only the
timing differs. A frame that fails (bad input, a stage error) is recorded with its reason and an
empty box list, and the loop goes on. `stop()` (e.g. from a signal handler) ends the run after the
frame in progress; a KeyboardInterrupt ends it at once; either way every finished frame is written.
`Detector` (detector.py) is the public face of this loop; sparc-run and the benchmark go through it.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from sparc.runtime.engine.backends.base import Backend
from sparc.runtime.engine.detections import Detections
from sparc.runtime.engine.schedules import SCHEDULES, Schedule
from sparc.runtime.engine.sinks import Sink, stage_of
from sparc.runtime.engine.status import StageIssue, Status
from sparc.runtime.engine.timing import Timings
from sparc.runtime.engine.tracker import Tracker
from sparc.runtime.errors import SparcRuntimeError
from sparc.runtime.io.errors import FrameIssue
from sparc.runtime.io.frame import Frame
from sparc.runtime.io.load import load_frame
from sparc.runtime.postprocess.boxes import to_submission_boxes
from sparc.runtime.preprocess.memory import MemoryState
from sparc.runtime.preprocess.result import Preprocess
from sparc.runtime.procstats import rss_mb
from sparc.spec import VIEWS_DROPPED

OK, DEGRADED, FAILED = Status.OK, Status.DEGRADED, Status.FAILED


class SchedulerError(SparcRuntimeError, ValueError):
    """An unknown schedule or a wiring mistake."""


@dataclass
class FrameStatus:
    """What happened to one frame; `to_dict()` is its entry in the report JSON."""

    index: int
    scene: str = ""
    sample_token: str = ""
    status: Status = OK
    errors: list[str] = field(default_factory=list)  # why the frame failed (first: the cause)
    issues: list[FrameIssue] = field(default_factory=list)  # degraded inputs, in data-flow order
    memory: str = ""
    boxes: int = 0
    dropped: dict = field(default_factory=dict)
    # perspective-aggregation sampling points that lost a visible view to the model's
    # max_views_per_point (the decoder's views_dropped); 0 on a rig like nuScenes'
    views_dropped: int = 0
    inputs: dict = field(default_factory=dict)
    loop: int = 0  # the pass over the recording (recording.Loops; 0 without --repeat)
    rss_mb: float = 0.0  # the process's resident memory when the frame finished (procstats.rss_mb)

    @property
    def reasons(self) -> list[str]:
        """Errors, then issues, as text (the report's "reasons")."""
        return [*self.errors, *(str(i) for i in self.issues)]

    def to_dict(self) -> dict:
        return {
            "index": self.index,
            "scene": self.scene,
            "sample_token": self.sample_token,
            "status": self.status.value,
            "reasons": self.reasons,
            "memory": self.memory,
            "boxes": self.boxes,
            "dropped": self.dropped,
            "views_dropped": self.views_dropped,
            "inputs": self.inputs,
            "loop": self.loop,
            "rss_mb": round(self.rss_mb, 1),
        }


def views_dropped_summary(frames: list[dict]) -> dict:
    """The run's views_dropped from its frames' report entries (FrameStatus.to_dict()): sampling
    points that lost a visible view over all frames, and the frames where any did."""
    counts = [int(f.get("views_dropped", 0)) for f in frames]
    return {"total": sum(counts), "frames_affected": sum(c > 0 for c in counts)}


_PARTS = ("read", "camera", "radar", "decode")


@dataclass
class _Work:
    """A frame in flight: its arrays so far, and issues / errors per part (kept apart so that the
    branches, which may run at the same time, report in the same order under every schedule)."""

    index: int
    frame: object = None
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    issues: dict[str, list[FrameIssue]] = field(default_factory=lambda: {p: [] for p in _PARTS})
    errors: dict[str, str] = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    kept: np.ndarray | None = None  # decoder rows that became submission boxes

    @property
    def error(self) -> str | None:
        """The first error in data-flow order, None when the frame is fine so far."""
        return next((self.errors[p] for p in _PARTS if p in self.errors), None)

    def all_issues(self) -> list[FrameIssue]:
        return [i for p in _PARTS for i in self.issues[p]]


def _describe(e: BaseException) -> str:
    return f"{type(e).__name__}: {e}"


class Runner:
    """Runs frames through preprocessing, a backend, the memory, postprocessing, tracking and the sinks.

    camera_pre / radar_pre: Preprocess callables (Frame -> StageInput: images + ego2img /
    radar_points + radar_valid, with their FrameIssues and info). tracker: None, or a Tracker run as the
    "track" stage on each frame's boxes (its tracks in Detections.tracks). sinks: each gets
    `add(frame, detections)` per frame, timed as its stage (`sinks.stage_of`); a frame of a repeated
    pass (`frame.loop > 0`, recording.Loops) is not handed on again: outputs hold each sample once,
    with the first pass's boxes (every pass starts from a reset memory). first_index: the index of the
    first frame (a Detector numbers frames across runs). on_frame(status) after each frame;
    on_outputs(status, frame, outputs) gets every graph output of a processed frame (tests).
    """

    def __init__(
        self,
        backend: Backend,
        camera_pre: Preprocess,
        radar_pre: Preprocess,
        state: MemoryState,
        class_names: tuple[str, ...],
        *,
        sinks: Sequence[Sink] = (),
        tracker: Tracker | None = None,
        schedule: str | Schedule = Schedule.SEQUENTIAL,
        timings: Timings | None = None,
        score_threshold: float = 0.0,
        max_boxes: int = 500,
        first_index: int = 0,
        on_frame: Callable[[FrameStatus], None] | None = None,
        on_outputs: Callable[[FrameStatus, object, dict], None] | None = None,
    ):
        if schedule not in SCHEDULES:
            raise SchedulerError(f"schedule={schedule!r}: use one of {list(SCHEDULES)}")
        self.backend, self.camera_pre, self.radar_pre = backend, camera_pre, radar_pre
        self.state, self.class_names = state, tuple(class_names)
        self.sinks, self.tracker = tuple(sinks), tracker
        self.schedule = Schedule(schedule)
        self.first_index = int(first_index)
        self.timings = timings or Timings()
        self.score_threshold, self.max_boxes = score_threshold, max_boxes
        self.on_frame, self.on_outputs = on_frame, on_outputs
        self.statuses: list[FrameStatus] = []
        self._stop = threading.Event()

    def stop(self) -> None:
        """Asks the loop to end after the frame in progress (thread- and signal-handler-safe)."""
        self._stop.set()

    @property
    def stopped(self) -> bool:
        """True when the run ended because stop() was called."""
        return self._stop.is_set()

    # --- stages -------------------------------------------------------------------------------
    def _read(self, it: Iterator, index: int) -> _Work | None:
        """Next frame from the source, None at the end; a source error becomes a failed frame."""
        work = _Work(index)
        with self.timings.stage("read", index):
            try:
                work.frame = next(it)
            except StopIteration:
                return None
            except Exception as e:  # a source that cannot produce this frame
                work.errors["read"] = f"read: {_describe(e)}"
                return work
            if isinstance(work.frame, Frame) and work.frame.error is None:
                try:  # the sensor files into the frame's records (an unreadable one: its read_error)
                    work.frame = load_frame(work.frame)
                except Exception as e:
                    work.errors["read"] = f"read: {_describe(e)}"
        work.issues["read"] += list(getattr(work.frame, "issues", []))
        if getattr(work.frame, "error", None) is not None:  # the source could not build this frame
            work.errors["read"] = f"read: {work.frame.error}"
        return work

    def _pre(self, work: _Work, which: str) -> None:
        if "read" in work.errors or work.frame is None:
            return
        fn = self.camera_pre if which == "camera" else self.radar_pre
        with self.timings.stage(f"{which}_preprocess", work.index):
            try:
                result = fn(work.frame)
                arrays, issues, info = result.arrays, list(result.issues), dict(result.info)
            except Exception as e:
                work.errors[which] = f"{which} preprocess: {_describe(e)}"
                return
        work.arrays.update(arrays)
        if info:
            work.info[which] = info
        work.issues[which] += issues

    def _infer(self, work: _Work, graph: str, part: str) -> None:
        if work.errors.get(part) is not None or work.errors.get("read") is not None:
            return
        with self.timings.stage(graph, work.index):
            try:
                work.arrays.update(self.backend.run(graph, work.arrays))
            except Exception as e:
                work.errors[part] = f"{graph}: {_describe(e)}"

    def _camera_branch(self, work: _Work, preprocess: bool) -> None:
        if preprocess:
            self._pre(work, "camera")
        self._infer(work, "camera_backbone", "camera")

    def _radar_branch(self, work: _Work, preprocess: bool) -> None:
        if preprocess:
            self._pre(work, "radar")
        self._infer(work, "radar_encoder", "radar")

    def _decode(self, work: _Work, status: FrameStatus) -> list[dict]:
        """Decoder with the memory, then postprocessing; returns the submission boxes."""
        frame = work.frame
        with self.timings.stage("fusion_decoder", work.index):
            try:
                feeds, info = self.state.feeds(frame)
                outs = self.backend.run("fusion_decoder", {**work.arrays, **feeds})
                views_dropped = int(outs[VIEWS_DROPPED].sum())
                poisoned = self.state.commit(frame, outs)
            except Exception as e:
                work.errors["decode"] = f"fusion_decoder: {_describe(e)}"
                return []
        status.memory = info.to_dict()["memory"]
        status.views_dropped = views_dropped
        if info.fault is not None:  # a time or pose fault (MemoryPolicy) reset the memory
            work.issues["decode"].append(info.fault)
        if poisoned:
            work.issues["decode"].append(StageIssue("memory_nan", poisoned, "memory reset"))
        work.arrays.update(outs)
        with self.timings.stage("postprocess", work.index):
            try:
                boxes, report = to_submission_boxes(
                    outs,
                    frame.ref2global,
                    frame.sample_token,
                    self.class_names,
                    self.score_threshold,
                    self.max_boxes,
                )
            except Exception as e:
                work.errors["decode"] = f"postprocess: {_describe(e)}"
                return []
        status.dropped = report.to_dict()
        work.kept = report.indices
        if report.nonfinite:
            work.issues["decode"].append(
                StageIssue(
                    "boxes_nonfinite",
                    f"{report.nonfinite} boxes with NaN/inf values or non-positive sizes dropped",
                    "boxes dropped",
                )
            )
        return boxes

    def _finish(self, work: _Work, boxes: list[dict], status: FrameStatus) -> Detections:
        issues = work.all_issues()
        if work.error is not None:
            status.status, boxes = FAILED, []
        elif issues:
            status.status = DEGRADED
        status.errors = [work.error] if work.error else []
        status.issues = issues
        status.memory = status.memory or "not run"
        status.inputs = {k: work.info[k] for k in _PARTS if k in work.info}
        status.boxes = len(boxes)
        dets = self._detections(work, boxes, status)
        self._track(work, dets)
        if work.frame is not None and status.loop == 0:  # a repeated pass: its first pass wrote the sample
            dets = self._hand_on(work, dets, status)
        self.timings.frame_done(work.index)
        status.rss_mb = rss_mb()
        self.statuses.append(status)
        if self.on_outputs is not None and status.status != FAILED:
            self.on_outputs(status, work.frame, work.arrays)
        if self.on_frame is not None:
            self.on_frame(status)
        return dets

    def _track(self, work: _Work, dets: Detections) -> None:
        """The "track" stage: dets.tracks from the tracker, which starts afresh where the memory was not
        carried (scene start, new scene, gap) and is cleared by a failed frame or one without a time."""
        if self.tracker is None:
            return
        with self.timings.stage("track", work.index):
            timestamp_us = getattr(work.frame, "timestamp_us", None)
            if timestamp_us is None or dets.status == FAILED:
                self.tracker.reset()
                dets.tracks = []
                return
            dets.tracks = self.tracker.step(
                dets.sample_token,
                int(timestamp_us) * 1e-6,
                dets.to_nuscenes(),
                reset=dets.memory != "carried",
                scene=dets.scene,
            )

    def _hand_on(self, work: _Work, dets: Detections, status: FrameStatus) -> Detections:
        """Each sink's `add(frame, dets)`, timed as its stage; a sink that raises fails the frame (the
        sinks after it get the failed frame's empty detections)."""
        for sink in self.sinks:
            with self.timings.stage(stage_of(sink), work.index):
                try:
                    sink.add(work.frame, dets)
                except Exception as e:
                    status.status, status.boxes = FAILED, 0
                    status.errors.insert(0, f"write: {_describe(e)}")
                    dets = self._detections(work, [], status)
                    dets.tracks = [] if self.tracker is not None else None
        return dets

    def _detections(self, work: _Work, boxes: list[dict], status: FrameStatus) -> Detections:
        arrays = Detections.empty_arrays()
        if status.status != FAILED and work.kept is not None:
            k = work.kept
            arrays = (
                np.asarray(work.arrays["boxes"][k], np.float32),
                np.asarray(work.arrays["scores"][k], np.float32),
                np.asarray(work.arrays["labels"][k], np.int64),
            )
        return Detections(
            sample_token=status.sample_token,
            scene=status.scene,
            index=status.index,
            status=status.status,
            reasons=status.reasons,
            issues=list(status.issues),
            memory=status.memory,
            boxes=arrays[0],
            scores=arrays[1],
            labels=arrays[2],
            class_names=self.class_names,
            dropped=dict(status.dropped),
            views_dropped=status.views_dropped,
            loop=status.loop,
            _submission=boxes,
        )

    def _complete(self, work: _Work) -> Detections:
        """Decoder, postprocess and write of a frame whose branches ran."""
        frame = work.frame
        status = FrameStatus(work.index, getattr(frame, "scene_name", ""), getattr(frame, "sample_token", ""))
        status.loop = getattr(frame, "loop", 0)
        boxes = self._decode(work, status) if work.error is None else []
        return self._finish(work, boxes, status)

    # --- schedules ----------------------------------------------------------------------------
    def run(self, frames: Iterable) -> list[FrameStatus]:
        """Runs every frame; returns the statuses (also kept in self.statuses)."""
        for _ in self.iter(frames):
            pass
        return self.statuses

    def iter(self, frames: Iterable) -> Iterator[Detections]:
        """Runs the frames under the schedule, yielding each frame's Detections as it finishes (in
        order). Closing the iterator early stops the worker threads."""
        it = iter(frames)
        if self.schedule == Schedule.SEQUENTIAL:
            yield from self._run_sequential(it)
            return
        with (
            ThreadPoolExecutor(1, thread_name_prefix="camera") as cam,
            ThreadPoolExecutor(1, thread_name_prefix="radar") as rad,
        ):
            if self.schedule == Schedule.CONCURRENT:
                yield from self._run_concurrent(it, cam, rad)
            else:
                yield from self._run_pipelined(it, cam, rad)

    def step(self, frame, index: int | None = None) -> Detections:
        """One frame through every stage on the calling thread (its read stage times the hand-over)."""
        index = self.first_index + len(self.statuses) if index is None else index
        work = self._read(iter((frame,)), index)
        return self._sequential(work)

    def _sequential(self, work: _Work) -> Detections:
        self._pre(work, "camera")
        self._pre(work, "radar")
        self._infer(work, "camera_backbone", "camera")
        self._infer(work, "radar_encoder", "radar")
        return self._complete(work)

    def _run_sequential(self, it: Iterator) -> Iterator[Detections]:
        index = self.first_index
        while not self._stop.is_set() and (work := self._read(it, index)) is not None:
            yield self._sequential(work)
            index += 1

    def _branches(
        self, work: _Work, cam: ThreadPoolExecutor, rad: ThreadPoolExecutor, preprocess: bool
    ) -> None:
        if work.error is None:
            fc = cam.submit(self._camera_branch, work, preprocess)
            fr = rad.submit(self._radar_branch, work, preprocess)
            fc.result()
            fr.result()

    def _run_concurrent(
        self, it: Iterator, cam: ThreadPoolExecutor, rad: ThreadPoolExecutor
    ) -> Iterator[Detections]:
        index = self.first_index
        while not self._stop.is_set() and (work := self._read(it, index)) is not None:
            self._branches(work, cam, rad, preprocess=True)
            yield self._complete(work)
            index += 1

    def _run_pipelined(
        self, it: Iterator, cam: ThreadPoolExecutor, rad: ThreadPoolExecutor
    ) -> Iterator[Detections]:
        """Main thread infers frame i while the prefetch thread reads and preprocesses frame i+1 (one
        frame ahead, never more: a frame waiting in a queue only adds latency)."""
        ready: queue.Queue = queue.Queue()
        slot = threading.Semaphore(1)  # the producer may prepare one frame the consumer has not taken
        stop = threading.Event()
        producer = threading.Thread(
            target=self._prefetch, args=(it, ready, slot, stop), name="prefetch", daemon=True
        )
        producer.start()
        try:
            while not self._stop.is_set() and (work := ready.get()) is not None:
                slot.release()
                if isinstance(work, BaseException):
                    raise work
                self._branches(work, cam, rad, preprocess=False)
                yield self._complete(work)
        finally:
            stop.set()
            producer.join(timeout=10)

    def _prefetch(
        self, it: Iterator, ready: queue.Queue, slot: threading.Semaphore, stop: threading.Event
    ) -> None:
        """Producer thread: read and preprocess the next frame when a slot is free (None marks the end)."""
        index = self.first_index
        try:
            while _acquire(slot, stop):
                work = self._read(it, index)
                if work is not None:
                    self._pre(work, "camera")
                    self._pre(work, "radar")
                ready.put(work)
                if work is None:
                    return
                index += 1
        except BaseException as e:  # hand unexpected errors to the main thread
            ready.put(e)


def _acquire(slot: threading.Semaphore, stop: threading.Event) -> bool:
    """Waits for the slot unless `stop` is set first; True when it was acquired."""
    while not stop.is_set():
        if slot.acquire(timeout=0.1):
            return True
    return False
