"""sparc-bench's measurement: one worker process per timed configuration, repeats interleaved across
them, then the untimed accuracy pass and the matmul peaks of each worker; `measure` scores every variant
and turns each configuration's repeats into its results row (rows.py)."""

from __future__ import annotations

from pathlib import Path

from sparc.benchmarks import accuracy, ladder, matrix, prepare
from sparc.benchmarks.coordinator import WorkerError, WorkerProcess, interleave
from sparc.benchmarks.inputs import graph_costs
from sparc.benchmarks.rows import make_row, merge_peaks

SPLIT, VERSION = "synthetic_val", "v1.0-mini"  # the generated recording's split and table folder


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
        "version": VERSION,
        "split": SPLIT,
        "frames": args.frames,
        "warmup": args.warmup,
        "track": args.track,
        "compile_backend": args.compile_backend,
    }


def not_timed(c: matrix.BenchConfig, v: ladder.Verdict) -> dict:
    """The "failed" entry of a rung the benchmark does not time (failed validation, not exported)."""
    return {"label": c.label, "skipped": True, "validation": v.status, "error": v.detail, **c.to_dict()}


def setup_failure(c: matrix.BenchConfig, e: WorkerError) -> dict:
    """The "failed" entry of a configuration whose worker setup failed: a stage torch.compile could not
    compile is a finding (listed with torch's reason, "skipped"), anything else a crash."""
    if e.error_type == "CompileFailed":
        return {
            "label": c.label,
            "skipped": True,
            "validation": ladder.COMPILE_FAILED,
            "error": str(e),
            **c.to_dict(),
        }
    return {"label": c.label, "error": str(e)}


def start_workers(
    configs: list[matrix.BenchConfig], export: prepare.ExportInfo, recording: Path, args, logs: Path, log
) -> tuple[dict[str, WorkerProcess], dict[str, dict], list[dict]]:
    """One set-up worker per timed configuration: (workers, {label: {"config", "verdict", "setup",
    "repeats"}}, failures); rungs the export's validation rules out are failures marked "skipped"."""
    workers: dict[str, WorkerProcess] = {}
    results: dict[str, dict] = {}
    failed: list[dict] = []
    for c in configs:
        v = ladder.verdict(c, export)
        if not v.timed:
            failed.append(not_timed(c, v))
            log(f"  not timed {c.label}: {v.status} ({v.detail[:120]})")
            continue
        w = WorkerProcess(c.label, logs / f"{c.label.replace(' ', '_')}.log")
        try:
            setup = w.call({"op": "setup", "config": worker_config(c, export, recording, args)})
        except WorkerError as e:
            failed.append(setup_failure(c, e))
            log(f"  setup of {c.label} failed: {str(e)[:200]}")
            w.close()
            continue
        log(f"  set up {c.label} in {setup['setup_s']:.1f} s")
        workers[c.label] = w
        results[c.label] = {"config": c, "verdict": v, "setup": setup, "repeats": []}
    return workers, results, failed


def accuracy_pass(workers: dict[str, WorkerProcess], out: Path, track: bool, log) -> tuple[dict, list[dict]]:
    """Each worker runs the whole recording untimed and writes its submissions under out/detections/:
    ({label: {"results", "tracks", "frames"}}, failures)."""
    files, failed = {}, []
    for label, w in workers.items():
        name = label.replace(" ", "_")
        cmd = {"op": "accuracy", "results": str(out / "detections" / f"{name}.json")}
        cmd["tracks"] = str(out / "detections" / f"{name}.tracks.json") if track else None
        try:
            files[label] = w.call(cmd)
        except WorkerError as e:
            failed.append({"label": label, "error": f"accuracy pass: {e}"})
            continue
        log(f"  accuracy pass {label}: {files[label]['frames']} frames in {files[label]['seconds']:.1f} s")
    return files, failed


def run_variant(
    configs: list[matrix.BenchConfig], export: prepare.ExportInfo, recording: Path, args, logs: Path, log
) -> tuple[dict[str, dict], list[dict], list[dict], dict]:
    """Sets up one worker per timed configuration, interleaves the repeats, runs the accuracy pass and
    measures each worker's peaks. Returns ({label: {"config", "verdict", "setup", "repeats"}}, peaks,
    failures, {label: accuracy files}); a rung the export lacks or that failed validation is a failure
    marked "skipped": true, with its "validation" status."""
    peaks: list[dict] = []
    files: dict = {}
    workers, results, failed = start_workers(configs, export, recording, args, logs, log)
    try:
        interleave(
            workers,
            args.repeats,
            lambda label: {"op": "repeat"},
            lambda label, r, doc: results[label]["repeats"].append(doc),
            lambda label, e: failed.append({"label": label, "error": str(e)}),
            args.pause,
            log,
        )
        broken = {f["label"] for f in failed}
        alive = {k: w for k, w in workers.items() if k not in broken}
        if args.accuracy:
            files, fails = accuracy_pass(alive, Path(args.out), args.track, log)
            failed += fails
        for label, w in alive.items():  # each peak once: a worker skips what an earlier one measured
            have = [[p["engine"], p["precision"], p["device"], p["op"]] for p in peaks]
            try:
                peaks += w.call({"op": "peak", "have": have})["peaks"]
            except WorkerError as e:
                log(f"  peak of {label} failed: {e}")
    finally:
        for w in workers.values():
            w.close()
    bad = {f["label"] for f in failed}
    return {k: v for k, v in results.items() if k not in bad and v["repeats"]}, peaks, failed, files


def measure(args, configs, exports, recording: Path, cache: Path, logs: Path, log) -> tuple:
    """Every variant's configurations measured and scored: (rows, failed, peaks, the doc's "accuracy")."""
    pending, failed, peaks_all, files = [], [], [], {}
    for v in args.variants:
        mine = [c for c in configs if c.variant == v]
        log(f"{v}: {len(mine)} configurations x {args.repeats} repeats")
        results, peaks, fails, acc_files = run_variant(mine, exports[v], recording, args, logs, log)
        peaks_all += peaks
        failed += fails
        files.update(acc_files)
        costs = graph_costs(cache, exports[v])
        pending += [(results[c.label], exports[v], costs) for c in mine if c.label in results]
    scores, section = {}, None
    if args.accuracy:
        settings = accuracy.AccuracySettings(
            recording, VERSION, SPLIT, args.track, Path(args.out) / "detections"
        )
        scores, section = accuracy.score(files, settings, log)
    peaks = merge_peaks(peaks_all)
    rows = [make_row(res, e, costs, peaks, scores.get(res["config"].label)) for res, e, costs in pending]
    return rows, failed, peaks, section
