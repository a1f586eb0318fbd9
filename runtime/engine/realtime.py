"""`RealtimeReplay`: a recording replayed at its sensor rate, with the policy a live system needs when it
falls behind.

    replay = RealtimeReplay(open_recording(...), RealtimeConfig(speed=1.0))
    for dets in det.run(replay):
        replay.ready(dets)                 # detections handed on: the frame's end-to-end latency
    print(replay.summary())                # skipped frames, end-to-end latency, deadline misses

A frame becomes available on the replay clock when its latest sensor stamp (every camera image, radar
sweep and the keyframe itself) has been "recorded": at `base_wall + (stamp - base_stamp) / speed`.
`next()` waits until the next frame is available; when the run is behind, it takes the latest available
frame and skips (counts) the older ones, which the detector never sees. The temporal memory needs
nothing more: it takes dt and the ego motion from the timestamps and poses of the frames it does run, so
a skipped frame lengthens dt (and a skip longer than the memory's max gap resets it, as a gap does, and
is reported on the frame; the same `MemoryPolicy` judges the replayed and the recorded time steps).

End-to-end latency of a frame: `ready()` (its detections handed on, after the sinks) minus the time it
became available, on the replay clock; a deadline miss when it exceeds the deadline (by default the
recording's frame period at SPEED, the median interval between consecutive frames of a scene).

The replay clock restarts (the frame is due one frame period after the previous one instead of at its
recorded stamp) at a new scene and at a step the memory policy calls a time fault (time going back, a
repeated stamp, a jump further ahead than its `max_gap_s`): scenes recorded hours apart replay back to back. The clock is injectable (`Clock`):
`WallClock` for a real replay, `SimulatedClock` for tests, where a fake backend advances the time.
Under the pipelined schedule the prefetch thread picks the next frame while the current one is
inferred, and the read stage of a frame holds its wait for the sensor data (`sensor_wait`).
"""

from __future__ import annotations

import statistics
import threading
import time
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Protocol

from sparc.runtime.engine.timing import stats_ms
from sparc.runtime.errors import RunError
from sparc.runtime.preprocess.memory import MemoryPolicy


class Clock(Protocol):
    """Seconds on a monotonic clock, and a way to wait on it."""

    def now(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...


class WallClock:
    """The process's monotonic clock (time.monotonic / time.sleep)."""

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class SimulatedClock:
    """Simulated time: `sleep` and `advance` move it forward at once (one timeline: use it with the
    sequential schedule, where nothing else advances it at the same time)."""

    def __init__(self, start: float = 0.0):
        self.t = float(start)
        self._lock = threading.Lock()

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.advance(seconds)

    def advance(self, seconds: float) -> None:
        if seconds > 0:
            with self._lock:
                self.t += seconds


@dataclass(frozen=True)
class RealtimeConfig:
    """How a recording is replayed in real time."""

    speed: float = 1.0  # replay rate: 1 = as recorded, 2 = twice as fast
    # end-to-end latency above this is a deadline miss; None: the recording's frame period / speed
    deadline_ms: float | None = None
    # the detector's memory policy (Detector.memory_policy): a step it calls a time fault (time going
    # back, a repeated stamp, a gap above its max_gap_s) restarts the replay clock instead of waiting it out
    memory: MemoryPolicy = MemoryPolicy()

    def check(self) -> RealtimeConfig:
        if not self.speed > 0:
            raise RunError(f"realtime speed={self.speed}: use a positive factor (1 = as recorded)")
        if self.deadline_ms is not None and not self.deadline_ms > 0:
            raise RunError(f"realtime deadline_ms={self.deadline_ms}: use a positive number of ms")
        return self


@dataclass
class ReplayedFrame:
    """One frame handed to the detector: when it was available, handed over and its detections ready
    (seconds on the replay clock), and how many older frames were skipped for it."""

    sample_token: str
    scene: str
    stamp_us: int  # the frame's latest sensor stamp
    available_s: float
    handed_s: float
    waited_s: float  # how long next() slept for it to become available
    skipped_before: int
    ready_s: float | None = None
    deadline_s: float | None = None

    @property
    def latency_s(self) -> float | None:
        return None if self.ready_s is None else self.ready_s - self.available_s

    @property
    def missed(self) -> bool:
        return self.deadline_s is not None and self.latency_s is not None and self.latency_s > self.deadline_s

    def to_dict(self) -> dict:
        lat = self.latency_s
        return {
            "end_to_end_ms": None if lat is None else round(lat * 1e3, 3),
            "deadline_ms": None if self.deadline_s is None else round(self.deadline_s * 1e3, 3),
            "deadline_missed": self.missed,
            "sensor_wait_ms": round(self.waited_s * 1e3, 3),
            "skipped_before": self.skipped_before,
        }


def latest_stamp_us(frame) -> int:
    """The newest sensor stamp of a frame: its cameras, radar sweeps and keyframe time."""
    stamps = [int(frame.timestamp_us)]
    stamps += [int(c.timestamp_us) for c in getattr(frame, "cameras", []) if c is not None]
    stamps += [int(r.timestamp_us) for r in getattr(frame, "radars", [])]
    return max(stamps)


@dataclass
class _Due:
    """A frame pulled from the source and the replay-clock time it becomes available."""

    frame: object
    stamp_us: int
    due_s: float


@dataclass
class _Schedule:
    """Sensor time -> replay clock: a frame is due at base_wall + (stamp - base_stamp) / speed."""

    base_wall: float = 0.0
    base_stamp_us: int = 0
    last: _Due | None = None
    last_scene: str | None = None
    intervals_s: list[float] = field(default_factory=list)  # in-scene sensor intervals seen

    def period_s(self) -> float | None:
        return statistics.median(self.intervals_s) if self.intervals_s else None


class RealtimeReplay:
    """An iterator of frames paced at the recorded sensor rate (module docstring); `ready(dets)` after
    each frame's detections, `summary()` at the end."""

    def __init__(self, frames: Iterable, config: RealtimeConfig | None = None, clock: Clock | None = None):
        self.config = (config or RealtimeConfig()).check()
        self.clock = clock or WallClock()
        self._source: Iterator = iter(frames)
        self._sched = _Schedule()
        self._pending: _Due | None = None  # the next frame, pulled from the source but not due yet
        self._error: Exception | None = None  # a source error met while looking ahead
        self._in_flight: deque[ReplayedFrame] = deque()
        self.frames: list[ReplayedFrame] = []  # every frame handed on, in order
        self.skipped: list[str] = []  # sample tokens of the skipped frames
        self._lock = threading.Lock()  # next() may run on the prefetch thread, ready() on the caller's

    def __iter__(self) -> RealtimeReplay:
        return self

    def __next__(self):
        if self._error is not None:  # the source failed while looking ahead: that frame's turn now
            error, self._error = self._error, None
            raise error
        due = self._pending or self._pull()
        if due is None:
            raise StopIteration
        self._pending = None
        waited = max(0.0, due.due_s - self.clock.now())
        self.clock.sleep(waited)
        due, skipped = self._latest(due)
        now = self.clock.now()
        rec = ReplayedFrame(
            str(getattr(due.frame, "sample_token", "")),
            str(getattr(due.frame, "scene_name", "")),
            due.stamp_us,
            due.due_s,
            now,
            waited,
            skipped,
        )
        with self._lock:
            self.frames.append(rec)
            self._in_flight.append(rec)
        return due.frame

    def _latest(self, due: _Due) -> tuple[_Due, int]:
        """The latest frame due by now, from `due` on, and how many older ones it skipped; the first
        frame not due yet waits in _pending (a source error met here is raised by the next next())."""
        skipped = 0
        while True:
            try:
                nxt = self._pull()
            except Exception as e:  # a source that cannot produce its next frame
                self._error = e
                return due, skipped
            if nxt is None or nxt.due_s > self.clock.now():
                self._pending = nxt
                return due, skipped
            self.skipped.append(str(getattr(due.frame, "sample_token", "")))
            due, skipped = nxt, skipped + 1

    def _pull(self) -> _Due | None:
        """The source's next frame with its due time (the replay clock restarts where the module
        docstring says), None at the end."""
        try:
            frame = next(self._source)
        except StopIteration:
            return None
        s, stamp = self._sched, latest_stamp_us(frame)
        scene = getattr(frame, "scene_name", None)
        if s.last is None:
            s.base_wall, s.base_stamp_us = self.clock.now(), stamp
        else:
            step_s = (stamp - s.last.stamp_us) * 1e-6
            if scene != s.last_scene or self.config.memory.time_fault(step_s) is not None:
                s.base_wall = s.last.due_s + (s.period_s() or 0.0) / self.config.speed
                s.base_stamp_us = stamp
            else:
                s.intervals_s.append(step_s)
        due = _Due(frame, stamp, s.base_wall + (stamp - s.base_stamp_us) * 1e-6 / self.config.speed)
        s.last, s.last_scene = due, scene
        return due

    def deadline_s(self) -> float | None:
        """The deadline of a frame finishing now: the option, else the frame period seen so far / speed."""
        if self.config.deadline_ms is not None:
            return self.config.deadline_ms * 1e-3
        period = self._sched.period_s()
        return None if period is None else period / self.config.speed

    def ready(self, detections) -> ReplayedFrame | None:
        """Marks the oldest frame in flight as done now (its detections were handed on); returns it.
        None for detections of a frame the replay did not hand on (the source failed to produce it)."""
        now = self.clock.now()
        token = str(getattr(detections, "sample_token", ""))
        with self._lock:
            if not self._in_flight or self._in_flight[0].sample_token != token:
                if any(r.sample_token == token for r in self._in_flight):
                    raise RunError(
                        f"RealtimeReplay.ready(): detections of {token}, but the oldest frame in flight is "
                        f"{self._in_flight[0].sample_token}: call ready() once per frame, in order"
                    )
                return None
            rec = self._in_flight.popleft()
        rec.ready_s, rec.deadline_s = now, self.deadline_s()
        return rec

    def latency_rows(self, warmup: int = 0) -> dict[str, dict]:
        """The latency table's realtime rows (stats_ms): end_to_end and sensor_wait over the frames
        after `warmup`."""
        done = [f for f in self.frames if f.ready_s is not None]
        measured = done[warmup:] or done
        return {
            "end_to_end": stats_ms([f.latency_s for f in measured]),
            "sensor_wait": stats_ms([f.waited_s for f in measured]),
        }

    def summary(self, warmup: int = 0) -> dict:
        """The report's "realtime" block."""
        done = [f for f in self.frames if f.ready_s is not None]
        deadline = self.deadline_s()
        return {
            "speed": self.config.speed,
            "clock": type(self.clock).__name__,
            "deadline_ms": None if deadline is None else round(deadline * 1e3, 3),
            "deadline_from": "option" if self.config.deadline_ms is not None else "frame period / speed",
            "frames_offered": len(self.frames) + len(self.skipped),  # handed on or skipped
            "frames_run": len(done),  # handed on and finished (an interrupted run may leave one unfinished)
            "skipped": len(self.skipped),
            "skipped_samples": list(self.skipped),
            "deadline_misses": sum(f.missed for f in done),
            "warmup": warmup,
            **self.latency_rows(warmup),
        }


def format_summary(s: dict) -> str:
    """One line of a replay's summary() for the end of a run: speed, skipped frames, end-to-end p50/p99
    and deadline misses."""
    e2e = s["end_to_end"]
    return (
        f"realtime x{s['speed']:g}: {s['frames_run']} of {s['frames_offered']} frames run, "
        f"{s['skipped']} skipped; end-to-end p50 {e2e['p50']:.1f} ms p99 {e2e['p99']:.1f} ms; "
        f"{s['deadline_misses']} deadline misses (deadline {s['deadline_ms']} ms)"
    )
