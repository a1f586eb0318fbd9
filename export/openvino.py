"""OpenVINO validation of the FP32 graphs, per graph and OpenVINO precision (f32, bf16).

bf16 is the bf16 hint for the camera backbone, and the weight GEMMs alone in bf16 for the radar encoder
and the decoder, whose geometry stays f32 (`runtime.engine.backends.openvino_precision`).

Each graph runs on the torch FP32 chain's inputs of that graph (`run_isolated`) and is judged with
the export's own metrics and tolerances (`compare_chains`): fp32 against the "fp32" set, bf16 against
the reduced-precision ("fp16") set. The per-(graph, precision) verdict, the worst output and the
median time per call go into the manifest (`backend_validation.openvino`), where `--precision best`
reads them. A failure does not fail the export: the runtime runs that graph elsewhere and says so.

On a CPU without native bf16 (`native_bf16`: no AVX512-BF16 or AMX) OpenVINO computes the bf16 hint in
f32, so a bf16 run there would only repeat the f32 one: bf16 is recorded as not validated ("passed":
None, the reason in "worst"), never as a pass, and `best` does not pick it from this export.
"""

from __future__ import annotations

import numpy as np

from sparc.export.validate import compare_chains, run_isolated
from sparc.runtime.engine.backends import base
from sparc.spec import GRAPH_NAMES

JUDGE = {"fp32": "fp32", "bf16": "fp16", "int8": "int8"}  # TOLERANCES set per OpenVINO precision
EMULATED_BF16 = (
    "this CPU has no native bf16 (AVX512-BF16 or AMX), so OpenVINO computes the bf16 hint in f32 and a "
    "bf16 check would only repeat the f32 one; export on such a CPU to validate bf16"
)


def bf16_unchecked() -> str | None:
    """Why OpenVINO bf16 cannot be validated on this CPU (EMULATED_BF16), or None where it can."""
    return None if base.native_bf16() else EMULATED_BF16


def not_validated(why: str, tolerance: str) -> dict:
    """The record of a (graph, precision) the export did not check: never a candidate for `best`."""
    return {
        "passed": None,
        "ms": None,
        "worst": f"not validated: {why}",
        "tolerance": tolerance,
        "checks": [],
    }


def validate_openvino(
    cfg, paths: dict[str, str], frames, chain32, log=print, threads: int = 2, int8_paths=None
) -> dict:
    """{graph: {precision: {"passed", "ms", "worst", "checks"}}} for OpenVINO f32 and bf16 (the fp32
    graphs `paths`) and int8 (the QDQ graphs `int8_paths`, when exported)."""
    from sparc.runtime.engine.backends.openvino import OV_PRECISIONS, validation_runner

    records: dict[str, dict] = {g: {} for g in GRAPH_NAMES}
    for prec in OV_PRECISIONS:
        if prec == "int8" and not int8_paths:
            continue
        if prec == "bf16" and bf16_unchecked():
            log(f"openvino bf16 not validated: {bf16_unchecked()}")
            for g in GRAPH_NAMES:
                records[g][prec] = not_validated(bf16_unchecked(), JUDGE[prec])
            continue
        timings: dict[str, list[float]] = {}
        runner = validation_runner(int8_paths if prec == "int8" else paths, prec, threads, timings)
        runner_outs = run_isolated(runner, cfg, "fp32", frames, chain32)
        src = f"openvino {prec} vs torch fp32, same inputs"
        checks = compare_chains(cfg, chain32, runner_outs, "fp32", src, judge=JUDGE[prec])
        for g in GRAPH_NAMES:
            mine = [c for c in checks if c.graph == g and c.gating]
            bad = [c for c in mine if not c.passed]
            worst = max(mine, key=lambda c: c.score)
            records[g][prec] = {
                "passed": not bad,
                "ms": float(np.median(timings[g][1:] or timings[g])),
                "worst": f"{worst.output}: {worst.worst}",
                "tolerance": JUDGE[prec],
                "checks": [c.to_dict() for c in mine],
            }
            verdict = "pass" if not bad else "FAIL"
            log(
                f"openvino {prec:4s} {g:16s} {verdict}  {records[g][prec]['ms']:8.1f} ms  worst {worst.output}: {worst.worst}"
            )
    return records
