"""How the frame loop overlaps the stages: `Schedule`, the schedules a loop can run, `schedule_of`, and
`choose_schedule`: what `auto` runs, from each graph's measured thread scaling and the run's `Objective`.

Every schedule gives the same boxes; they differ in what runs at the same time.

`auto` by measurement: each graph is timed at 1 thread and at every core (`Scaling`; the warm-up of
`backends/warmup.py`, cached per CPU). From those times, with a graph at k threads estimated by
Amdahl's law fitted to the two (`Scaling.at`):

- sequential: every graph on all n cores, one after the other: cam(n) + radar(n) + decoder(n);
- concurrent: the camera and radar branches at once on split cores (c + r = n, the best split), then
  the decoder on all: max(cam(c), radar(r)) + decoder(n);
- pipelined: the faster of the two, and the next frame read and preprocessed meanwhile. It hides at
  most the core time that inference leaves idle (n * its time - the graphs' 1-thread work), never
  more than the preprocessing, and costs a frame about one more inference of latency (it waits for
  the frame ahead).

The objective decides: `latency` takes the faster of sequential and concurrent (pipelined only adds
waiting); `throughput` takes pipelined where the idle core time is worth hiding (MIN_GAIN of the
inference), else the same. Concurrent must be estimated MIN_GAIN faster than sequential (two timed
runs per graph are noisy); its threads are the best split of the cores between the branches.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sparc.runtime.engine.status import _StrEnum
from sparc.spec import GRAPH_NAMES

CAMERA, RADAR, DECODER = GRAPH_NAMES  # the two branches and the graph that waits for both


class Schedule(_StrEnum):
    """How the frame loop overlaps the stages (docs/architecture.md, "One frame, end to end"); every one gives the same boxes."""

    SEQUENTIAL = "sequential"  # one stage after the other on the calling thread
    CONCURRENT = "concurrent"  # camera and radar branches at the same time
    PIPELINED = "pipelined"  # also reads and preprocesses the next frame during inference
    AUTO = "auto"  # the fastest for this machine and objective (resolved by `choose_schedule`)


# The schedules a loop can run (AUTO is resolved to one of them before a run).
SCHEDULES: tuple[Schedule, ...] = (Schedule.SEQUENTIAL, Schedule.CONCURRENT, Schedule.PIPELINED)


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


class Objective(_StrEnum):
    """What `auto` makes fast."""

    LATENCY = "latency"  # each frame's boxes as soon as possible after it is read
    THROUGHPUT = "throughput"  # the most frames per second over a run


OBJECTIVES: tuple[Objective, ...] = (Objective.LATENCY, Objective.THROUGHPUT)
# A schedule other than sequential (or pipelined over concurrent) must be estimated this much faster:
# the estimates come from two timed runs per graph.
MIN_GAIN = 0.05


@dataclass(frozen=True)
class Scaling:
    """One graph's measured times (ms) at 1 thread and at `threads` threads."""

    one: float
    many: float
    threads: int

    @property
    def efficiency(self) -> float:
        """Speed-up over 1 thread per thread: 1.0 scales perfectly, 1/threads not at all."""
        return self.one / (self.threads * self.many) if self.threads > 1 else 1.0

    def serial(self) -> float:
        """Amdahl's serial fraction fitted to the two times, in [0, 1]."""
        if self.threads < 2:
            return 1.0
        n = self.threads
        return min(1.0, max(0.0, (self.many / self.one - 1.0 / n) / (1.0 - 1.0 / n)))

    def at(self, k: int) -> float:
        """Estimated ms at k threads (the measured ones at 1 and `threads`)."""
        if k == self.threads:
            return self.many
        s = self.serial()
        return self.one * (s + (1.0 - s) / max(1, k))


@dataclass(frozen=True)
class ScheduleChoice:
    """What `auto` chose and why: the schedule, its threads per graph, and the estimates behind it."""

    schedule: Schedule
    intra: dict[str, int]  # intra-op threads per graph
    objective: Objective
    estimates: dict[str, float] = field(default_factory=dict)  # ms per frame by schedule, for the objective
    reason: str = ""
    scaling: dict[str, dict] = field(default_factory=dict)  # per graph: ms at 1 and n threads, efficiency

    def to_dict(self) -> dict:
        return {
            "schedule": self.schedule.value,
            "threads": dict(self.intra),
            "objective": self.objective.value,
            "estimates_ms": {k: round(v, 1) for k, v in self.estimates.items()},
            "scaling": self.scaling,
            "reason": self.reason,
        }


def objective_of(name: str | Objective) -> Objective:
    """The Objective named `name`; ValueError listing the names for an unknown one."""
    try:
        return Objective(name)
    except ValueError:
        raise ValueError(f"objective={name!r}: use one of {[o.value for o in OBJECTIVES]}") from None


def best_split(scaling: dict[str, Scaling], cores: int) -> tuple[int, int, float]:
    """(camera threads, radar threads, ms) of the fastest split of `cores` between the two branches
    running at once: the slower branch's estimated time."""
    splits = [
        (c, cores - c, max(scaling[CAMERA].at(c), scaling[RADAR].at(cores - c))) for c in range(1, cores)
    ]
    return min(splits, key=lambda s: s[2])


def choose_schedule(scaling: dict[str, Scaling], cores: int, objective: str | Objective) -> ScheduleChoice:
    """The schedule `auto` runs for `objective`, from each graph's measured `Scaling` on `cores` cores."""
    objective = objective_of(objective)
    seq = sum(scaling[g].at(cores) for g in GRAPH_NAMES)
    every = dict.fromkeys(GRAPH_NAMES, cores)
    shown = {g: _scaling_dict(s) for g, s in scaling.items()}
    if cores < 2:
        why = f"1 core: nothing can overlap; sequential {seq:.1f} ms"
        return ScheduleChoice(Schedule.SEQUENTIAL, every, objective, {"sequential": seq}, why, shown)
    cam, rad, branches = best_split(scaling, cores)
    conc = branches + scaling[DECODER].at(cores)
    split = {CAMERA: cam, RADAR: rad, DECODER: cores}
    schedule = Schedule.CONCURRENT if conc < seq * (1.0 - MIN_GAIN) else Schedule.SEQUENTIAL
    infer = min(seq, conc) if schedule == Schedule.CONCURRENT else seq  # the chosen inference
    idle = max(0.0, cores * infer - sum(s.one for s in scaling.values()))  # core-ms left idle
    pipelined = 2 * infer if objective == Objective.LATENCY else infer
    estimates = {"sequential": seq, "concurrent": conc, "pipelined": pipelined}
    intra = every if schedule == Schedule.SEQUENTIAL else split
    if objective == Objective.THROUGHPUT and idle > MIN_GAIN * infer:
        schedule = Schedule.PIPELINED
    why = _reason(schedule, objective, estimates, split, idle)
    return ScheduleChoice(schedule, intra, objective, estimates, why, shown)


def _scaling_dict(s: Scaling) -> dict:
    return {
        "ms_1": round(s.one, 1),
        f"ms_{s.threads}": round(s.many, 1),
        "efficiency": round(s.efficiency, 2),
    }


def _reason(schedule: Schedule, objective: Objective, est: dict, split: dict, idle: float) -> str:
    """The report's sentence: the objective, the estimates and what decided."""
    threads = f"camera={split[CAMERA]}, radar={split[RADAR]}"
    parts = [
        f"objective {objective.value}",
        f"sequential {est['sequential']:.1f} ms",
        f"concurrent ({threads}) {est['concurrent']:.1f} ms",
    ]
    if objective == Objective.LATENCY:
        parts.append(f"pipelined ~{est['pipelined']:.1f} ms (a frame waits for the one ahead)")
    else:
        parts.append(
            f"pipelined {est['pipelined']:.1f} ms and hides up to {idle:.1f} ms of reading and "
            f"preprocessing per frame in idle cores"
        )
    return f"{schedule.value}: " + "; ".join(parts) + f" (min gain {MIN_GAIN:.0%})"
