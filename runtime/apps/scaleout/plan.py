"""What a sharded run is made of: the scenes as tasks in selection order, what every worker needs to build its
Detector, and what a worker hands back for a scene."""

from __future__ import annotations

from dataclasses import dataclass, field

from sparc.runtime.engine.options import DetectorConfig
from sparc.runtime.errors import RunError

CRASH_ENV = "SPARC_SCALEOUT_CRASH"
ATTEMPTS = 2  # a scene runs at most twice (one retry)


class ScaleoutError(RunError):
    """A sharded run cannot start (no worker came up, Ray missing or unreachable, bad options)."""


@dataclass(frozen=True)
class WorkerSpec:
    """What every worker needs to build its Detector and read its scenes (picklable)."""

    export_dir: str
    detector: DetectorConfig  # threads = the worker's budget
    data: str
    version: str
    format: str = "nuscenes"
    on_error: str = "degrade"
    topics: str | None = None  # --format rosbag2 / mcap-foxglove: the topic mapping YAML (None: the default)


@dataclass(frozen=True)
class SceneTask:
    name: str
    position: int  # in the selection order
    offset: int  # global index of the scene's first frame
    frames: int  # frames to run (the scene's length, or less under --max-frames)
    tokens: tuple[str, ...]


@dataclass
class SceneResult:
    name: str
    worker: int = -1
    boxes: list = field(default_factory=list)  # [(sample_token, submission boxes)] in frame order
    statuses: list = field(default_factory=list)  # FrameStatus.to_dict() per frame
    rows: list = field(default_factory=list)  # per-frame stage seconds (Timings.per_frame rows)
    measured: list = field(default_factory=list)  # row after the worker's warm-up
    tracks: list = field(default_factory=list)  # --track: [(sample_token, tracking boxes)], scene's ids
    tracking: dict | None = None  # --track: the scene's TrackStats.to_dict()
    failed: str | None = None  # why the scene could not be run
    stopped: str | None = None  # --on-error fail: the frame that stopped the run


def plan(source, max_frames: int | None = None) -> list[SceneTask]:
    """The scenes of an opened recording in selection order (frame offsets, --max-frames applied)."""
    tasks, offset = [], 0
    for pos, name in enumerate(source.scene_names):
        tokens = source.scene_samples(name)
        n = len(tokens) if max_frames is None else max(0, min(len(tokens), max_frames - offset))
        if n:
            tasks.append(SceneTask(name, pos, offset, n, tokens[:n]))
        offset += n
    return tasks


def threads_per_worker(workers: int, threads: str | None, cores: int) -> str:
    """The thread budget of one worker: --threads as given, else max(1, cores // workers)."""
    return threads if threads else str(max(1, cores // max(1, workers)))
