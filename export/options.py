"""The settings of one export (`ExportOptions`, also the record of what it did for the manifest) and its
loggers: the console, and the report file (REPORT_NAME) whose lines the console sees with --verbose."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from sparc.export.graphs import DEFAULT_OPSET
from sparc.spec import DEFAULT_PRECISIONS


@dataclass
class ExportOptions:
    checkpoint: str
    out_dir: str
    precisions: tuple[str, ...] = DEFAULT_PRECISIONS
    ops_mode: str = "custom"
    opset: int = DEFAULT_OPSET
    max_radar_points: int | None = None
    # radar shape buckets: slot counts below max_radar_points for the radar encoder and decoder
    # (None: sparc.spec.default_radar_buckets of the config; (): the full-size graphs only)
    radar_buckets: tuple[int, ...] | None = None
    validate_data: str | None = None
    validate_version: str | None = None
    frames: int = 3
    variant: str | None = None
    force: bool = False
    keep_failed: bool = False
    backends: tuple[str, ...] = ("ort",)  # + "openvino": validate the fp32 graphs there too (manifest)
    verbose: bool = False  # every validation row and FP16 measurement on the console too
    # accuracy gate (sparc.export.accuracy) on a labelled --validate-data: split (None: its val split,
    # else every scene), frame cap (None: all), and whether to run it at all
    accuracy_split: str | None = None
    # frames the gate runs on (at least accuracy.GATE_FRAMES are its standard: on fewer, a reduced
    # precision's verdict is reported as limited)
    accuracy_frames: int = 100
    accuracy: bool = True
    # INT8 calibration set (sparc.export.calibration): frames spread over the scenes of
    # calibration_data (None: a generated recording; --validate-data's frames stay held out)
    calibration_frames: int = 64
    calibration_data: str | None = None
    # the calibration methods tried per graph (sparc.export.calibration.CALIBRATION_METHODS labels;
    # None: every one)
    calibration_methods: tuple[str, ...] | None = None
    timings: dict = field(default_factory=dict)
    int8: dict = field(default_factory=dict)  # export_int8's {"kept", "decisions"} for the manifest
    buckets: dict = field(default_factory=dict)  # {precision: {slots: {graph: file}}} for the manifest
    bucket_validation: dict = field(default_factory=dict)  # validate_buckets' record for the manifest
    check_data: dict = field(default_factory=dict)  # write_check_data's record for the manifest
    details: list[str] = field(default_factory=list)  # the report file's lines (REPORT_NAME)


REPORT_NAME = "validation.txt"  # in the export directory: every validation row and FP16 measurement


def log_line(msg: str) -> None:
    """The export's default logger: one console line, flushed."""
    print(msg, flush=True)


def detail_logger(opts: ExportOptions, log: Callable[[str], None]) -> Callable[[str], None]:
    """A logger for the report file; the console sees its lines only with --verbose."""

    def detail(msg: str) -> None:
        opts.details.append(msg)
        if opts.verbose:
            log(msg)

    return detail
