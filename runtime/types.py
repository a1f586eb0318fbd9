"""The runtime's shared vocabulary, declared once: schedules, frame statuses, preprocessing results.

`Schedule` and `Status` are str-valued enums: they compare equal to their names ("pipelined" ==
Schedule.PIPELINED) and serialise to them in JSON, so reports and command lines keep their strings.
`Preprocessed` is what a camera or radar preprocessor hands the scheduler: spec-named arrays, the
typed `FrameIssue`s of inputs that were degraded, and a small info dict for the frame's report.
Strings are made from issues only at the report edge (`FrameStatus.to_dict`).
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from sparc.runtime.sources.errors import FrameIssue


class _StrEnum(str, enum.Enum):
    """A str-valued enum whose str() and format() are its value (as enum.StrEnum, Python 3.10 too)."""

    def __str__(self) -> str:
        return str(self.value)

    def __format__(self, spec: str) -> str:
        return format(str(self.value), spec)

    def __repr__(self) -> str:  # messages listing choices (argparse, "use one of ...") show the names
        return repr(str(self.value))

    def __hash__(self) -> int:  # as the plain string, so {"ok": ...}[Status.OK] works
        return hash(str(self.value))


class Schedule(_StrEnum):
    """How the frame loop overlaps the stages (DESIGN.md, "Scheduling"); every one gives the same boxes."""

    SEQUENTIAL = "sequential"  # one stage after the other on the calling thread
    CONCURRENT = "concurrent"  # camera and radar branches at the same time
    PIPELINED = "pipelined"  # also reads and preprocesses the next frame during inference
    AUTO = "auto"  # the fastest for this machine (resolved by sessions.default_schedule)


# The schedules a loop can run (AUTO is resolved to one of them before a run).
SCHEDULES: tuple[Schedule, ...] = (Schedule.SEQUENTIAL, Schedule.CONCURRENT, Schedule.PIPELINED)


class Status(_StrEnum):
    """What happened to one frame."""

    OK = "ok"  # every input used as recorded
    DEGRADED = "degraded"  # processed, but some input was zero-filled, skipped or reduced (see reasons)
    FAILED = "failed"  # not processed (or not written): empty box list, the first reason says why


STATUSES: tuple[Status, ...] = tuple(Status)


def schedule_of(name: str | Schedule, *, allow_auto: bool = False) -> Schedule:
    """The Schedule named `name`; ValueError listing the names for an unknown one."""
    try:
        schedule = Schedule(name)
    except ValueError:
        schedule = None
    if schedule is None or (schedule is Schedule.AUTO and not allow_auto):
        names = [s.value for s in (*SCHEDULES, *((Schedule.AUTO,) if allow_auto else ()))]
        raise ValueError(f"schedule={name!r}: use one of {names}")
    return schedule


class StageIssue(FrameIssue):
    """A problem found by the runtime itself (memory reset, NaN outputs), not by an input reader;
    renders as its bare message, as the report has always shown it."""

    def __init__(self, kind: str, message: str, action: str = "") -> None:
        super().__init__(kind=kind, sensor=None, file=None, message=message, action=action)

    def __str__(self) -> str:
        return self.message


@dataclass
class Preprocessed:
    """One preprocessor's result for one frame.

    arrays: spec-named graph inputs (e.g. images + ego2img, radar_points + radar_valid).
    issues: inputs that were degraded (zero-filled, skipped, reduced); empty when all was fine.
    info: small JSON-able numbers for the frame's report (e.g. radar point counts).
    """

    arrays: dict[str, np.ndarray]
    issues: list[FrameIssue] = field(default_factory=list)
    info: dict = field(default_factory=dict)


class StageInput(Protocol):
    """What the scheduler reads from a preprocessor's result: `Preprocessed`, or the richer
    `CameraInput` / `RadarInput` of the runtime's own preprocessors."""

    @property
    def arrays(self) -> dict[str, np.ndarray]: ...

    @property
    def issues(self) -> list[FrameIssue]: ...

    @property
    def info(self) -> dict: ...


# A preprocessing step: Frame -> StageInput (CameraPreprocessor / RadarPreprocessor, or a stand-in).
Preprocess = Callable[[object], StageInput]
