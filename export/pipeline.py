"""The whole export: checkpoint -> graphs (FP32, FP16, INT8) -> validation -> manifest; FP32 all or nothing.

Radar shape buckets (sparc.export.buckets): the radar encoder and decoder also at a few smaller radar
slot counts (FP32 and FP16), validated against the full-size graphs on the same radar points.

Everything is written into a temporary sibling of the export directory and renamed into place only
when the FP32 graphs passed the checks and the validation; a failed export leaves nothing that looks
complete (the manifest is the last file written, and only into the temporary folder). A reduced
precision (rung) that fails does not cost the others: its graphs are removed, the manifest's
`failed_precisions` holds its reason, and the exit code is EXIT_PARTIAL.

The steps: build.py (the graphs), parity.py (torch against ONNX Runtime, the radar buckets),
record.py (the manifest), publish.py (the temporary folder into place); the accuracy gate is
sparc.export.accuracy.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import torch

from sparc.export import buckets as radar_buckets
from sparc.export.build import (
    bucket_files,
    export_buckets,
    export_fp16,
    export_fp32,
    export_int8,
)
from sparc.export.cases import cases_from_chain
from sparc.export.chains import run_chain
from sparc.export.check_data import write_check_data
from sparc.export.checks import ort_records
from sparc.export.errors import ExportError
from sparc.export.frames import recording_frames
from sparc.export.options import REPORT_NAME, ExportOptions, detail_logger, log_line
from sparc.export.parity import validate, validate_bucket_graphs
from sparc.export.publish import EXIT_FAILED, EXIT_OK, EXIT_PARTIAL, check_replaceable, discard, publish
from sparc.export.qat import read_qat_meta
from sparc.export.record import custom_ops_record, write_export_manifest
from sparc.export.saved_graphs import SavedGraphs
from sparc.export.summary import failure_reason, format_outcome
from sparc.reference import TorchReference
from sparc.runtime.engine.backends.ort import ORT_KEY
from sparc.runtime.procstats import peak_rss_mb, release_free_heap
from sparc.spec import GRAPH_NAMES

# ExportOptions and REPORT_NAME are the export's settings and report file, importable from here too.
__all__ = ["EXIT_FAILED", "EXIT_OK", "EXIT_PARTIAL", "REPORT_NAME", "ExportOptions", "load", "run"]


def load(opts: ExportOptions, log: Callable[[str], None] = log_line):
    """The checkpoint's model (eval, FP32), with --max-radar-points applied."""

    from sparc.checkpoint import load_model
    from sparc.model import build_model

    model = load_model(opts.checkpoint, expect_variant=opts.variant)
    if opts.max_radar_points and opts.max_radar_points != model.cfg.max_radar_points:
        state = model.state_dict()
        model = build_model(model.cfg.replace(max_radar_points=opts.max_radar_points))
        model.load_state_dict(state)
    log(
        f"checkpoint {opts.checkpoint}: variant {model.cfg.name}, "
        f"{sum(p.numel() for p in model.parameters()) / 1e6:.1f} M parameters, P={model.cfg.max_radar_points}"
    )
    return model.eval()


def run(opts: ExportOptions, log=log_line) -> int:
    """The export; returns the process exit code (EXIT_OK, EXIT_FAILED: FP32 failed, nothing published;
    EXIT_PARTIAL: a reduced precision failed, the others published)."""
    with torch.no_grad():  # scoped: an in-process export must not switch autograd off for its caller
        return _run(opts, log)


def _run(opts: ExportOptions, log=log_line) -> int:
    out = Path(opts.out_dir)
    if out.exists() and not opts.force:
        raise ExportError(f"{out} exists; pass --force to replace it")
    if out.exists() or out.is_symlink():
        check_replaceable(out)
    start = time.perf_counter()
    model = load(opts, log)
    tmp = out.parent / f".{out.name}.partial-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        failed = _export_into(model, opts, tmp, start, log)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    published = [p for p in opts.precisions if p not in failed]
    log(format_outcome([] if "fp32" in failed else published, failed))
    if "fp32" in failed:
        discard(tmp, out, opts.keep_failed, log)
        return EXIT_FAILED
    publish(tmp, out)
    log(f"export written to {out} in {time.perf_counter() - start:.1f} s, peak RSS {peak_rss_mb():.0f} MB")
    return EXIT_PARTIAL if failed else EXIT_OK


def _export_into(model, opts: ExportOptions, tmp: Path, start: float, log) -> dict[str, str]:
    """The export into `tmp`; returns {precision: why} of the rungs that failed (fp32 among them: the
    export fails; otherwise the failed rungs' graphs are removed and the manifest says why)."""
    cfg = model.cfg
    # the graphs as written: each pass reads what it needs (saved_graphs), none stays in memory
    models32 = SavedGraphs({g: tmp / "fp32" / f"{g}.onnx" for g in export_fp32(model, opts, tmp, log)})
    buckets32 = {
        p: SavedGraphs({g: tmp / radar_buckets.bucket_file("fp32", p, g) for g in graphs})
        for p, graphs in export_buckets(model, opts, tmp, log).items()
    }
    frames, desc = recording_frames(cfg, opts.validate_data, opts.frames, opts.validate_version)
    release_free_heap()  # the tracing's and the checker's freed copies of the graphs
    chain32 = run_chain(TorchReference(model).run_graph, cfg, "fp32", frames)
    release_free_heap()  # torch's freed activations (glibc keeps freed heap pages resident)
    fp16 = {"kept": [], "decisions": {}}
    if "fp16" in opts.precisions:
        fp16 = export_fp16(
            models32, cfg, cases_from_chain(cfg, chain32, frames), tmp, log, detail_logger(opts, log)
        )
        if buckets32:
            opts.buckets["fp16"] = bucket_files(
                "fp16", radar_buckets.fp16_buckets(cfg, models32, buckets32, fp16["kept"], tmp, log)
            )
    release_free_heap()  # the FP16 trials' sessions and candidate graphs
    if "int8" in opts.precisions:
        opts.int8 = _int8(model, models32, opts, cases_from_chain(cfg, chain32, frames), tmp, log)
    custom_ops = custom_ops_record({"fp32": models32}) if opts.ops_mode == "custom" else []
    release_free_heap()
    report = validate(model, opts, tmp, frames, desc, chain32, log)
    failed = {p: failure_reason(report, p) for p in opts.precisions if not report.precision_passed(p)}
    bucket_checks = []
    if "fp32" not in failed:  # the failed rungs go first: their buckets are not validated
        _drop_failed(opts, tmp, failed)
        bucket_checks = validate_bucket_graphs(cfg, opts, tmp, frames, desc, chain32, log)
    for item in radar_buckets.failed_buckets(opts.bucket_validation):  # "<precision> radar bucket <n>"
        prec = item.split()[0]
        failed[prec] = "; ".join(
            r for r in (failed.get(prec), f"{item} differs from the full-size graphs") if r
        )
    (tmp / REPORT_NAME).write_text("\n".join(opts.details) + "\n", encoding="utf-8")
    for c in report.checks + bucket_checks:  # what failed, even without --verbose
        if c.gating and not c.passed and not opts.verbose:
            log(f"  failed: {c.precision} {c.graph} {c.output} [{c.source}]: {c.worst}")
    if "fp32" in failed:
        return failed
    _drop_failed(opts, tmp, failed)
    backends = _backend_records(cfg, opts, tmp, frames, chain32, report, failed, log)
    if "fp32" in opts.precisions:  # the frame the OpenVINO backend checks each graph on at load
        opts.check_data = write_check_data(cfg, chain32, frames, tmp)
    write_export_manifest(model, opts, tmp, custom_ops, fp16, report, start, backends, failed=failed)
    if opts.accuracy and opts.validate_data is not None:
        acc = _accuracy(opts, tmp, log, [p for p in opts.precisions if p not in failed])
        for r in acc.failed:  # an ONNX Runtime precision outside the accuracy gate
            failed[r["precision"]] = (
                f"accuracy: NDS {r['NDS']:.4f}, d {r['dNDS']:+.4f} (max {r['tolerance']:g}): {r['why']}"
            )
        if "fp32" in failed:
            (tmp / "manifest.json").unlink(missing_ok=True)
            return failed
        _drop_failed(opts, tmp, failed)
        if not acc.skipped:  # the manifest again, now with its accuracy section
            write_export_manifest(
                model, opts, tmp, custom_ops, fp16, report, start, backends, acc.to_dict(), failed=failed
            )
    return failed


def _int8(model, models32, opts: ExportOptions, cases, tmp: Path, log) -> dict:
    """The INT8 graphs, calibrated on a calibration set streamed from a temporary folder (removed after)."""
    import tempfile

    from sparc.export.calibration import build_calibration_set

    data = opts.calibration_data
    with tempfile.TemporaryDirectory(prefix="sparc-calibration-") as folder:
        calib = build_calibration_set(model, data, opts.calibration_frames, Path(folder), log)
        if data is not None and opts.validate_data is not None and _same_path(data, opts.validate_data):
            calib.description += "; also the accuracy gate's frames (--validate-data): not held out"
            log(f"int8 calibration: {calib.description}")
        detail = detail_logger(opts, log)
        qat = read_qat_meta(opts.checkpoint)
        methods = opts.calibration_methods
        return export_int8(models32, model.cfg, cases, calib, tmp, log, detail, methods, qat)


def _same_path(a, b) -> bool:
    return Path(a).resolve() == Path(b).resolve()


def _int8_camera_only(int8: dict) -> bool:
    """Whether the INT8 pass put INT8 nodes in the camera backbone only (the tighter NDS tolerance)."""
    chosen = {g: any(d.get("decision") == "int8" for d in ds) for g, ds in int8.get("decisions", {}).items()}
    return chosen.get(GRAPH_NAMES[0], False) and not any(v for g, v in chosen.items() if g != GRAPH_NAMES[0])


def _drop_failed(opts: ExportOptions, tmp: Path, failed: dict[str, str]) -> None:
    """Removes the graphs (and radar buckets) of the reduced precisions that failed: never published."""
    for prec in failed:
        if prec != "fp32":
            shutil.rmtree(tmp / prec, ignore_errors=True)
            opts.buckets.pop(prec, None)


def _backend_records(cfg, opts: ExportOptions, tmp: Path, frames, chain32, report, failed, log) -> dict:
    """{backend: {graph: {precision: verdict}}} for the manifest: ONNX Runtime's from the validation
    report, OpenVINO's (each graph on the torch FP32 inputs) when --backends asks for it."""
    backends = {ORT_KEY: ort_records(report)}
    if "openvino" in opts.backends and "fp32" in opts.precisions:
        from sparc.export.openvino import validate_openvino

        log("openvino validation: each graph on the torch fp32 inputs of that graph (fp32, bf16, int8)")
        paths = {g: str(tmp / "fp32" / f"{g}.onnx") for g in GRAPH_NAMES}
        int8 = opts.int8 and "int8" not in failed
        int8_paths = {g: str(tmp / "int8" / f"{g}.onnx") for g in GRAPH_NAMES} if int8 else None
        backends["openvino"] = validate_openvino(cfg, paths, frames, chain32, log, int8_paths=int8_paths)
    return backends


def _accuracy(opts: ExportOptions, tmp: Path, log, precisions: list[str] | None = None):
    """The accuracy gate of `precisions` (default: every requested one) over the provisional export in
    `tmp`; its tables go to stdout and the report."""
    from sparc.export.accuracy import (
        INT8_CAMERA_TOLERANCE,
        format_accuracy,
        format_accuracy_details,
        run_accuracy,
    )
    from sparc.export.frames import find_version

    version = opts.validate_version or find_version(opts.validate_data)
    acc = run_accuracy(
        tmp,
        opts.checkpoint,
        opts.validate_data,
        version,
        precisions or opts.precisions,
        opts.backends,
        split=opts.accuracy_split,
        max_frames=opts.accuracy_frames,
        log=log,
        tolerances={"int8": INT8_CAMERA_TOLERANCE} if _int8_camera_only(opts.int8) else None,
    )
    log(format_accuracy(acc))
    opts.details.append(format_accuracy_details(acc))
    (tmp / REPORT_NAME).write_text("\n".join(opts.details) + "\n", encoding="utf-8")
    if not acc.skipped:
        opts.timings["accuracy"] = round(acc.seconds, 1)
    return acc
