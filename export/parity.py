"""The export's parity step: torch against ONNX Runtime per precision (the same-input FP32 run, every
precision's chain, the torch FP16 autocast chain for information), one summary table per precision on
the console and every output row in the report file; then each radar bucket against its precision's
full-size graphs."""

from __future__ import annotations

from pathlib import Path

import torch

from sparc.export import buckets as radar_buckets
from sparc.export.chains import ort_runner, run_chain, run_isolated
from sparc.export.checks import ORT_SOURCE, Report
from sparc.export.options import REPORT_NAME, ExportOptions, detail_logger, log_line
from sparc.export.summary import format_checks, format_detection, format_summary, format_verdict
from sparc.export.validate import compare_chains, detection_match
from sparc.reference import TorchReference
from sparc.runtime.procstats import release_free_heap
from sparc.spec import GRAPH_NAMES


def validate(model, opts: ExportOptions, tmp: Path, frames, desc: str, chain32, log=log_line) -> Report:
    """torch vs ONNX Runtime per precision; prints one summary table per precision, and every output row
    to the report file (and with --verbose to the console)."""
    cfg = model.cfg
    report = Report(frames=desc)
    detail = detail_logger(opts, log)
    log(f"validation: {len(frames)} consecutive frames of {desc}; memory carried over by each backend")
    for prec in opts.precisions:
        _validate_ort(cfg, prec, tmp, frames, chain32, report)
        release_free_heap()  # the precision's sessions and their runs, ended
        if prec == "fp16":
            half = run_chain(TorchReference(model, dtype=torch.float16).run_graph, cfg, "fp32", frames)
            src = "torch fp16 autocast chain vs torch fp32 chain"
            report.checks += compare_chains(cfg, chain32, half, prec, src, gating=False)
            report.detection.append(detection_match(cfg, chain32, half, src, gating=False, precision=prec))
            del half
            release_free_heap()  # torch's freed activations
    detail(format_checks(report.checks))
    for d in report.detection:
        detail(format_detection(d))
    fp16_note = (
        "note: onnxruntime CPU runs FP16 nodes in FP32 (inserted casts): its fp16 numbers show FP16 "
        "storage rounding between nodes; torch fp16 autocast shows FP16 arithmetic (conv/matmul/linear "
        "in half precision, no FP32 geometry)."
    )
    if "fp16" in opts.precisions:
        detail(fp16_note)
    for prec in opts.precisions:
        log(format_summary(report, prec, REPORT_NAME))
    if "fp16" in opts.precisions and not opts.verbose:
        log(fp16_note)
    log(format_verdict(report, opts.precisions))
    return report


def _validate_ort(cfg, prec: str, tmp: Path, frames, chain32, report: Report) -> None:
    """One precision's ONNX Runtime rows into `report`: same inputs (FP32) and the chain against torch FP32.
    Its sessions end with this call, before the next precision's (or torch's) runs need the memory."""
    times: dict[str, list[float]] = {}
    paths = {g: tmp / prec / f"{g}.onnx" for g in GRAPH_NAMES}
    runner = ort_runner(paths, timings=times, one_at_a_time=True)
    if prec == "fp32":
        same = run_isolated(runner, cfg, prec, frames, chain32)
        report.checks += compare_chains(
            cfg, chain32, same, prec, f"{ORT_SOURCE} fp32 vs torch fp32, same inputs"
        )
    times.clear()  # the chain's calls time the graphs (backend_validation.ort)
    chain = run_chain(runner, cfg, prec, frames)
    report.timings[prec] = times
    judge = "fp32-chain" if prec == "fp32" else prec
    src = f"{ORT_SOURCE} {prec} chain vs torch fp32 chain"
    # a reduced precision is judged by its chain's detections; its tensors are diagnostics
    report.checks += compare_chains(cfg, chain32, chain, prec, src, judge=judge, tensor_gating=prec == "fp32")
    report.detection.append(detection_match(cfg, chain32, chain, src, precision=prec))


def validate_bucket_graphs(cfg, opts: ExportOptions, tmp: Path, frames, desc, chain32, log=log_line) -> list:
    """Every radar bucket against its precision's full-size graphs; one line per bucket, every row to
    the report file; the record goes to opts.bucket_validation. Returns the (gating) checks."""
    sizes = {p: tuple(sorted(b)) for p, b in opts.buckets.items() if b}
    if not sizes:
        return []
    log("radar buckets: each against the full-size graphs on the same radar points (same-input tolerances)")
    opts.bucket_validation, checks = radar_buckets.validate_buckets(
        cfg, tmp, sizes, frames, desc, chain32, log
    )
    detail_logger(opts, log)(format_checks(checks))
    failed = radar_buckets.failed_buckets(opts.bucket_validation)
    if failed:  # the verdict line's form (sparc.benchmarks.prepare reads the failed precisions from it)
        log("VALIDATION FAILED: radar bucket graphs differ from the full-size graphs: " + ", ".join(failed))
    return checks
