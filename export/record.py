"""The export's manifest: the graph files, the checkpoint, the validation record, the backends' verdicts
and times with the CPU they were measured on, `--precision best`'s choice per graph on that CPU, the
custom ops the graphs use and the versions of the tools that built them."""

from __future__ import annotations

import json
import platform
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import onnx

from sparc.atomic import atomic_write
from sparc.export import ops as sparc_onnx
from sparc.export.checks import Report
from sparc.runtime.engine.backends.choice import OPENVINO, ORT, best_plan
from sparc.runtime.engine.backends.openvino_check import cpu_id
from sparc.runtime.engine.manifest import MANIFEST_NAME, Manifest
from sparc.runtime.engine.manifest_write import write_manifest
from sparc.runtime.procstats import peak_rss_mb
from sparc.spec import GRAPH_NAMES


def tool_versions() -> dict[str, str]:
    """The versions of the tools that built the export (the manifest's `tools`)."""
    import onnxruntime
    import onnxscript
    import torch

    return {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "onnx": onnx.__version__,
        "onnxruntime": onnxruntime.__version__,
        "onnxscript": onnxscript.__version__,
        "numpy": np.__version__,
        "sparc": __import__("sparc").__version__,
    }


def custom_ops_record(models: dict[str, dict[str, onnx.ModelProto]]) -> list[dict]:
    """The sparc custom ops the graphs use ({precision: {graph: model}}), for the manifest's `custom_ops`."""
    uses: dict[str, set] = {}
    for _prec, graphs in models.items():
        for graph, m in graphs.items():
            for op in sparc_onnx.used_ops(m):
                uses.setdefault(op, set()).add(graph)
    return [
        {
            "domain": sparc_onnx.DOMAIN,
            "name": op,
            "version": sparc_onnx.DOMAIN_VERSION,
            "graphs": sorted(g),
            "fallback": "model-local function (standard ONNX), inlined by the runtime "
            "when no kernel is registered",
        }
        for op, g in uses.items()
    ]


def write_export_manifest(
    model,
    opts,
    tmp: Path,
    custom_ops: list[dict],
    fp16,
    report: Report,
    start: float,
    backends: dict | None = None,
    accuracy: dict | None = None,
    failed: dict[str, str] | None = None,
) -> None:
    """The export's manifest.json in `tmp`: its graph files, checkpoint, validation record (the report,
    the FP16/INT8 decisions, radar buckets, times and peak RSS), backend verdicts and accuracy.
    failed: {precision: why} of the requested reduced precisions that failed (not in the manifest's
    precisions; recorded as its `failed_precisions`)."""
    from sparc.checkpoint import checkpoint_sha256

    failed = failed or {}
    published = [p for p in opts.precisions if p not in failed]
    files = {p: {g: f"{p}/{g}.onnx" for g in GRAPH_NAMES} for p in published}
    if "fp32" not in opts.precisions:
        shutil.rmtree(tmp / "fp32", ignore_errors=True)
    kept = {"fp16": [{k: v for k, v in d.items()} for d in fp16["kept"]]} if "fp16" in published else {}
    validation = report.to_dict()
    validation["fp16_decisions"] = fp16["decisions"]
    if opts.bucket_validation:
        validation["radar_buckets"] = opts.bucket_validation
    if opts.int8 and "int8" in published:
        kept["int8"] = opts.int8["kept"]
        validation["int8_decisions"] = opts.int8["decisions"]
        validation["int8_calibration"] = {
            "frames": opts.int8.get("calibration", ""),
            "scheme": opts.int8.get("scheme", {}),
        }
    validation["export"] = {
        "seconds": round(time.perf_counter() - start, 1),
        "graph_seconds": opts.timings,
        "peak_rss_mb": round(peak_rss_mb()),
        "command": " ".join(sys.argv),
    }
    write_manifest(
        tmp,
        cfg=model.cfg,
        graph_files=files,
        checkpoint_path=str(Path(opts.checkpoint).resolve()),
        checkpoint_sha256=checkpoint_sha256(opts.checkpoint),
        opset=opts.opset,
        ops_mode=opts.ops_mode,
        custom_ops=custom_ops,
        kept_fp32=kept,
        validation=validation,
        backend_validation=backends,
        tools=tool_versions(),
        accuracy=accuracy,
        radar_buckets={p: b for p, b in opts.buckets.items() if p in published},
        check_data=opts.check_data,
        failed_precisions=failed,
        export_cpu=cpu_id(),
    )
    record_best(tmp)


def best_choice(manifest: Manifest) -> dict[str, dict]:
    """{graph: choice} of `--precision best` on the export's CPU: the fastest passing (runner, precision)
    of every backend validated (`choice.best_plan` on the recorded times, the runtime's own rule)."""
    runners = (OPENVINO, ORT) if manifest.backend_validation(OPENVINO) else (ORT,)
    return {g: step for g, step in best_plan(manifest, runners).items() if step is not None}


def record_best(export_dir: Path) -> None:
    """Adds `best` (`best_choice`) to the manifest in `export_dir`, beside its times and export_cpu."""
    manifest = Manifest.load(export_dir)
    data = dict(manifest.data)
    created = data.pop("created")
    data.update(best=best_choice(manifest), created=created)
    atomic_write(Path(export_dir) / MANIFEST_NAME, json.dumps(data, indent=2, sort_keys=False) + "\n")
