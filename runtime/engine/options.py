"""How a Detector runs an export, declared once: `DetectorConfig` and its groups.

Everything about the model itself comes from the export's manifest; these are the choices of the run.
Each field that `sparc-run` exposes carries its flag, help text and choices in its metadata (`option`), and
the command line is built from these declarations (`sparc.runtime.apps.cli_options`), so a default, a choice
list or a help text is written here and nowhere else.

    config = DetectorConfig(execution=ExecutionOptions(backend="openvino", precision="best"))
    det = Detector.from_export(EXPORT_DIR, config=config, max_boxes=100)   # overrides by field name
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, fields, replace
from typing import Any

from sparc.runtime.engine.backends import BACKEND_PRECISIONS, BACKENDS
from sparc.runtime.engine.schedules import (
    OBJECTIVES,
    SCHEDULES,
    Objective,
    Schedule,
    objective_of,
    schedule_of,
)
from sparc.runtime.engine.tracker import TrackerConfig
from sparc.runtime.errors import RunError
from sparc.runtime.io.errors import POLICIES
from sparc.runtime.postprocess.submission import MAX_BOXES_PER_SAMPLE
from sparc.runtime.preprocess.camera import DECODE_SCALES
from sparc.runtime.preprocess.memory import (
    DEFAULT_MAX_GAP_S,
    DEFAULT_MAX_SPEED_MPS,
    DEFAULT_MAX_YAW_RATE_DPS,
    MemoryPolicy,
    StateError,
)

# Every precision some backend runs, in ladder order (the --precision choices).
PRECISIONS = tuple(dict.fromkeys(p for b in BACKENDS for p in BACKEND_PRECISIONS[b]))
SCHEDULE_CHOICES = (Schedule.AUTO.value, *(s.value for s in SCHEDULES))
OBJECTIVE_CHOICES = tuple(o.value for o in OBJECTIVES)


def option(default: Any, help: str, *, flag: str | None = None, choices=None, metavar: str | None = None):
    """A config field that sparc-run exposes: its default, help text and choices declared in one place.
    flag: the command-line flag when it is not `--field-name`."""
    meta = {"help": help, "flag": flag, "choices": choices, "metavar": metavar}
    return field(default=default, metadata={"cli": meta})


@dataclass(frozen=True)
class ExecutionOptions:
    """What runs the graphs and how."""

    backend: str = option(
        "ort",
        "ort: the ONNX graphs in ONNX Runtime; openvino: the FP32 or INT8 graphs in OpenVINO on the CPU "
        "(pip install 'sparc-deploy[openvino]'), a graph OpenVINO cannot run (or, with --precision best, "
        "runs slower) in ONNX Runtime; torch: the checkpoint's torch modules on the same preprocessed "
        "frames (reference detections and timings)",
        choices=BACKENDS,
    )
    precision: str = option(
        "fp32",
        "ort: which exported graphs (fp32, fp16, int8); torch: fp32, fp16; openvino: fp32 or bf16 execution "
        "of the fp32 graphs, or the int8 graphs; best: per graph the fastest configuration that passed "
        "validation, timed on this CPU (a warm-up at the first run on a machine, cached): --backend "
        "restricts the engines, ort to ONNX Runtime's precisions, openvino to OpenVINO's and ONNX "
        "Runtime's (the report says which graph ran where)",
        choices=PRECISIONS,
    )
    schedule: str = option(
        Schedule.AUTO.value,
        "sequential: one stage at a time; concurrent: camera and radar branches at once; pipelined: also "
        "reads/preprocesses the next frame during inference; auto: the one measured fastest for "
        "--objective (each graph timed at 1 thread and every core, once per CPU; the report says why)",
        choices=SCHEDULE_CHOICES,
    )
    # latency by default for every run: boxes are used as soon as they come (a live run); pipelined only
    # hides preprocessing in idle cores and makes each frame wait for the one ahead.
    objective: str = option(
        Objective.LATENCY.value,
        "what --schedule auto makes fast: latency (each frame's boxes soonest: sequential or concurrent; "
        "the default, for live and recorded runs alike) or throughput (frames per second over a recorded "
        "run: pipelined where it hides preprocessing in idle cores)",
        choices=OBJECTIVE_CHOICES,
    )
    threads: str | None = option(
        None,
        "intra-op threads: N for every graph, or camera=N,radar=N,decoder=N (default: a budget for the "
        "schedule and the cores, so that branches running at once share the cores)",
    )
    providers: tuple[str, ...] = option(
        ("auto",),
        "ONNX Runtime execution providers, comma separated (cpu, cuda, tensorrt); auto = TensorRT/CUDA when "
        "installed, then CPU (always appended last)",
    )
    checkpoint: str | None = option(
        None, "--backend torch: the checkpoint (default: the one recorded in the manifest)"
    )
    # Radar shape buckets: run the radar encoder and decoder exported for the fewest radar slots that hold
    # the frame's points (the frame report's radar_bucket says which); False: always the full-size graphs.
    radar_buckets: bool = option(
        True,
        "always run the full-size radar graphs, not the export's smallest radar bucket that holds the "
        "frame's points",
        flag="--no-radar-buckets",
    )
    # Radar buckets opened when the Detector is built (a frame never waits for a compile), or each at
    # the first frame that needs it: less memory where a recording uses few buckets (OpenVINO holds
    # ~200 MB per compiled tiny decoder bucket), a compile inside that frame (~2 s OpenVINO, 0.5 s ONNX
    # Runtime on a 2-core EPYC).
    buckets_ahead: bool = option(
        True,
        "open each radar bucket's graphs at the first frame that needs it, not at load: less memory, "
        "that frame waits for the compile",
        flag="--buckets-on-first-use",
    )


@dataclass(frozen=True)
class InputOptions:
    """How frames are read and what a bad input does."""

    on_error: str = option(
        "degrade",
        "bad input: degrade = zero-fill/skip it, mark the frame degraded and go on; fail = stop the run at "
        "the first input problem",
        choices=POLICIES,
    )
    decode: str = option(
        "full",
        "JPEG decode: full = full size, then resize; auto = straight to 1/2, 1/4 or 1/8 where still at least "
        "the network's size (faster camera preprocessing; pixels differ at hard edges)",
        choices=tuple(DECODE_SCALES),
    )
    intrinsic_scale: float = option(
        1.0,
        "multiply the recorded fx, fy, cx, cy by F, for a recording known to carry images downscaled from "
        "the calibrated size (e.g. 0.5); the intrinsics must fit the decoded image",
        metavar="F",
    )
    max_gap: float = option(
        DEFAULT_MAX_GAP_S, "seconds between frames above which the temporal memory (and tracking) resets"
    )
    max_speed: float = option(
        DEFAULT_MAX_SPEED_MPS,
        "m/s: an ego pose that moved faster than this since the previous frame is a pose jump (a "
        "relocalisation, a broken pose): the memory resets and the frame is reported degraded",
        metavar="M_PER_S",
    )
    max_yaw_rate: float = option(
        DEFAULT_MAX_YAW_RATE_DPS,
        "deg/s: an ego rotation faster than this since the previous frame is a pose jump (memory reset)",
        metavar="DEG_PER_S",
    )

    def memory_policy(self) -> MemoryPolicy:
        """The temporal memory's carry/reset policy these options give."""
        return MemoryPolicy(self.max_gap, self.max_speed, self.max_yaw_rate)


@dataclass(frozen=True)
class OutputOptions:
    """Which boxes a frame hands on."""

    score_threshold: float = option(0.0, "drop boxes scoring below this")
    max_boxes: int = option(
        MAX_BOXES_PER_SAMPLE, f"boxes kept per frame, highest scores first (1..{MAX_BOXES_PER_SAMPLE})"
    )


@dataclass(frozen=True)
class TelemetryOptions:
    """What the Detector keeps about the frames it ran."""

    warmup: int = option(1, "frames left out of the latency statistics")
    # None = every frame's status and spans; N = the latest N statuses and N..2N frames' spans, older frames
    # folded into the statistics (n, mean, max exact; percentiles over a uniform sample of N frames).
    history_frames: int | None = None


@dataclass(frozen=True)
class DetectorConfig:
    """The run's choices, grouped; `tracker` None means no tracking."""

    execution: ExecutionOptions = ExecutionOptions()
    inputs: InputOptions = InputOptions()
    outputs: OutputOptions = OutputOptions()
    tracker: TrackerConfig | None = None  # CenterPoint's greedy tracker as a "track" stage, when set
    telemetry: TelemetryOptions = TelemetryOptions()

    def with_overrides(self, **overrides) -> DetectorConfig:
        """This config with fields of any group replaced by name (e.g. precision="int8", tracker=...)."""
        groups: dict[str, dict] = {}
        top = {}
        for name, value in overrides.items():
            group = FIELD_GROUP.get(name)
            if group is None:
                raise RunError(f"Detector option {name!r} does not exist: use one of {sorted(FIELD_GROUP)}")
            if group == "":
                top[name] = value
            else:
                groups.setdefault(group, {})[name] = value
        updated = {g: replace(getattr(self, g), **kw) for g, kw in groups.items()}
        return replace(self, **updated, **top)

    def check(self) -> DetectorConfig:
        """Itself with the schedule resolved to a `Schedule`; RunError naming a bad option."""
        _check_execution(self.execution)
        _check_inputs(self.inputs)
        _check_outputs(self.outputs)
        _check_telemetry(self.telemetry)
        if self.tracker is not None and not isinstance(self.tracker, TrackerConfig):
            raise RunError(f"tracker={self.tracker!r}: give a TrackerConfig, or None for no tracking")
        try:
            schedule = schedule_of(self.execution.schedule, allow_auto=True)
        except ValueError as e:
            raise RunError(str(e)) from e
        return replace(self, execution=replace(self.execution, schedule=schedule))


GROUPS = ("execution", "inputs", "outputs", "telemetry")
# Which group holds each option ("" for a top-level field): the names are unique across groups.
FIELD_GROUP: dict[str, str] = {
    f.name: g for g in GROUPS for f in fields(DetectorConfig.__dataclass_fields__[g].default)
} | {"tracker": ""}


def cli_fields(group: str) -> list[dataclasses.Field]:
    """The fields of a group that sparc-run exposes (those declared with `option`)."""
    cls = type(DetectorConfig.__dataclass_fields__[group].default)
    return [f for f in fields(cls) if "cli" in f.metadata]


def _check_execution(ex: ExecutionOptions) -> None:
    if ex.backend not in BACKENDS:
        raise RunError(f"backend={ex.backend!r}: use one of {list(BACKENDS)}")
    if ex.precision not in BACKEND_PRECISIONS[ex.backend]:
        raise RunError(
            f"precision={ex.precision!r} with backend {ex.backend}: use one of "
            f"{list(BACKEND_PRECISIONS[ex.backend])}"
        )
    try:
        objective_of(ex.objective)
    except ValueError as e:
        raise RunError(str(e)) from e
    if ex.threads is not None and not isinstance(ex.threads, str):
        raise RunError(f"threads={ex.threads!r}: give a string, e.g. '2' or 'camera=1,radar=1,decoder=2'")
    if isinstance(ex.providers, str) or not all(isinstance(p, str) for p in ex.providers):
        raise RunError(f"providers={ex.providers!r}: give a tuple of names, e.g. ('cpu',) or ('cuda', 'cpu')")


def _check_inputs(inp: InputOptions) -> None:
    if inp.on_error not in POLICIES:
        raise RunError(f"on_error={inp.on_error!r}: use one of {list(POLICIES)}")
    if inp.decode not in DECODE_SCALES:
        raise RunError(f"decode={inp.decode!r}: use one of {list(DECODE_SCALES)}")
    if not inp.max_gap > 0:
        raise RunError(f"max_gap={inp.max_gap}: use a positive number of seconds")
    try:
        inp.memory_policy().check()
    except StateError as e:
        raise RunError(f"max_speed={inp.max_speed}, max_yaw_rate={inp.max_yaw_rate}: {e}") from e
    if not inp.intrinsic_scale > 0:
        raise RunError(f"intrinsic_scale={inp.intrinsic_scale}: use a positive factor")


def _check_outputs(out: OutputOptions) -> None:
    if not 1 <= out.max_boxes <= MAX_BOXES_PER_SAMPLE:
        raise RunError(
            f"max_boxes={out.max_boxes}: must be in 1..{MAX_BOXES_PER_SAMPLE} (the submission limit)"
        )


def _check_telemetry(tel: TelemetryOptions) -> None:
    if tel.warmup < 0:
        raise RunError(f"warmup={tel.warmup}: use 0 or more frames")
    if tel.history_frames is not None and tel.history_frames < 1:
        raise RunError(f"history_frames={tel.history_frames}: use 1 or more frames, or None for all")
