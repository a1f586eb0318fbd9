"""`sparc-run`: run an export on a recorded drive, write detections and a latency breakdown.

    sparc-run EXPORT_DIR --data DATAROOT --version VERSION [--split NAME | --scenes NAME ...]

Everything about the model comes from EXPORT_DIR (its manifest); the recording is read from its
nuScenes/TruckScenes-format tables. Outputs: the nuScenes submission JSON (written frame by frame,
loadable after any interruption), a latency/report JSON (per-stage statistics, per-frame status),
an optional Chrome trace, and the latency table on stdout. Torch is imported only with
`--backend torch`. A shell over the library: arguments -> `Detector.from_export` + `open_recording`
-> `Detector.run` -> results writer, report and trace; no frame loop of its own.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from sparc.runtime.apps.cli_options import add_detector_arguments, add_recording_arguments, detector_config
from sparc.runtime.apps.report import EXIT_SETUP, RunSummary, finish
from sparc.runtime.apps.signals import stop_on_signals
from sparc.runtime.engine.status import Status
from sparc.runtime.errors import SparcRuntimeError
from sparc.runtime.io.recording import FORMATS


class _DefaultsFormatter(argparse.HelpFormatter):
    """Appends "(default: X)" to options that have a real default and do not describe it already."""

    def _get_help_string(self, action):
        text = action.help or ""
        if (
            "default" in text
            or action.default in (None, False, argparse.SUPPRESS)
            or not action.option_strings
        ):
            return text
        return f"{text} (default: %(default)s)"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sparc-run",
        description="Run a SpaRC export (camera backbone, radar encoder, fusion decoder ONNX graphs) on a "
        "recorded drive: detections in the nuScenes submission format, a per-stage latency "
        "breakdown and a per-frame status report. Needs only onnxruntime, numpy and OpenCV "
        "(torch only for --backend torch).",
        formatter_class=_DefaultsFormatter,
    )
    p.add_argument(
        "export_dir",
        metavar="EXPORT_DIR",
        help="directory written by sparc-export (manifest.json and the graphs)",
    )
    groups = {t: p.add_argument_group(t) for t in ("recording", "execution", "outputs")}
    _recording_arguments(groups["recording"])
    add_detector_arguments(groups)
    _scaleout_arguments(p.add_argument_group("scale-out (scenes sharded over workers, one merged result)"))
    _live_arguments(p.add_argument_group("live (a Foxglove view while the run goes, replay at sensor rate)"))
    _output_arguments(groups["outputs"])
    return p


def _recording_arguments(data) -> None:
    add_recording_arguments(
        data,
        data_help="dataset root (holds VERSION/ and samples/, sweeps/), a ROS 2 bag with --format rosbag2, or "
        "a Foxglove MCAP file with --format mcap-foxglove",
        formats=FORMATS,
        format_help="recording format (tables, channels, radar files); rosbag2: --data is a ROS 2 bag (MCAP or "
        "sqlite3; pip install 'sparc-deploy[ros]'), a Foxglove protobuf MCAP file is detected and read too; "
        "mcap-foxglove: --data must be a Foxglove protobuf MCAP file (foxglove.CompressedImage/RawImage, "
        "PointCloud, CameraCalibration, FrameTransform(s); pip install 'sparc-deploy[foxglove]'), else an "
        "error says why",
    )
    data.add_argument(
        "--topics",
        default=None,
        metavar="TOPICS.yaml",
        help="--format rosbag2 / mcap-foxglove: the topic mapping of the rig (default: the nuScenes rig as "
        "sparc-convert writes it)",
    )
    data.add_argument(
        "--max-frames", type=int, default=None, help="stop after this many frames (of all --repeat passes)"
    )
    data.add_argument(
        "--repeat",
        type=int,
        default=1,
        metavar="N",
        help="run the selected scenes N times over (a soak run: memory reset at each pass start, every "
        "frame reported with its 'loop', the submission written once per sample from the first pass)",
    )


def _scaleout_arguments(scale) -> None:
    scale.add_argument(
        "--workers",
        type=int,
        default=1,
        help="worker processes, each with its own Detector running whole scenes (longest first); "
        "threads per worker: --threads, else max(1, cores // N)",
    )
    scale.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="run the workers as Ray actors on the cluster at ADDRESS ('auto': the running one, else a "
        "local one; 'local': a new local one); pip install 'sparc-deploy[ray]'",
    )


def _live_arguments(live) -> None:
    from sparc.runtime.viz.render import MIN_SCORE

    live.add_argument(
        "--foxglove",
        default=None,
        metavar="[HOST:]PORT",
        help="serve the run live to the Foxglove app (Open connection -> Foxglove WebSocket, "
        "ws://HOST:PORT; layout: runtime/viz/foxglove_layout.json): camera images with the projected "
        "boxes, radar points, 3D boxes, transforms and per-frame status; HOST defaults to 127.0.0.1 "
        "(this machine only); a late or slow client never stalls the run (pip install 'sparc-deploy[live]')",
    )
    live.add_argument(
        "--foxglove-min-score",
        type=float,
        default=MIN_SCORE,
        metavar="SCORE",
        help="--foxglove shows the boxes scoring at least this (the results file keeps every box above "
        "--score-threshold); the server's name and its box channels' metadata (score_threshold) say it",
    )
    live.add_argument(
        "--foxglove-wait",
        type=float,
        default=0.0,
        metavar="S",
        help="--foxglove: before the first frame, wait up to S seconds for a client to subscribe",
    )
    live.add_argument(
        "--realtime",
        nargs="?",
        type=float,
        const=1.0,
        default=None,
        metavar="SPEED",
        help="replay the recording at its sensor rate (SPEED x real time, default 1): when the run falls "
        "behind, the latest complete frame is processed and the older ones are skipped (counted); per "
        "frame the end-to-end latency (detections handed on minus the frame's latest sensor stamp) and "
        "deadline misses, in the latency table and the report's 'realtime' block",
    )
    live.add_argument(
        "--deadline-ms",
        type=float,
        default=None,
        metavar="MS",
        help="--realtime: a frame whose end-to-end latency exceeds this misses its deadline (default: "
        "the recording's frame period / SPEED)",
    )


def _output_arguments(out) -> None:
    out.add_argument(
        "--out",
        default="results.json",
        help="nuScenes submission JSON (extended frame by "
        "frame: a loadable file with every finished frame after Ctrl-C or a kill)",
    )
    out.add_argument(
        "--latency",
        default=None,
        help="latency + per-frame status JSON (default: next to --out as <name>.latency.json)",
    )
    out.add_argument(
        "--trace",
        default=None,
        help="Chrome trace JSON of every stage (open in Perfetto or chrome://tracing)",
    )
    out.add_argument(
        "--bag-out",
        default=None,
        metavar="BAG",
        help="also write the detections as a ROS 2 bag (MCAP): per frame a MarkerArray and a "
        "Detection3DArray plus the inputs' transforms, and with --track the tracks on /sparc/tracks "
        "(Detection3D.id = tracking_id) (pip install 'sparc-deploy[ros]')",
    )
    out.add_argument(
        "--render",
        default=None,
        metavar="DIR",
        help="also draw every frame as it is detected: DIR/frames/*.png (camera views with the projected "
        "boxes, a bird's-eye view with radar points and ground truth) and DIR/sequence.mp4",
    )
    out.add_argument(
        "--tracks",
        default=None,
        metavar="TRACKS.json",
        help="--track: the tracking submission (default: next to --out as <name>.tracks.json)",
    )
    out.add_argument("--no-progress", action="store_true", help="no progress bar")
    out.add_argument("--verbose", action="store_true", help="also log every input problem as it is read")


# --- one process -------------------------------------------------------------------------------


def resolve_outputs(args) -> None:
    """--latency and --tracks default to files next to --out; --tracks is None without --track."""
    out = Path(args.out)
    args.latency = Path(args.latency) if args.latency else out.with_name(f"{out.stem}.latency.json")
    if not args.track:
        args.tracks = None
    else:
        args.tracks = Path(args.tracks) if args.tracks else out.with_name(f"{out.stem}.tracks.json")


def _sinks(args, stack: contextlib.ExitStack) -> list:
    """The run's sinks, in the order they get each frame: results, tracks, the detections bag, pictures;
    each closed when the run ends (however it ends)."""
    from sparc.runtime.postprocess.submission import ResultsWriter, submission_meta

    sinks = [stack.enter_context(ResultsWriter(args.out, submission_meta()))]
    if args.track:
        sinks.append(stack.enter_context(ResultsWriter(args.tracks, submission_meta(), content="tracks")))
    if args.bag_out:
        from sparc.runtime.viz.bagout import DetectionsBagWriter

        sinks.append(stack.enter_context(DetectionsBagWriter(args.bag_out)))
    if args.render:
        from sparc.runtime.viz.render import (
            FrameRenderer,
            RenderSink,
            SequenceWriter,
            load_ground_truth_boxes,
        )

        gt = load_ground_truth_boxes(args.data, args.version, args.split, args.scenes)
        writer = SequenceWriter(args.render, FrameRenderer())
        sinks.append(RenderSink(stack.enter_context(writer), gt))
    return sinks


def _pace(args, frames, det):
    """--realtime: the frames paced at the sensor rate (a RealtimeReplay); None without it."""
    if args.realtime is None:
        return None
    from sparc.runtime.engine.realtime import RealtimeConfig, RealtimeReplay

    config = RealtimeConfig(speed=args.realtime, deadline_ms=args.deadline_ms, memory=det.memory_policy)
    return RealtimeReplay(frames, config)


def _live_sinks(args, stack: contextlib.ExitStack, det, replay) -> list:
    """--foxglove: the live view's sink (served from before the first frame until the run ends)."""
    if not args.foxglove:
        return []
    from sparc.runtime.viz.foxglove import FoxgloveConfig, FoxgloveSink, parse_address

    host, port = parse_address(args.foxglove)
    config = FoxgloveConfig(host, port, args.foxglove_min_score, args.foxglove_wait)
    sink = FoxgloveSink(config, det.config.camera_names, timings=det.timings, replay=replay)
    stack.enter_context(sink)
    print(f"live view: ws://{host}:{sink.port} ({sink.name})", file=sys.stderr)
    return [sink]


def _realtime_report(summary, det, replay) -> None:
    """--realtime: the latency table's end_to_end / sensor_wait rows, the report's block, each frame's."""
    if replay is None:
        return
    warmup = det.timings.warmup
    summary.latency.update(replay.latency_rows(warmup))
    summary.extra["realtime"] = replay.summary(warmup)
    records = iter(replay.frames)  # the frames it handed on, in the order they ran
    rec = next(records, None)
    for entry in summary.frames:  # a frame the source failed to produce was not paced
        if rec is not None and entry["sample_token"] == rec.sample_token:
            entry["realtime"] = rec.to_dict()
            rec = next(records, None)


class _Stop(Exception):
    """--on-error fail: a frame had an input problem."""


def _drive(args, det, frames, sinks, bar, replay=None) -> str:
    """Runs the frames through the Detector into the sinks; how the run ended."""
    try:
        with contextlib.closing(det.run(frames, sinks=sinks)) as results:
            for dets in results:
                if replay is not None:
                    replay.ready(dets)
                bar.update(1)
                if dets.status != Status.OK:
                    bar.write(
                        f"frame {dets.index} ({dets.scene} {dets.sample_token}) {dets.status}: "
                        f"{'; '.join(dets.reasons)}",
                        file=sys.stderr,
                    )
                if args.on_error == "fail" and dets.status != Status.OK:
                    raise _Stop(f"--on-error fail: frame {dets.index} {dets.status}")
    except KeyboardInterrupt:
        return "interrupted"
    except _Stop as e:
        return f"stopped ({e})"
    return "interrupted" if det.stopped else "complete"


def run(args) -> int:
    """sparc-run with parsed arguments in one process: Detector + recording -> sinks, report, trace."""
    from tqdm import tqdm

    from sparc.runtime.apps.outputs import check_outputs
    from sparc.runtime.engine.detector import Detector
    from sparc.runtime.engine.manifest import hash_seconds as manifest_hash_seconds
    from sparc.runtime.engine.trace import write_trace
    from sparc.runtime.io.recording import open_recording

    check_outputs(args.out, args.latency, args.trace, args.tracks)  # never overwrite a foreign file
    det = Detector.from_export(args.export_dir, detector_config(args))
    source = open_recording(
        args.data,
        args.version,
        config=det,
        split=args.split,
        scenes=args.scenes,
        format=args.format,
        on_error=args.on_error,
        topics=args.topics,
        repeat=args.repeat,
    )
    total = len(source) if args.max_frames is None else min(len(source), args.max_frames)
    frames = (f for i, f in zip(range(total), source))
    replay = _pace(args, frames, det)
    bar = tqdm(total=total, unit="frame", disable=True if args.no_progress else None, file=sys.stderr)
    with contextlib.ExitStack() as stack:
        stack.callback(det.close)
        stack.callback(bar.close)
        sinks = _sinks(args, stack) + _live_sinks(args, stack, det, replay)
        with stop_on_signals(det.stop, lambda: det.stopped, "after the current frame"):
            ended = _drive(args, det, replay or frames, sinks, bar, replay)
    statuses = det.statuses
    summary = RunSummary(
        ended=ended,
        variant=det.manifest.variant,
        schedule=det.schedule.value,
        backend=det.describe(),
        runner=f"[{det.backend.label()}] " if hasattr(det.backend, "label") else "",
        scenes=source.scene_names,
        total=total,
        frames=[s.to_dict() for s in statuses],
        latency=det.timings.summary(),
        max_views=det.config.max_views_per_point,
        input_notes=list(getattr(source, "notes", None) or []),
        extra={"load": {"graph_sha256_s": round(manifest_hash_seconds(), 4)}, "repeat": args.repeat},
    )
    _realtime_report(summary, det, replay)
    if det.tracker is not None:
        summary.tracking, summary.tracking_line = det.tracker.stats.to_dict(), det.tracker.stats.summary()
    if args.trace:
        write_trace(args.trace, det.timings, {s.index: s.sample_token for s in statuses})
    return finish(args, summary)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error(f"--repeat {args.repeat}: use 1 or more passes")
    once = [f"--{o.replace('_', '-')}" for o in ("render", "bag_out") if getattr(args, o)]
    if args.repeat > 1 and once:
        parser.error(
            f"--repeat {args.repeat} with {' '.join(once)}: these draw/write every frame, so each sample "
            f"would appear {args.repeat} times; run them without --repeat"
        )
    _check_live(parser, args)
    resolve_outputs(args)
    try:
        with _quiet_loggers(args.verbose):
            if args.workers > 1 or args.ray:
                from sparc.runtime.apps.scaleout.sharded import run_sharded

                return run_sharded(args)
            return run(args)
    except SparcRuntimeError as e:  # the run could not start (export, recording, options)
        print(f"sparc-run: error: {e}", file=sys.stderr)
        return EXIT_SETUP


def _check_live(parser, args) -> None:
    """--realtime and --foxglove run in one process, on one pass of the recording's clock."""
    live = [f for f, on in (("--realtime", args.realtime is not None), ("--foxglove", args.foxglove)) if on]
    if live and (args.workers > 1 or args.ray):
        parser.error(f"{' '.join(live)} with --workers/--ray: a live run is one process; drop one of them")
    if args.realtime is not None and not args.realtime > 0:
        parser.error(f"--realtime {args.realtime}: use a positive SPEED (1 = as recorded)")
    if args.deadline_ms is not None and args.realtime is None:
        parser.error("--deadline-ms needs --realtime")


@contextlib.contextmanager
def _quiet_loggers(verbose: bool):
    """Readers log each input problem; the run prints them once per frame, so they are shown only
    with --verbose. The runtime logger's level is restored afterwards (main() called in-process)."""
    logging.basicConfig(format="%(levelname)s %(name)s: %(message)s")
    logger = logging.getLogger("sparc.runtime")
    before = logger.level
    logger.setLevel(logging.INFO if verbose else logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(before)


if __name__ == "__main__":
    raise SystemExit(main())
