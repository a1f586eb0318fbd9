"""A worker's side of a sharded run: one Detector, whole scenes from the scene start, the results handed
back to the parent (boxes, tracks, statuses and raw per-frame stage times)."""

from __future__ import annotations

import itertools
import os
import signal
from pathlib import Path

from sparc.runtime.apps.scaleout.plan import CRASH_ENV, SceneResult, SceneTask, WorkerSpec
from sparc.runtime.engine.tracker import Tracker


class _Collect:
    """The worker's sink: each frame's submission boxes and, when tracking, its tracks."""

    def __init__(self) -> None:
        self.boxes: list = []  # [(sample_token, submission boxes)]
        self.tracks: list = []  # [(sample_token, tracking boxes)]

    def add(self, frame, detections) -> None:
        self.boxes.append((detections.sample_token, detections.to_nuscenes()))
        if detections.tracks is not None:
            self.tracks.append((detections.sample_token, detections.tracks))


def _crash_hook(scene: str, frame: int) -> None:
    spec = os.environ.get(CRASH_ENV)
    if not spec:
        return
    name, index, marker = spec.split(":", 2)
    if name == scene and int(index) == frame and not os.path.exists(marker):
        Path(marker).write_text(f"{os.getpid()}\n")
        os._exit(17)


def run_scene(det, spec: WorkerSpec, task: SceneTask, progress=None) -> SceneResult:
    """One scene on a worker's Detector, from the scene start; boxes, statuses and timing rows."""
    from sparc.runtime.engine.status import Status
    from sparc.runtime.io.recording import open_recording

    det.reset()
    if det.tracker is not None:  # the scene's own tracker: ids from 1 (renamed at the merge), its stats
        det.tracker = Tracker(det.tracker.config)
    source = open_recording(
        spec.data,
        spec.version,
        config=det,
        scenes=[task.name],
        format=spec.format,
        on_error=spec.on_error,
        topics=spec.topics,
    )
    sink, first, stopped = _Collect(), len(det.statuses), None
    frames = itertools.islice(iter(source), task.frames)
    runs = det.run(frames, sinks=[sink])
    try:
        for i, dets in enumerate(runs):
            _crash_hook(task.name, i)
            if progress is not None:
                progress()
            if spec.on_error == "fail" and dets.status != Status.OK:
                stopped = f"--on-error fail: frame {task.offset + i} {dets.status}"
                break
    finally:
        runs.close()
    statuses = det.statuses[first:]
    rows, measured = det.timings.per_frame(), set(det.timings.done[det.timings.warmup :])
    return SceneResult(
        task.name,
        boxes=sink.boxes,
        tracks=sink.tracks,
        tracking=None if det.tracker is None else det.tracker.stats.to_dict(),
        statuses=[s.to_dict() for s in statuses],
        rows=[rows.get(s.index, {}) for s in statuses],
        measured=[s.index in measured and s.index in rows for s in statuses],
        stopped=stopped,
    )


def _detector(spec: WorkerSpec):
    from sparc.runtime.engine.detector import Detector

    return Detector.from_export(spec.export_dir, spec.detector)


def _serve(wid: int, spec: WorkerSpec, tasks, events) -> None:
    """A local worker process: one Detector, scenes from `tasks` until None."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what Ctrl-C does
    try:
        det = _detector(spec)
    except Exception as e:  # noqa: BLE001 - reported to the parent, which raises a typed error
        events.put(("setup_error", wid, f"{type(e).__name__}: {e}"))
        return
    events.put(
        ("ready", wid, {"pid": os.getpid(), "backend": det.describe(), "schedule": det.schedule.value})
    )
    while (task := tasks.get()) is not None:
        try:
            result = run_scene(det, spec, task, progress=lambda: events.put(("frame", wid, task.name)))
        except Exception as e:  # noqa: BLE001 - the scene is retried or reported failed
            events.put(("error", wid, task.name, f"{type(e).__name__}: {e}"))
            continue
        result.worker = wid
        events.put(("done", wid, task.name, result))
    det.close()


class _RayWorker:
    def __init__(self, wid: int, spec: WorkerSpec, progress):
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        self.wid, self.spec, self.q = wid, spec, progress
        self.det = _detector(spec)

    def describe(self) -> dict:
        return {"pid": os.getpid(), "backend": self.det.describe(), "schedule": self.det.schedule.value}

    def run(self, task: SceneTask) -> SceneResult:
        return run_scene(
            self.det, self.spec, task, progress=lambda: self.q.put_nowait(("frame", self.wid, task.name))
        )
