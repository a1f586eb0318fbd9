"""`sparc-bench`: the latency-breakdown benchmark (variants x precision ladder x schedules x backends).

    sparc-bench [-o OUT] [--variants tiny small] [--backends ort openvino torch-eager torch-compile ...]
                [--precisions fp32 fp16 bf16 int8 best] [--checkpoint tiny=CKPT] [--track] [--device cpu]

Detects the CPU class (benchmarks/cpu_class.py) and measures the memory bandwidth (a STREAM-like triad,
benchmarks/bandwidth.py); runs every configuration (benchmarks/matrix.py: the precision ladder of each
backend next to the torch baselines, torch.compile among them) on the same frames of a generated
recording through the runtime's frame loop, each configuration in its own process, repeats interleaved
across configurations; then every configuration runs the whole recording once more, untimed, and its
detections (tracks with --track) are scored (benchmarks/accuracy.py: NDS/mAP, AMOTA), and each worker
measures the matmul peaks of what it ran. Each graph's floor (benchmarks/floor.py) comes from its FLOPs
and bytes against those peaks and the bandwidth. A rung whose graphs failed validation is listed as such
and not timed (benchmarks/ladder.py). Writes OUT/results.json (rows with every statistic as a number,
metadata), OUT/results.md (tables and ratios), OUT/detections/ (each configuration's submissions) and
OUT/breakdown.png (stacked per-stage bars; needs matplotlib). OUT defaults to
benchmarks/results/<cpu-class>-<cores>core (the committed results' folder for this CPU class; the cache
then defaults to bench_out/cache). Checkpoints (tiny: the committed reference
checkpoint; other variants, --reduced or --random-init: sparc-init; or --checkpoint), exports
(sparc-export) and the recording are built once and cached under OUT/cache (or --cache).

The committed results, on a quiet machine (benchmarks/README.md: the same, and a reduced check):

    sparc-bench --cache /tmp/sparc-bench-cache --variants tiny small --scenes 3 --track

Exit codes: 0 every timed configuration measured (rungs the export lacks or that failed validation are
listed, not timed); 1 a configuration failed or the JSON does not match its schema; 2 the run cannot
start (e.g. --device cuda without CUDA: never a silent CPU run).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from sparc.benchmarks import matrix, meta, prepare, ratios, report, scaling, schema
from sparc.benchmarks.bandwidth import TriadConfig, triad
from sparc.benchmarks.cpu_class import CpuClass, classify, results_folder
from sparc.benchmarks.device import check_device
from sparc.benchmarks.errors import BenchError
from sparc.benchmarks.floor import with_floors
from sparc.benchmarks.inputs import prepare_exports
from sparc.benchmarks.ladder import EMULATED
from sparc.benchmarks.measure import SPLIT, measure
from sparc.config import PRESETS
from sparc.runtime.engine.execution import cpu_cores
from sparc.runtime.engine.schedules import SCHEDULES

EXIT_OK, EXIT_FAILED, EXIT_SETUP = 0, 1, 2
DEFAULT_RESULTS = (
    Path("benchmarks") / "results"
)  # -o's default parent (the committed results, from the repo root)
DEFAULT_CACHE = Path("bench_out") / "cache"  # --cache's default without -o (git-ignored)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sparc-bench",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "-o",
        "--out",
        default=None,
        help="output directory (default benchmarks/results/<cpu-class>-<cores>core, e.g. avx2-2core)",
    )
    p.add_argument(
        "--cache",
        default=None,
        help="cache of recordings, checkpoints and exports (default OUT/cache; bench_out/cache when -o is "
        "not given)",
    )
    p.add_argument("--variants", nargs="+", default=["tiny", "small"], choices=sorted(PRESETS))
    p.add_argument(
        "--backends",
        nargs="+",
        default=None,
        choices=matrix.BACKENDS,
        help="ort, openvino (precision ladders); torch-eager (FP32); torch-bf16 (CPU autocast + "
        "channels_last); torch-compile (inductor FP32); torch-compile-bf16 (inductor, bf16 + "
        "channels_last: timed by default only where bf16 is native); torch-fp16 (CUDA). Default: every "
        "backend of --device (openvino when installed)",
    )
    p.add_argument(
        "--precisions",
        nargs="+",
        default=list(matrix.LADDER),
        choices=matrix.LADDER,
        help="ladder rungs of ort/openvino (each backend runs those of its ladder; best: per graph the "
        "fastest that passed validation)",
    )
    p.add_argument(
        "--schedules",
        nargs="+",
        default=list(SCHEDULES),
        choices=SCHEDULES,
        help="runtime schedules (rungs and torch run the first; ort fp32 and each best run all)",
    )
    p.add_argument(
        "--checkpoint",
        dest="checkpoints",
        action="append",
        default=[],
        metavar="VARIANT=CKPT",
        help="export and benchmark this checkpoint for VARIANT instead of its default (the reference "
        "checkpoint where one exists, tiny: checkpoints/tiny-synthetic.safetensors; else a seeded random "
        "init) (repeatable)",
    )
    p.add_argument(
        "--recording-seed",
        type=int,
        default=4242,
        help="seed of the generated recording (4242: the held-out seed no reference checkpoint trained on)",
    )
    p.add_argument(
        "--scenes", type=int, default=1, help="scenes of the recording (the accuracy pass runs them all)"
    )
    p.add_argument(
        "--recording-style",
        choices=sorted(prepare.RECORDING_STYLES),
        default="flat",
        help="flat: the demo's recording; textured: the training data's look (camera-like activations, "
        "where a precision's accuracy cost shows; what the reference checkpoint trained on)",
    )
    p.add_argument("--track", action="store_true", help="track the detections: a track stage and AMOTA")
    p.add_argument(
        "--no-accuracy", dest="accuracy", action="store_false", help="skip the NDS/mAP/AMOTA columns"
    )
    p.add_argument("--full-matrix", action="store_true", help="cross every backend, precision and schedule")
    p.add_argument(
        "--device",
        choices=("cpu", "cuda"),
        default="cpu",
        help="cuda: torch FP16 with a CUDA stream per branch, ORT with the CUDA/TensorRT provider",
    )
    p.add_argument("--frames", type=int, default=6, help="frames per repeat (one scene of the recording)")
    p.add_argument("--warmup", type=int, default=1, help="frames of each repeat left out of the statistics")
    p.add_argument("--repeats", type=int, default=5, help="interleaved repeats per configuration")
    p.add_argument(
        "--pause", type=float, default=0.5, help="seconds between repeats (idle pools stop spinning)"
    )
    p.add_argument(
        "--quick-export",
        action="store_true",
        help="FP32 graphs through the export API without validation (tests, quick looks)",
    )
    p.add_argument(
        "--export",
        dest="exports",
        action="append",
        default=[],
        metavar="VARIANT=EXPORT_DIR",
        help="benchmark this existing export for VARIANT instead of building one (repeatable); the "
        "torch backends use the checkpoint its manifest records",
    )
    p.add_argument("--reduced", action="store_true", help="reduced (test-sized) configs of the variants")
    p.add_argument(
        "--random-init",
        action="store_true",
        help="seeded random-init checkpoints (sparc-init) even where a reference checkpoint exists "
        "(tiny: checkpoints/tiny-synthetic.safetensors, the default)",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="config override for sparc-init (repeatable), e.g. max_radar_points=1024",
    )
    p.add_argument(
        "--compile-backend",
        default="inductor",
        help="torch.compile's backend for torch-compile*: inductor (what a user gets); aot_eager or eager "
        "trace without generating code (quick checks of the harness, not a measurement of torch.compile)",
    )
    lim = p.add_argument_group("machine limits")
    lim.add_argument(
        "--triad-mb",
        type=float,
        default=None,
        help="MB per array of the bandwidth triad (default 4x the last-level cache, at least 64)",
    )
    lim.add_argument(
        "--triad-threads", type=int, default=None, help="threads of the triad (default: the cores)"
    )
    sc = p.add_argument_group("scaling sweep")
    sc.add_argument("--no-scaling", dest="scaling", action="store_false", help="skip the sweep")
    sc.add_argument("--scaling-variant", default="small", choices=sorted(PRESETS))
    sc.add_argument(
        "--points",
        nargs="*",
        type=int,
        default=list(scaling.DEFAULT_POINTS),
        help="radar slot counts P (every slot valid); the flag alone: no points axis",
    )
    sc.add_argument(
        "--queries",
        nargs="*",
        type=int,
        default=list(scaling.DEFAULT_QUERIES),
        help="query counts; the flag alone: no queries axis",
    )
    sc.add_argument(
        "--query-sweep-points", type=int, default=1200, help="valid radar points in the query sweep"
    )
    sc.add_argument("--scaling-rounds", type=int, default=5, help="interleaved rounds per sweep point")
    p.add_argument("--no-plot", dest="plot", action="store_false", help="no PNG")
    return p


# --- preflight ------------------------------------------------------------------------------------------


def _scaling(args, cache: Path, recording: Path, exports: dict, logs: Path, log) -> dict:
    v = args.scaling_variant
    from sparc.runtime.engine.manifest import Manifest

    base = exports.get(v) or prepare_exports(args, cache, recording, [v], log)[v]
    cfg = Manifest.load(base.export_dir).config
    points = scaling.plan(
        cache, base.checkpoint, base, cfg, args.points, args.queries, args.query_sweep_points, log
    )
    return scaling.run(points, args.scaling_rounds, logs, v, log)


def settings_doc(args, configs: list[matrix.BenchConfig]) -> dict:
    """The doc's "settings": the options and the planned configuration list (timed or not)."""
    return {
        "variants": args.variants,
        "backends": args.backends,
        "precisions": args.precisions,
        "schedules": args.schedules,
        "device": args.device,
        "frames": args.frames,
        "warmup": args.warmup,
        "repeats": args.repeats,
        "full_matrix": args.full_matrix,
        "export_mode": prepare.QUICK if args.quick_export else prepare.VALIDATED,
        "recording": f"generated (sparc.synth, {args.recording_style}, seed {args.recording_seed}, "
        f"{args.scenes} scene(s)), split {SPLIT}",
        "reduced": args.reduced,
        "overrides": args.overrides,
        "checkpoints": args.checkpoints,
        "track": args.track,
        "accuracy": args.accuracy,
        "compile_backend": args.compile_backend,
        "configurations": [c.to_dict() for c in configs],
    }


def exports_doc(exports: dict[str, prepare.ExportInfo]) -> dict:
    return {
        v: {
            "export_dir": str(e.export_dir),
            "mode": e.mode,
            "precisions": list(e.precisions),
            "failed": dict(e.failed),
            "notes": list(e.notes),
            "checkpoint": str(e.checkpoint),
        }
        for v, e in exports.items()
    }


def output_paths(args, cpu: CpuClass) -> tuple[Path, Path]:
    """(OUT, cache): -o, else benchmarks/results/<cpu-class>-<cores>core with the cache in bench_out/
    (git-ignored); --cache, else OUT/cache."""
    if args.out:
        out = Path(args.out)
        return out, Path(args.cache) if args.cache else out / "cache"
    out = DEFAULT_RESULTS / results_folder(cpu, cpu_cores())
    return out, Path(args.cache) if args.cache else DEFAULT_CACHE


def measure_bandwidth(args, log) -> dict:
    """The triad, before anything else runs."""
    threads = args.triad_threads or cpu_cores()
    bw = triad(TriadConfig(threads=threads, array_mb=args.triad_mb))
    log(
        f"memory bandwidth: {bw['gbytes_s']:.1f} GB/s (triad, {threads} threads, {bw['array_mb']:.0f} MB arrays)"
    )
    return bw


def skipped_emulated(configs: list[matrix.BenchConfig], cpu: CpuClass, asked: list[str]) -> list[dict]:
    """The "failed" entries of the configurations left out because their kernels are emulated here."""
    why = matrix.emulated(configs, cpu.native, asked)
    return [
        {"label": c.label, "skipped": True, "validation": EMULATED, "error": why[c.label], **c.to_dict()}
        for c in configs
        if c.label in why
    ]


def plan(args, cpu: CpuClass, log) -> tuple[list[matrix.BenchConfig], list[dict], dict]:
    """(every planned configuration, the "failed" entries of those left out as emulated, the "gpu"
    object); fills in --backends when it was not given."""
    asked = list(args.backends or [])
    if args.backends is None:
        args.backends = matrix.default_backends(args.device, importlib.util.find_spec("openvino") is not None)
    gpu = check_device(args.device, args.backends)
    configs = matrix.build_matrix(
        args.variants, args.backends, args.precisions, args.schedules, args.device, args.full_matrix
    )
    skipped = skipped_emulated(configs, cpu, asked)
    for f in skipped:
        log(f"  not timed {f['label']}: {f['error']}")
    return configs, skipped, gpu


def log(msg: str) -> None:
    print(msg, flush=True)


def run(args, argv: Sequence[str]) -> int:
    start = time.perf_counter()
    load_before = meta.load_average()
    cpu = classify(meta.cpu_info()["flags"])
    out, cache = output_paths(args, cpu)
    args.out = str(out)  # the measurement writes the detections under it
    logs = out / "logs"
    out.mkdir(parents=True, exist_ok=True)
    cache.mkdir(parents=True, exist_ok=True)
    log(f"CPU class {cpu.name} (native beyond fp32: {', '.join(cpu.native) or 'none'}); results in {out}")
    if load_before and load_before[0] > 1.5:
        log(f"warning: load average {load_before} (other work on the machine makes timings noisy)")
    bandwidth = measure_bandwidth(args, log)
    configs, skipped, gpu = plan(args, cpu, log)
    timed = [c for c in configs if c.label not in {f["label"] for f in skipped}]
    recording = prepare.ensure_recording(
        cache,
        scenes=args.scenes,
        frames=max(args.frames, 3),
        seed=args.recording_seed,
        log=log,
        style=args.recording_style,
    )
    exports = prepare_exports(args, cache, recording, args.variants, log, timed)
    rows, failed, peaks, acc_section = measure(args, timed, exports, recording, cache, logs, log)
    rows = [with_floors(r, bandwidth["gbytes_s"]) for r in rows]
    doc = {
        "schema": schema.SCHEMA_ID,
        "meta": meta.metadata_doc(list(argv), load_before),
        "settings": settings_doc(args, configs),
        "peaks": peaks,
        "bandwidth": bandwidth,
        "gpu": gpu,
        "exports": exports_doc(exports),
        "rows": rows,
        "failed": skipped + failed,
        "accuracy": acc_section,
        "ratios": ratios.ratios(rows),
        "scaling": None,
    }
    doc["settings"]["main_seconds"] = round(time.perf_counter() - start, 1)
    if args.scaling:
        t0 = time.perf_counter()
        doc["scaling"] = _scaling(args, cache, recording, exports, logs, log)
        doc["scaling"]["seconds"] = round(time.perf_counter() - t0, 1)
    doc["meta"]["load_average_after"] = meta.load_average()
    doc["meta"]["seconds"] = round(time.perf_counter() - start, 1)
    return write_outputs(doc, out, args.plot, log)


def write_outputs(doc: dict, out: Path, plot: bool, log) -> int:
    problems = schema.check_schema(doc)
    (out / "results.json").write_text(json.dumps(doc, indent=1, default=str) + "\n")
    md = report.markdown(doc)
    (out / "results.md").write_text(md)
    png = None
    if plot:
        from sparc.benchmarks.plot import write_plot

        png = write_plot(doc, out / "breakdown.png")
    print(md)
    log(
        f"wrote {out / 'results.json'}, {out / 'results.md'}"
        + (f", {png}" if png else " (no PNG: matplotlib missing or no rows)")
    )
    if problems:
        log("results JSON does not match its schema: " + "; ".join(problems[:10]))
        return EXIT_FAILED
    crashed = [f for f in doc["failed"] if not f.get("skipped")]
    return EXIT_FAILED if crashed or not doc["rows"] else EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    for name in ("frames", "repeats", "scenes"):
        if getattr(args, name) < 1:
            build_parser().error(f"--{name} must be >= 1")
    if not 0 <= args.warmup < args.frames:
        build_parser().error("--warmup must be in 0..frames-1")
    try:
        return run(args, argv)
    except (BenchError, matrix.MatrixError, prepare.PrepareError) as e:
        print(f"sparc-bench: error: {e}", file=sys.stderr)
        return EXIT_SETUP


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    raise SystemExit(main())
