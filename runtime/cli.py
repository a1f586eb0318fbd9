"""`sparc-run`: run an export on a recorded drive, write detections and a latency breakdown.

    sparc-run EXPORT_DIR --data DATAROOT --version VERSION [--split NAME | --scenes NAME ...]

Everything about the model comes from EXPORT_DIR (its manifest); the recording is read from its
nuScenes/TruckScenes-format tables. Outputs: the nuScenes submission JSON (written frame by frame,
loadable after any interruption), a latency/report JSON (per-stage statistics, per-frame status),
an optional Chrome trace, and the latency table on stdout. Torch is imported only with
`--backend torch`.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from sparc.runtime.sessions import SCHEDULES, cpu_cores

FORMATS = ("nuscenes", "truckscenes")
EXIT_OK, EXIT_SETUP, EXIT_ALL_FAILED, EXIT_STOPPED, EXIT_INTERRUPTED = 0, 2, 3, 4, 130


class RunError(RuntimeError):
    """A run cannot start (bad export, recording or options); the message says what to do."""


def default_schedule(providers: Sequence[str], cores: int | None = None) -> str:
    """The fastest schedule for this machine: pipelined whenever there are 2+ cores or an accelerator
    (the branches and the next frame's preprocessing overlap inference), sequential on one core, where
    overlapping threads only add switching. (2-core Xeon shared with other jobs, tiny at 256x704:
    overlap saved 0.24 s per frame concurrent and 0.32 s pipelined against the sum of the stages,
    measured within each run; whole-run frame times varied more than that from run to run.)"""
    cores = cores or cpu_cores()
    accel = any(p != "CPUExecutionProvider" for p in providers)
    return "pipelined" if accel or cores >= 2 else "sequential"


class _DefaultsFormatter(argparse.HelpFormatter):
    """Appends "(default: X)" to options that have a real default and do not describe it already."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or action.default in (None, False, argparse.SUPPRESS) or not action.option_strings:
            return text
        return f"{text} (default: %(default)s)"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sparc-run",
        description="Run a SpaRC export (camera backbone, radar encoder, fusion decoder ONNX graphs) on a "
                    "recorded drive: detections in the nuScenes submission format, a per-stage latency "
                    "breakdown and a per-frame status report. Needs only onnxruntime, numpy and OpenCV "
                    "(torch only for --backend torch).",
        formatter_class=_DefaultsFormatter)
    p.add_argument("export_dir", metavar="EXPORT_DIR", help="directory written by sparc-export (manifest.json "
                   "and the graphs)")
    data = p.add_argument_group("recording")
    data.add_argument("--data", required=True, metavar="DATAROOT", help="dataset root (holds VERSION/ and "
                      "samples/, sweeps/)")
    data.add_argument("--version", default="v1.0-mini", help="table folder under DATAROOT, e.g. v1.0-trainval")
    sel = data.add_mutually_exclusive_group()
    sel.add_argument("--split", help="scene split: a name from VERSION/splits.json, {\"name\": [scene "
                     "names]}, or an official nuScenes split (val, mini_val, ...; needs nuscenes-devkit "
                     "installed for the scene lists) (default: every scene of VERSION)")
    sel.add_argument("--scenes", nargs="+", metavar="NAME", help="scene names to run, in this order")
    data.add_argument("--format", choices=FORMATS, default="nuscenes", help="recording format (tables, "
                      "channels, radar files)")
    data.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    data.add_argument("--on-error", choices=("degrade", "fail"), default="degrade",
                      help="bad input: degrade = zero-fill/skip it, mark the frame degraded and go on; fail = "
                           "stop the run at the first input problem")
    run = p.add_argument_group("execution")
    run.add_argument("--precision", choices=("fp32", "fp16"), default="fp32", help="which exported graphs")
    run.add_argument("--schedule", choices=("auto", *SCHEDULES), default="auto",
                     help="sequential: one stage at a time; concurrent: camera and radar branches at once; "
                          "pipelined: also reads/preprocesses the next frame during inference; auto: the "
                          "fastest for this machine (pipelined on 2+ cores or a GPU)")
    run.add_argument("--backend", choices=("ort", "torch"), default="ort",
                     help="ort: the ONNX graphs in ONNX Runtime; torch: the checkpoint's torch modules on "
                          "the same preprocessed frames (reference detections and timings)")
    run.add_argument("--providers", default="auto", help="ONNX Runtime execution providers, comma separated "
                     "(cpu, cuda, tensorrt); auto = TensorRT/CUDA when installed, then CPU")
    run.add_argument("--threads", default=None, help="intra-op threads: N for every graph, or "
                     "camera=N,radar=N,decoder=N (default: a budget for the schedule and the cores, so that "
                     "branches running at once share the cores)")
    run.add_argument("--checkpoint", default=None, help="--backend torch: the checkpoint (default: the one "
                     "recorded in the manifest)")
    run.add_argument("--max-gap", type=float, default=2.0, help="seconds between frames above which the "
                     "temporal memory is reset")
    run.add_argument("--score-threshold", type=float, default=0.0, help="drop boxes scoring below this")
    run.add_argument("--max-boxes", type=int, default=500, help="boxes per sample (the submission allows 500)")
    out = p.add_argument_group("outputs")
    out.add_argument("--out", default="results.json", help="nuScenes submission JSON (extended frame by "
                     "frame: a loadable file with every finished frame after Ctrl-C or a kill)")
    out.add_argument("--latency", default=None, help="latency + per-frame status JSON (default: next to "
                     "--out as <name>.latency.json)")
    out.add_argument("--trace", default=None, help="Chrome trace JSON of every stage (open in Perfetto or "
                     "chrome://tracing)")
    out.add_argument("--warmup", type=int, default=1, help="frames left out of the latency statistics")
    out.add_argument("--no-progress", action="store_true", help="no progress bar")
    out.add_argument("--verbose", action="store_true", help="also log every input problem as it is read")
    return p


# --- wiring -------------------------------------------------------------------------------------

def open_source(args, cfg):
    """The frame source for --format, reading cfg's cameras and radar sweeps in the reference frame."""
    from sparc.runtime.sources.errors import InputError, SelectionError

    if args.format == "truckscenes":
        from sparc.runtime.sources.truckscenes import TruckScenesSource as Source
    else:
        from sparc.runtime.sources.nuscenes import NuScenesSource as Source
    try:
        return Source(args.data, args.version, scenes=args.scenes, split=args.split, cameras=cfg.camera_names,
                      sweeps=cfg.radar_sweeps, reference_frame=cfg.reference_frame, on_error=args.on_error)
    except (SelectionError, InputError, OSError) as e:
        raise RunError(f"cannot read the recording at {args.data} ({args.version}): {e}") from e


def make_preprocessors(cfg, radar_format: str, on_error: str):
    """(camera_pre, radar_pre) for the Runner: frame -> (spec-named arrays, issues, info)."""
    from sparc.runtime.preprocess.camera import CameraPreprocessor
    from sparc.runtime.preprocess.radar import RadarPreprocessor

    cam = CameraPreprocessor.from_config(cfg, on_error=on_error)
    rad = RadarPreprocessor.from_config(cfg, radar_format=radar_format, on_error=on_error)

    def camera_pre(frame):
        c = cam(frame)
        return {"images": c.images, "ego2img": c.ego2img}, [str(i) for i in c.issues], \
            {"cameras_valid": int(c.valid.sum())}

    def radar_pre(frame):
        r = rad(frame)
        return {"radar_points": r.points, "radar_valid": r.valid}, [str(i) for i in r.report.issues], \
            {"radar_points": r.report.num_valid, "radar_dropped_limit": r.report.dropped_limit}

    return camera_pre, radar_pre


def _machine() -> dict:
    import onnxruntime as ort

    return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cores": cpu_cores(), "python": platform.python_version(), "numpy": np.__version__,
            "onnxruntime": ort.__version__}


def _latency_path(args) -> Path:
    if args.latency:
        return Path(args.latency)
    out = Path(args.out)
    return out.with_name(f"{out.stem}.latency.json")


def _write_json(path: Path, doc: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(doc, indent=1, default=str))
    os.replace(tmp, path)


class _Stop(Exception):
    """--on-error fail: a frame had an input problem."""


def _install_stop_handlers(runner) -> dict:
    """Ctrl-C / SIGTERM: the first ends the run after the frame in progress (every finished frame is
    written and the report is saved), a second aborts at once. Returns the previous handlers."""
    if threading.current_thread() is not threading.main_thread():
        return {}

    def handler(signum, _frame):
        if runner.stopped:
            raise KeyboardInterrupt(f"signal {signum}")
        runner.stop()
        print(f"sparc-run: signal {signum}: stopping after the current frame (again to abort)", file=sys.stderr)

    return {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}


# --- main ---------------------------------------------------------------------------------------

def setup(args):
    """Manifest, backend, source, preprocessors: everything before the first frame."""
    from sparc.runtime.backends import BackendError, make_backend
    from sparc.runtime.manifest import Manifest, ManifestError
    from sparc.runtime.sessions import SessionError, parse_threads, resolve_providers

    try:
        manifest = Manifest.load(args.export_dir)
        providers = resolve_providers(args.providers.split(","))
        schedule = default_schedule(providers) if args.schedule == "auto" else args.schedule
        budget = parse_threads(args.threads, schedule)
        backend = make_backend(args.backend, manifest, args.precision, providers=providers, budget=budget,
                               checkpoint=args.checkpoint)
    except (ManifestError, SessionError, BackendError) as e:
        raise RunError(str(e)) from e
    source = open_source(args, manifest.config)
    camera_pre, radar_pre = make_preprocessors(manifest.config, source.RADAR_FORMAT, args.on_error)
    return manifest, backend, schedule, source, camera_pre, radar_pre


def run(args) -> int:
    from tqdm import tqdm

    from sparc.runtime.results import ResultsWriter, submission_meta
    from sparc.runtime.scheduler import FAILED, OK, Runner
    from sparc.runtime.state import MemoryState
    from sparc.runtime.timing import Timings, format_table
    from sparc.runtime.trace import write_trace

    manifest, backend, schedule, source, camera_pre, radar_pre = setup(args)
    cfg = manifest.config
    total = len(source) if args.max_frames is None else min(len(source), args.max_frames)
    frames = (f for i, f in zip(range(total), source))
    timings = Timings(args.warmup)
    bar = tqdm(total=total, unit="frame", disable=True if args.no_progress else None, file=sys.stderr)

    def on_frame(status):
        bar.update(1)
        if status.status != OK:
            bar.write(f"frame {status.index} ({status.scene} {status.sample_token}) {status.status}: "
                      f"{'; '.join(status.reasons)}", file=sys.stderr)
        if args.on_error == "fail" and status.status != OK:
            raise _Stop(f"--on-error fail: frame {status.index} {status.status}")

    writer = ResultsWriter(args.out, submission_meta()).open()
    runner = Runner(backend, camera_pre, radar_pre, MemoryState(backend.specs["fusion_decoder"], args.max_gap),
                    writer, cfg.class_names, schedule=schedule, timings=timings,
                    score_threshold=args.score_threshold, max_boxes=args.max_boxes, on_frame=on_frame)
    ended = "complete"
    previous = _install_stop_handlers(runner)
    try:
        runner.run(frames)
        ended = "interrupted" if runner.stopped else ended
    except KeyboardInterrupt:
        ended = "interrupted"
    except _Stop as e:
        ended = f"stopped ({e})"
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
        writer.close()
        bar.close()
    statuses = runner.statuses
    counts = {s: sum(st.status == s for st in statuses) for s in ("ok", "degraded", "failed")}
    summary = timings.summary()
    title = (f"sparc-run {manifest.variant} {args.precision} backend={backend.name} schedule={schedule} "
             f"frames={len(statuses)}/{total} ok={counts['ok']} degraded={counts['degraded']} "
             f"failed={counts['failed']} ({ended})")
    print(format_table(summary, title))
    report = {"command": sys.argv, "ended": ended, "export_dir": str(args.export_dir),
              "variant": manifest.variant, "precision": args.precision, "schedule": schedule,
              "backend": backend.describe(), "machine": _machine(),
              "data": {"dataroot": args.data, "version": args.version, "format": args.format,
                       "split": args.split, "scenes": list(source.scene_names)},
              "frames_total": total, "counts": counts, "results": str(args.out), "latency": summary,
              "frames": [s.to_dict() for s in statuses]}
    _write_json(_latency_path(args), report)
    if args.trace:
        write_trace(args.trace, timings, {s.index: s.sample_token for s in statuses})
    print(f"results: {args.out}  report: {_latency_path(args)}" + (f"  trace: {args.trace}" if args.trace else ""))
    if ended == "interrupted":
        return EXIT_INTERRUPTED
    if ended != "complete":
        return EXIT_STOPPED
    return EXIT_ALL_FAILED if statuses and counts[FAILED] == len(statuses) else EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.max_boxes < 1 or args.max_boxes > 500:
        build_parser().error("--max-boxes must be in 1..500 (the submission limit)")
    _quiet_loggers(args.verbose)
    try:
        return run(args)
    except RunError as e:
        print(f"sparc-run: error: {e}", file=sys.stderr)
        return EXIT_SETUP


def _quiet_loggers(verbose: bool) -> None:
    """Readers log each input problem; the run prints them once per frame, so they are shown only
    with --verbose."""
    logging.basicConfig(format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("sparc.runtime").setLevel(logging.INFO if verbose else logging.ERROR)


if __name__ == "__main__":
    raise SystemExit(main())
