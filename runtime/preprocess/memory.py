"""The decoder's temporal memory between frames (docs/architecture.md, "One frame, end to end").

The runtime owns the memory tensors declared as state in the fusion decoder's spec. Per frame it
feeds them with `ego_delta` (previous reference frame -> current reference frame), `dt` (seconds)
and `prev_exists`, all computed in float64 from the frames' global poses and integer-microsecond
timestamps, and only cast to float32 at the graph boundary.

`MemoryPolicy` decides, per frame, whether the memory is carried or reset (zeros fed,
`prev_exists = 0`, identity `ego_delta`, `dt = 0`, exactly as at a scene start). A scene start, a
new scene and the first frame reset it as a matter of course. A time or pose fault resets it and is
reported on the frame as a `MemoryIssue` (the frame comes out degraded): time going back, a repeated
timestamp, a gap longer than `max_gap_s`, and an ego pose that moved further than a vehicle can in
dt (`max_speed_mps`, `max_yaw_rate_dps`). Carrying the memory across any of these would move every
remembered object by a wrong ego motion and poison the frames after it.

`feeds(frame)` does not change the state; `commit(frame, outputs)` does, so a frame that fails
between the two leaves the memory of the last good frame in place.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, replace

import numpy as np

from sparc.calib.frames import relative_motion
from sparc.runtime.errors import SparcRuntimeError
from sparc.runtime.io.errors import FrameIssue
from sparc.spec import GraphSpec, initial_state

DEFAULT_MAX_GAP_S = 2.0  # keyframes come every 0.5 s; a longer gap means dropped frames or a new drive
DEFAULT_MAX_SPEED_MPS = 70.0  # 252 km/h: no road vehicle the model is for drives faster
DEFAULT_MAX_YAW_RATE_DPS = 90.0  # a car at its grip limit in a tight turn yaws at about 60 deg/s

# Why the memory was reset, by event kind; each reset reason starts with its text, so a frame's
# report entry ("reset (<reason>)") names its event (memory_events).
RESET_TEXT = {
    "scene_start": "scene start",
    "first_frame": "first frame",
    "new_scene": "new scene",
    "memory_nan": "previous memory had NaN/inf",
    "time_back": "time went back",
    "time_repeat": "timestamp repeated",
    "time_gap": "time gap",
    "pose_jump": "ego pose jumped",
}
FAULTS = ("time_back", "time_repeat", "time_gap", "pose_jump")  # reported on the frame as degraded
CARRIED = "carried"


class StateError(SparcRuntimeError, ValueError):
    """Decoder outputs that lack a state tensor, or a bad memory setting."""


class MemoryIssue(FrameIssue):
    """A time or pose fault that reset the memory; renders as its bare message."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(
            kind=f"memory_{kind}", sensor=None, file=None, message=message, action="memory reset"
        )

    def __str__(self) -> str:
        return self.message


@dataclass(frozen=True)
class MemoryPolicy:
    """When the memory is carried from the previous frame and when a fault resets it."""

    max_gap_s: float = DEFAULT_MAX_GAP_S  # dt above this resets (dropped frames, another drive)
    max_speed_mps: float = DEFAULT_MAX_SPEED_MPS  # ego translation faster than this over dt: a pose jump
    max_yaw_rate_dps: float = DEFAULT_MAX_YAW_RATE_DPS  # ego rotation faster than this over dt: a pose jump
    # allowed on top of speed * dt and yaw rate * dt: localisation noise between two poses
    slack_m: float = 0.5
    slack_deg: float = 2.0

    def check(self) -> MemoryPolicy:
        for name in ("max_gap_s", "max_speed_mps", "max_yaw_rate_dps"):
            if not getattr(self, name) > 0:
                raise StateError(f"memory policy {name}={getattr(self, name)}: use a positive number")
        if not (self.slack_m >= 0 and self.slack_deg >= 0):
            raise StateError(f"memory policy slack {self.slack_m} m, {self.slack_deg} deg: use 0 or more")
        return self

    def time_fault(self, dt_s: float) -> tuple[str, str] | None:
        """(kind, reason) when the time step dt_s (seconds since the previous frame) is a fault."""
        if dt_s < 0:
            return "time_back", f"{RESET_TEXT['time_back']} {-dt_s:.3f} s"
        if dt_s == 0:
            return "time_repeat", f"{RESET_TEXT['time_repeat']} (dt 0 s)"
        if dt_s > self.max_gap_s:
            return "time_gap", f"{RESET_TEXT['time_gap']} {dt_s:.3f} s > {self.max_gap_s:g} s"
        return None

    def pose_fault(
        self, prev2global: np.ndarray, cur2global: np.ndarray, dt_s: float
    ) -> tuple[str, str] | None:
        """(kind, reason) when the ego moved further in dt_s than max speed / yaw rate allow."""
        moved_m = float(np.linalg.norm(cur2global[:3, 3] - prev2global[:3, 3]))
        limit_m = self.max_speed_mps * dt_s + self.slack_m
        rot = prev2global[:3, :3].T @ cur2global[:3, :3]  # (3, 3) previous -> current orientation
        turned_deg = math.degrees(math.acos(float(np.clip((np.trace(rot) - 1.0) / 2.0, -1.0, 1.0))))
        limit_deg = self.max_yaw_rate_dps * dt_s + self.slack_deg
        head = f"{RESET_TEXT['pose_jump']}"
        if moved_m > limit_m:
            return "pose_jump", f"{head} {moved_m:.1f} m in {dt_s:.3f} s (limit {limit_m:.1f} m)"
        if turned_deg > limit_deg:
            return "pose_jump", f"{head} {turned_deg:.1f} deg in {dt_s:.3f} s (limit {limit_deg:.1f} deg)"
        return None


@dataclass(frozen=True)
class StepInfo:
    """What the memory did for one frame."""

    prev_exists: bool
    dt_s: float
    reset_reason: str | None  # None when the memory was carried over
    fault: MemoryIssue | None = None  # a time or pose fault that reset it, reported on the frame

    def to_dict(self) -> dict:
        return {
            "memory": CARRIED if self.prev_exists else f"reset ({self.reset_reason})",
            "dt_s": self.dt_s,
        }


def memory_events(memory_texts: Iterable[str]) -> dict[str, int]:
    """The run report's count of what the memory did: frames carried, and resets by kind (RESET_TEXT),
    from the frames' report entries ("carried", "reset (<reason>)"; "not run" is not counted)."""
    counts: Counter[str] = Counter()
    for text in memory_texts:
        if text == CARRIED:
            counts[CARRIED] += 1
            continue
        reason = text[len("reset (") : -1] if text.startswith("reset (") else ""
        kind = next((k for k, head in RESET_TEXT.items() if reason.startswith(head)), None)
        if kind is not None:
            counts[kind] += 1
    return {k: counts[k] for k in (CARRIED, *RESET_TEXT) if counts[k]}


@dataclass(frozen=True)
class _Prev:
    scene_token: str
    timestamp_us: int
    ref2global: np.ndarray  # (4, 4) float64


@dataclass(frozen=True)
class MemorySnapshot:
    """A copy of a MemoryState between two frames (`MemoryState.snapshot`): what the next frame is fed
    and what it is judged against. Restored into a Detector of the same export on any backend, it makes
    that Detector's next frame see exactly the memory the snapshotted one would have."""

    arrays: dict[str, np.ndarray]  # the decoder's state inputs, copies
    prev: _Prev | None  # the remembered frame's scene, time and pose (None: nothing remembered)
    discarded: str | None  # why the last frame's memory was not kept (None: it was)


class MemoryState:
    """Memory tensors of the fusion decoder plus the previous frame's pose and time."""

    def __init__(
        self, decoder_spec: GraphSpec, max_gap_s: float | None = None, policy: MemoryPolicy | None = None
    ):
        """policy: when to carry or reset (default MemoryPolicy()); max_gap_s: that policy's max_gap_s."""
        if max_gap_s is not None and not max_gap_s > 0:
            raise StateError(f"max_gap_s={max_gap_s}: use a positive number of seconds")
        policy = policy or MemoryPolicy()
        if max_gap_s is not None:
            policy = replace(policy, max_gap_s=float(max_gap_s))
        self.policy = policy.check()
        self.pairs = decoder_spec.state_pairs()  # [(state input, output replacing it)]
        self._initial = initial_state(decoder_spec)
        self.arrays = {k: v.copy() for k, v in self._initial.items()}
        self._prev: _Prev | None = None
        self._discarded: str | None = None  # why the last frame's memory was not kept

    @property
    def max_gap_s(self) -> float:
        return self.policy.max_gap_s

    def reset(self) -> None:
        """Forget everything (as at the start of a run)."""
        self.arrays = {k: v.copy() for k, v in self._initial.items()}
        self._prev, self._discarded = None, None

    def snapshot(self) -> MemorySnapshot:
        """A copy of the state now (before the next frame)."""
        arrays = {k: v.copy() for k, v in self.arrays.items()}
        return MemorySnapshot(arrays, self._prev, self._discarded)

    def restore(self, snap: MemorySnapshot) -> None:
        """Makes `snap` the state (copied); its tensors must be this decoder's state inputs."""
        want = {k: (v.shape, v.dtype) for k, v in self._initial.items()}
        got = {k: (v.shape, v.dtype) for k, v in snap.arrays.items()}
        if got != want:
            raise StateError(
                f"memory snapshot holds {sorted(got)} with other shapes or types than this decoder's state "
                f"{sorted(want)}: restore a snapshot of a Detector of the same export"
            )
        self.arrays = {k: v.copy() for k, v in snap.arrays.items()}
        self._prev, self._discarded = snap.prev, snap.discarded

    def _judge(self, frame) -> tuple[str | None, str | None, float]:
        """(fault kind or None, reset reason or None, dt) for `frame` after the remembered one."""
        prev = self._prev
        if frame.scene_start:
            return None, RESET_TEXT["scene_start"], 0.0
        if prev is None:
            return None, RESET_TEXT["first_frame"], 0.0
        if self._discarded:
            return None, self._discarded, 0.0
        if prev.scene_token != frame.scene_token:
            return None, RESET_TEXT["new_scene"], 0.0
        dt = (int(frame.timestamp_us) - prev.timestamp_us) * 1e-6
        fault = self.policy.time_fault(dt) or self.policy.pose_fault(prev.ref2global, frame.ref2global, dt)
        if fault is not None:
            return fault[0], fault[1], 0.0
        return None, None, dt

    def feeds(self, frame) -> tuple[dict[str, np.ndarray], StepInfo]:
        """The decoder's state inputs plus ego_delta, dt and prev_exists for `frame`."""
        kind, reason, dt = self._judge(frame)
        if reason is None:
            delta = relative_motion(self._prev.ref2global, frame.ref2global)  # previous ref -> current ref
            arrays = self.arrays
        else:
            delta, arrays = np.eye(4), self._initial
        feeds = dict(arrays)
        feeds["ego_delta"] = delta.astype(np.float32)
        feeds["dt"] = np.array([dt], dtype=np.float32)
        feeds["prev_exists"] = np.array([0.0 if reason else 1.0], dtype=np.float32)
        fault = None if kind is None else MemoryIssue(kind, f"memory reset: {reason}")
        return feeds, StepInfo(reason is None, dt, reason, fault)

    def commit(self, frame, outputs: dict[str, np.ndarray]) -> str | None:
        """Takes the new memory from the decoder outputs and remembers the frame's pose and time.

        A new memory with NaN/inf is not carried into the next frame (it would poison every later
        frame of the scene): the next frame starts from zeros instead. Returns that problem, or None."""
        missing = [o for _, o in self.pairs if o not in outputs]
        if missing:
            raise StateError(f"decoder outputs lack the state tensors {missing}")
        bad = [o for _, o in self.pairs if not np.isfinite(outputs[o]).all()]
        self._discarded = f"{RESET_TEXT['memory_nan']} in {bad}" if bad else None
        self.arrays = {i: np.array(outputs[o], copy=True) for i, o in self.pairs}
        self._prev = _Prev(
            frame.scene_token, int(frame.timestamp_us), np.array(frame.ref2global, dtype=np.float64)
        )
        return f"decoder memory has NaN/inf in {bad}: not carried to the next frame" if bad else None
