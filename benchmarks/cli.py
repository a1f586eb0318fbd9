"""`sparc-bench`: the latency-breakdown benchmark (variants x precisions x schedules x backends).

    sparc-bench [-o OUT] [--variants tiny small] [--backends ort torch-eager torch-bf16] [--device cpu]

Runs every configuration on the same frames of a generated recording through the runtime's frame loop,
each configuration in its own process, repeats interleaved across configurations, and writes
OUT/results.json (rows with every statistic as a number, metadata), OUT/results.md (tables and ratios) and
OUT/breakdown.png (stacked per-stage bars; needs matplotlib). Checkpoints (sparc-init), exports
(sparc-export) and the recording are built once and cached under OUT/cache (or --cache).

Exit codes: 0 every configuration measured (configurations the export lacks, e.g. FP16 graphs that failed
validation, are listed as skipped); 1 a configuration failed or the JSON does not match its schema;
2 the run cannot start (e.g. --device cuda without CUDA: never a silent CPU run).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from sparc.benchmarks import flops, matrix, meta, prepare, report, scaling
from sparc.benchmarks.coordinator import WorkerError, WorkerProcess, interleave
from sparc.benchmarks.errors import BenchmarkError
from sparc.benchmarks.stats import aggregate, limit
from sparc.config import PRESETS
from sparc.runtime.types import SCHEDULES
from sparc.spec import GRAPH_NAMES, PRECISIONS

EXIT_OK, EXIT_FAILED, EXIT_SETUP = 0, 1, 2
SPLIT = "synthetic_val"


class BenchError(BenchmarkError, RuntimeError):
    """The benchmark cannot run as asked (no CUDA, bad options); the message says what to do."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sparc-bench",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("-o", "--out", default="bench_out", help="output directory")
    p.add_argument(
        "--cache", default=None, help="cache of recordings, checkpoints and exports (default OUT/cache)"
    )
    p.add_argument("--variants", nargs="+", default=["tiny", "small"], choices=sorted(PRESETS))
    p.add_argument(
        "--backends",
        nargs="+",
        default=list(matrix.CPU_BACKENDS),
        choices=matrix.BACKENDS,
        help="ort; torch-eager (FP32); torch-bf16 (CPU autocast + channels_last); torch-fp16 (CUDA)",
    )
    p.add_argument(
        "--precisions",
        nargs="+",
        default=list(PRECISIONS),
        choices=PRECISIONS,
        help="ONNX Runtime graph precisions (the first runs under every schedule)",
    )
    p.add_argument(
        "--schedules",
        nargs="+",
        default=list(SCHEDULES),
        choices=SCHEDULES,
        help="runtime schedules (torch backends run the first, other precisions the last)",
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
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="config override for sparc-init (repeatable), e.g. max_radar_points=1024",
    )
    sc = p.add_argument_group("scaling sweep")
    sc.add_argument("--no-scaling", dest="scaling", action="store_false", help="skip the sweep")
    sc.add_argument("--scaling-variant", default="small", choices=sorted(PRESETS))
    sc.add_argument(
        "--points",
        nargs="+",
        type=int,
        default=list(scaling.DEFAULT_POINTS),
        help="radar slot counts P (every slot valid)",
    )
    sc.add_argument(
        "--queries", nargs="+", type=int, default=list(scaling.DEFAULT_QUERIES), help="query counts"
    )
    sc.add_argument(
        "--query-sweep-points", type=int, default=1200, help="valid radar points in the query sweep"
    )
    sc.add_argument("--scaling-rounds", type=int, default=5, help="interleaved rounds per sweep point")
    p.add_argument("--no-plot", dest="plot", action="store_false", help="no PNG")
    return p


# --- preflight ------------------------------------------------------------------------------------------


def check_device(device: str, backends: list[str]) -> dict:
    """The "gpu" object of the results; raises BenchError for --device cuda without CUDA (never a silent
    CPU run): ONNX Runtime needs the CUDA or TensorRT provider, torch a CUDA device."""
    from sparc.runtime.sessions import CUDA, TENSORRT, available_providers

    have = available_providers()
    ort_gpu = [p for p in (TENSORRT, CUDA) if p in have]
    probe = subprocess.run(
        [
            sys.executable,
            "-c",
            "import torch; print(int(torch.cuda.is_available()), torch.__version__, torch.version.cuda)",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    fields = probe.stdout.split() if probe.returncode == 0 else ["0", "(torch not importable)", "None"]
    torch_cuda = fields[0] == "1"
    note = (
        f"torch {fields[1]} CUDA build {fields[2]}, torch.cuda.is_available()={torch_cuda}; "
        f"onnxruntime providers {have}"
    )
    if device == "cuda":
        problems = []
        if "ort" in backends and not ort_gpu:
            problems.append(
                f"onnxruntime has no CUDA/TensorRT provider (have {have}): pip install onnxruntime-gpu"
            )
        if any(b.startswith("torch") for b in backends) and not torch_cuda:
            problems.append(
                f"torch sees no CUDA device (torch {fields[1]}, CUDA build {fields[2]}): install a "
                f"CUDA build of torch on a machine with an NVIDIA GPU"
            )
        if problems:
            raise BenchError(
                "--device cuda: " + "; ".join(problems) + ". Nothing was measured (no silent CPU "
                "fallback); use --device cpu for the CPU benchmark"
            )
        return {"device": "cuda", "cuda_available": True, "note": f"GPU mode: ORT {ort_gpu}; {note}"}
    return {
        "device": "cpu",
        "cuda_available": torch_cuda or bool(ort_gpu),
        "note": f"CPU run; {note}"
        + ("" if torch_cuda or ort_gpu else "; no GPU here, so --device cuda stops with an error"),
    }


# --- preparation ----------------------------------------------------------------------------------------


def given_exports(items: list[str]) -> dict[str, prepare.ExportInfo]:
    """--export VARIANT=DIR entries as ExportInfo ("validated" when its manifest records a passed validation)."""
    from sparc.runtime.manifest import Manifest, ManifestError

    out = {}
    for item in items:
        variant, sep, path = item.partition("=")
        if not sep:
            raise BenchError(f"--export {item!r}: use VARIANT=EXPORT_DIR")
        try:
            m = Manifest.load(path)
        except ManifestError as e:
            raise BenchError(f"--export {item}: {e}") from e
        mode = prepare.VALIDATED if m.validation.get("passed") is True else "unvalidated"
        notes = [f"given with --export {item}"]
        record = (
            Path(path).parent / "bench_export.json"
        )  # an export sparc-bench built: why precisions are missing
        if record.is_file():
            notes += json.loads(record.read_text()).get("notes", [])
        out[variant] = prepare.ExportInfo(
            variant, Path(path), Path(m.checkpoint.get("path", "")), mode, tuple(m.precisions), tuple(notes)
        )
    return out


def prepare_exports(
    args, cache: Path, recording: Path, variants: list[str], log
) -> dict[str, prepare.ExportInfo]:
    out = given_exports(args.exports)
    for v in variants:
        if v in out:
            continue
        ckpt = prepare.ensure_checkpoint(cache, v, tuple(args.overrides), args.reduced, log=log)
        out[v] = prepare.ensure_export(
            cache, v, ckpt, recording, tuple(args.precisions), args.quick_export, log
        )
    return out


def graph_costs(cache: Path, export: prepare.ExportInfo) -> dict[str, dict[str, dict]]:
    """{precision: {graph: {"flops", "bytes_moved"}}} counted from the export's graphs (cached by hash)."""
    from sparc.runtime.manifest import Manifest, file_sha256

    m = Manifest.load(export.export_dir)
    store = cache / "flops.json"
    known = json.loads(store.read_text()) if store.is_file() else {}
    out: dict[str, dict[str, dict]] = {}
    for prec in export.precisions:
        out[prec] = {}
        for g in GRAPH_NAMES:
            path = m.graph_path(g, prec)
            key = file_sha256(path)
            if key not in known:
                known[key] = scaling.cost_dict(flops.count(str(path)))
            out[prec][g] = known[key]
    store.write_text(json.dumps(known, indent=1))
    return out


def worker_config(c: matrix.BenchConfig, export: prepare.ExportInfo, recording: Path, args) -> dict:
    return {
        "label": c.label,
        "backend": c.worker_backend,
        "mode": c.mode,
        "precision": c.precision,
        "schedule": c.schedule,
        "device": c.device,
        "export_dir": str(export.export_dir),
        "data": str(recording),
        "version": "v1.0-mini",
        "split": SPLIT,
        "frames": args.frames,
        "warmup": args.warmup,
    }


# --- measurement ----------------------------------------------------------------------------------------


def run_variant(
    configs: list[matrix.BenchConfig], export: prepare.ExportInfo, recording: Path, args, logs: Path, log
) -> tuple[dict[str, dict], list[dict], list[dict]]:
    """Sets up one worker per configuration, interleaves the repeats, measures each worker's peak.
    Returns ({label: {"config", "setup", "repeats"}}, peaks, failures); a configuration whose precision
    the export lacks (e.g. FP16 that failed validation) is a failure marked "skipped": true."""
    workers: dict[str, WorkerProcess] = {}
    results: dict[str, dict] = {}
    failed: list[dict] = []
    peaks: list[dict] = []
    try:
        for c in configs:
            if c.worker_backend == "ort" and c.precision not in export.precisions:
                failed.append(
                    {
                        "label": c.label,
                        "skipped": True,
                        "error": f"no {c.precision} graphs in the "
                        f"export ({'; '.join(export.notes) or 'not exported'})",
                    }
                )
                continue
            w = WorkerProcess(c.label, logs / f"{c.label.replace(' ', '_')}.log")
            try:
                setup = w.call({"op": "setup", "config": worker_config(c, export, recording, args)})
            except WorkerError as e:
                failed.append({"label": c.label, "error": str(e)})
                w.close()
                continue
            log(f"  set up {c.label} in {setup['setup_s']:.1f} s")
            workers[c.label] = w
            results[c.label] = {"config": c, "setup": setup, "repeats": []}
        interleave(
            workers,
            args.repeats,
            lambda label: {"op": "repeat"},
            lambda label, r, doc: results[label]["repeats"].append(doc),
            lambda label, e: failed.append({"label": label, "error": str(e)}),
            args.pause,
            log,
        )
        for label, w in workers.items():
            try:
                peaks.append(w.call({"op": "peak"}))
            except WorkerError as e:
                log(f"  peak of {label} failed: {e}")
    finally:
        for w in workers.values():
            w.close()
    bad = {f["label"] for f in failed}
    return {k: v for k, v in results.items() if k not in bad and v["repeats"]}, peaks, failed


def merge_peaks(peaks: list[dict]) -> list[dict]:
    """The best measurement per (engine, precision, device)."""
    best: dict[tuple, dict] = {}
    for p in peaks:
        key = (p["engine"], p["precision"], p["device"])
        if key not in best or p["gflops"] > best[key]["gflops"]:
            best[key] = {k: p[k] for k in ("engine", "precision", "device", "gflops", "n", "by_size")}
    return list(best.values())


def peak_for(c: matrix.BenchConfig, peaks: list[dict]) -> float | None:
    engine = "onnxruntime" if c.worker_backend == "ort" else "torch"
    want = (
        {"fp32": "float32", "bf16": "bfloat16", "fp16": "float16"}[c.precision]
        if engine == "torch"
        else c.precision
    )
    if engine == "onnxruntime" and c.device == "cuda":  # the GPU's peak, measured by torch on the same device
        engine, want = "torch", {"fp32": "float32", "fp16": "float16"}[c.precision]
    return next(
        (
            p["gflops"]
            for p in peaks
            if (p["engine"], p["precision"], p["device"]) == (engine, want, c.device)
        ),
        None,
    )


def make_row(res: dict, export: prepare.ExportInfo, costs: dict, peaks: list[dict]) -> dict:
    c: matrix.BenchConfig = res["config"]
    agg = aggregate(res["repeats"])
    peak = peak_for(c, peaks)
    graph_prec = c.precision if c.worker_backend == "ort" else "fp32"
    frames_run = sum(r["frames_run"] for r in res["repeats"])
    return {
        **c.to_dict(),
        "export_mode": export.mode,
        "describe": res["setup"]["describe"],
        "pid": res["setup"]["pid"],
        "torch_loaded": any(r["torch_loaded"] for r in res["repeats"]),
        "repeat_windows": [[r["started"], r["ended"]] for r in res["repeats"]],
        "load_average_1min": [r["load_average"] for r in res["repeats"]],
        "setup_s": res["setup"]["setup_s"],
        "peak_rss_mb": max(r["rss_mb"] for r in res["repeats"]),
        "frames_measured": agg.pop("frames_measured"),
        "repeats": len(res["repeats"]),
        "frames_failed": frames_run - sum(r["frames_ok"] for r in res["repeats"]),
        "frame_issues": sorted({x for r in res["repeats"] for x in r["reasons"]})[:5],
        "peak_gflops": peak if peak else float("nan"),
        **agg,
        "limit": limit(agg["stages"], costs.get(graph_prec, {}), peak),
        **(
            {"cuda_peak_mb": max(r.get("cuda_peak_mb", 0) for r in res["repeats"])}
            if c.device == "cuda"
            else {}
        ),
    }


# --- main -----------------------------------------------------------------------------------------------


def _scaling(args, cache: Path, recording: Path, exports: dict, logs: Path, log) -> dict:
    v = args.scaling_variant
    from sparc.runtime.manifest import Manifest

    base = exports.get(v) or prepare_exports(args, cache, recording, [v], log)[v]
    cfg = Manifest.load(base.export_dir).config
    points = scaling.plan(
        cache, base.checkpoint, base, cfg, args.points, args.queries, args.query_sweep_points, log
    )
    return scaling.run(points, args.scaling_rounds, logs, v, log)


def run(args, argv: Sequence[str]) -> int:
    start = time.perf_counter()
    load_before = meta.load_average()
    out = Path(args.out)
    cache = Path(args.cache) if args.cache else out / "cache"
    logs = out / "logs"
    out.mkdir(parents=True, exist_ok=True)
    cache.mkdir(parents=True, exist_ok=True)

    def log(msg: str) -> None:
        print(msg, flush=True)

    if load_before and load_before[0] > 1.5:
        log(f"warning: load average {load_before} (other work on the machine makes timings noisy)")
    gpu = check_device(args.device, args.backends)
    configs = matrix.build_matrix(
        args.variants, args.backends, args.precisions, args.schedules, args.device, args.full_matrix
    )
    recording = prepare.ensure_recording(cache, scenes=1, frames=max(args.frames, 3), log=log)
    exports = prepare_exports(args, cache, recording, args.variants, log)
    rows, failed, peaks_all = [], [], []
    for v in args.variants:
        log(f"{v}: {len([c for c in configs if c.variant == v])} configurations x {args.repeats} repeats")
        results, peaks, fails = run_variant(
            [c for c in configs if c.variant == v], exports[v], recording, args, logs, log
        )
        peaks_all += peaks
        failed += fails
        costs = graph_costs(cache, exports[v])
        rows += [(results[c.label], exports[v], costs) for c in configs if c.label in results]
    peaks = merge_peaks(peaks_all)
    rows = [make_row(res, e, costs, peaks) for res, e, costs in rows]
    doc = {
        "schema": report.SCHEMA_ID,
        "meta": meta.metadata_doc(list(argv), load_before),
        "settings": {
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
            "recording": f"generated (sparc.synth, seed 0), split {SPLIT}",
            "reduced": args.reduced,
            "overrides": args.overrides,
        },
        "peaks": peaks,
        "gpu": gpu,
        "exports": {
            v: {
                "export_dir": str(e.export_dir),
                "mode": e.mode,
                "precisions": list(e.precisions),
                "notes": list(e.notes),
                "checkpoint": str(e.checkpoint),
            }
            for v, e in exports.items()
        },
        "rows": rows,
        "failed": failed,
        "ratios": report.ratios(rows),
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
    problems = report.check_schema(doc)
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
    for name in ("frames", "repeats"):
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
