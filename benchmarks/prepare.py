"""Inputs of a benchmark run, built once and cached under the output directory.

- a generated recording (`sparc.synth.make_recording`), keyed by its size and seed;
- seeded random-init checkpoints (`sparc-init`), one per variant;
- exports: either the validated `sparc-export` (the default: the graphs users get; every precision
  of the ladder that passes, with `--backends openvino` when OpenVINO rungs are measured; a precision
  that fails is left out and recorded) or, with `quick=True`, graph-only FP32 exports through the
  export API (`export_graph` + `write_manifest`, no validation, no FP16 pass), which the scaling sweep
  and the tests use;
- sweep exports: the radar encoder and fusion decoder of a variant at another radar slot count or query
  count (the camera graph does not depend on either and is hard-linked from the variant's export).

Every cache entry lives under a key of the sources of every package an export depends on
(`sparc.source_key`: model, exporter, runtime, calib, generator), so a code change rebuilds it,
and every build step runs in a subprocess (torch never enters the process that coordinates timing).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from sparc.benchmarks.errors import BenchmarkError
from sparc.source_key import source_key
from sparc.spec import GRAPH_NAMES

VALIDATED, QUICK = "validated", "quick"


class PrepareError(BenchmarkError, RuntimeError):
    """A recording, checkpoint or export could not be built; the message says what to do."""


@dataclass(frozen=True)
class ExportInfo:
    """A usable export directory, how it was made and the precisions it holds."""

    variant: str
    export_dir: Path
    checkpoint: Path
    mode: str  # VALIDATED or QUICK
    precisions: tuple[str, ...]
    notes: tuple[str, ...] = ()  # e.g. why FP16 is missing
    # graph precision -> why it failed validation (left out of the export; the ladder shows it, untimed)
    failed: dict[str, str] = field(default_factory=dict)
    # what the manifest's validation says per precision and backend (ladder.export_facts)
    facts: dict = field(default_factory=dict)


def load_info(
    variant: str, export_dir: Path, checkpoint: Path, mode: str, notes=(), failed: dict | None = None
) -> ExportInfo:
    """An ExportInfo with the precisions and validation facts read from the export's manifest."""
    from sparc.benchmarks.ladder import export_facts
    from sparc.runtime.engine.manifest import Manifest

    m = Manifest.load(export_dir)
    return ExportInfo(
        variant,
        Path(export_dir),
        Path(checkpoint),
        mode,
        tuple(m.precisions),
        tuple(notes),
        dict(failed or {}),
        export_facts(m),
    )


def _run(cmd: list[str], what: str, log, timeout: float = 3600) -> subprocess.CompletedProcess:
    log(f"  {what}: {' '.join(str(c) for c in cmd)}")
    proc = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout)
    return proc


# Generated recordings the benchmark can run on: the demo's look, or the training data's (sparc-make-recording
# --train: textured ground and objects, exposure, blur and noise, random layouts), on which the precisions'
# accuracy cost is measured on camera-like activations.
RECORDING_STYLES = {
    "flat": {"style": "flat", "layout": "slots"},
    "textured": {"style": "textured", "layout": "random"},
}


def ensure_recording(
    cache: Path, scenes: int, frames: int, seed: int = 0, log=print, style: str = "flat"
) -> Path:
    """DATAROOT of a generated recording (split `synthetic_val`), generated once per size, seed and style
    (a RECORDING_STYLES key)."""
    root = cache / f"recording_s{scenes}_f{frames}_seed{seed}{'' if style == 'flat' else '_' + style}"
    done = root / ".complete"
    if done.is_file():
        return root
    shutil.rmtree(root, ignore_errors=True)
    from sparc.synth import make_recording

    log(f"generating a {style} recording ({scenes} scene(s) x {frames} frames) in {root}")
    make_recording(root, scenes=scenes, frames=frames, seed=seed, **RECORDING_STYLES[style])
    done.write_text("ok\n")
    return root


def ensure_checkpoint(
    cache: Path,
    variant: str,
    overrides: tuple[str, ...] = (),
    reduced: bool = False,
    seed: int = 0,
    log=print,
) -> Path:
    """A seeded random-init checkpoint of `variant` (sparc-init), cached by the model sources."""
    key = source_key((variant, overrides, reduced, seed))
    path = cache / "checkpoints" / f"{variant}{'-reduced' if reduced else ''}-{key}.pt"
    if path.is_file():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "sparc.cli_init", "--variant", variant, "--seed", str(seed), "-o", path]
    cmd += ["--reduced"] if reduced else []
    for o in overrides:
        cmd += ["--set", o]
    proc = _run(cmd, f"checkpoint {variant}", log)
    if proc.returncode != 0:
        raise PrepareError(f"sparc-init for {variant} failed ({proc.returncode}): {proc.stderr[-2000:]}")
    return path


def export_key(precisions: tuple[str, ...], backends: tuple[str, ...], quick: bool) -> str:
    """The cache folder suffix of an export: its mode, graph precisions and validated backends."""
    if quick:
        return QUICK
    return "-".join((VALIDATED, "+".join(precisions), *[b for b in backends if b != "ort"]))


def ensure_export(
    cache: Path,
    variant: str,
    checkpoint: Path,
    recording: Path,
    precisions: tuple[str, ...],
    quick: bool = False,
    log=print,
    backends: tuple[str, ...] = ("ort",),
) -> ExportInfo:
    """The export of `checkpoint` (the `precisions` that validate; `backends`: sparc-export --backends),
    cached by the sources, the checkpoint's bytes, the precisions and the backends.

    Validated mode runs `sparc-export` with every precision; a precision that fails validation is left
    out and the export retried without it (noted, and recorded in ExportInfo.failed). Quick mode exports
    FP32 graphs only, unvalidated."""
    from sparc.runtime.engine.manifest import file_sha256

    mode = QUICK if quick else VALIDATED
    key = source_key((file_sha256(checkpoint), export_key(precisions, backends, quick)), length=12)
    base = cache / "exports" / f"{checkpoint.stem}-{export_key(precisions, backends, quick)}-{key}"
    record = base / "bench_export.json"
    if record.is_file():
        info = json.loads(record.read_text())
        return load_info(variant, base / "export", checkpoint, mode, info["notes"], info.get("failed"))
    shutil.rmtree(base, ignore_errors=True)
    base.mkdir(parents=True)
    failed: dict[str, str] = {}
    if quick:
        graph_export(checkpoint, base / "export", {}, log=log)
        notes = ["quick export: FP32 graphs through the export API, not validated"]
    else:
        notes, failed = _validated_export(checkpoint, base / "export", recording, precisions, backends, log)
    record.write_text(json.dumps({"notes": notes, "failed": failed}, indent=1))
    return load_info(variant, base / "export", checkpoint, mode, notes, failed)


# "VALIDATION FAILED: ...: fp16 camera_backbone, int8 detections" / "ACCURACY GATE FAILED: ort int8 NDS ..."
_TENSOR_FAIL = re.compile(r"VALIDATION FAILED: [^:]*: (.*)$", re.M)
_ACCURACY_FAIL = re.compile(r"ACCURACY GATE FAILED: (.*)$", re.M)


def failed_precisions(stdout: str, precisions: tuple[str, ...]) -> dict[str, str]:
    """{precision: why} from sparc-export's verdict lines (tensor/detection validation, accuracy gate)."""
    out: dict[str, str] = {}
    for m in _TENSOR_FAIL.finditer(stdout):
        for item in m.group(1).split(", "):
            prec, _, what = item.strip().partition(" ")
            if prec in precisions:
                out[prec] = (out.get(prec, "") + f"; {what}").lstrip("; ")
    for m in _ACCURACY_FAIL.finditer(stdout):
        for item in m.group(1).split("; "):
            parts = item.split()
            if len(parts) > 1 and parts[1] in precisions:
                out.setdefault(parts[1], f"accuracy gate: {item}")
    return out


def _export_cmd(checkpoint: Path, out: Path, recording: Path, precs, backends) -> list:
    cmd = [sys.executable, "-m", "sparc.export.cli", checkpoint, "-o", out, "--precision", *precs]
    return cmd + ["--backends", *backends, "--validate-data", recording, "--force"]


def _validated_export(
    checkpoint: Path, out: Path, recording: Path, precisions: tuple[str, ...], backends, log
) -> tuple[list[str], dict[str, str]]:
    """sparc-export with every precision, each one its verdict lines name as failed left out in turn
    (FP32 is needed by every backend, so its failure ends the search, as does a crash: exit code 1
    without a verdict line); returns (notes, {failed precision: why})."""
    notes: list[str] = []
    failed: dict[str, str] = {}
    precs = tuple(precisions)
    while precs:  # each pass leaves out at least one precision
        proc = _run(
            _export_cmd(checkpoint, out, recording, precs, backends), f"sparc-export {'+'.join(precs)}", log
        )
        (out.parent / f"sparc-export-{'+'.join(precs)}.log").write_text(proc.stdout + proc.stderr)
        from sparc.export.publish import EXIT_OK, EXIT_PARTIAL

        if proc.returncode in (EXIT_OK, EXIT_PARTIAL):  # published; a partial one without its failed rungs
            return notes, {**failed, **failed_precisions(proc.stdout, precs)}
        why = failed_precisions(proc.stdout, precs) if proc.returncode == 1 else {}
        said = "; ".join(f"{p}: {w}" for p, w in why.items()) or proc.stderr.strip()[-600:]
        notes.append(f"sparc-export --precision {' '.join(precs)} exited {proc.returncode}: {said[:600]}")
        log(f"  {notes[-1]}")
        failed.update(why)
        if not why or "fp32" in why:  # a crash, or FP32 itself failed: no precision to leave out
            break
        precs = tuple(p for p in precs if p not in why)
    raise PrepareError(
        f"sparc-export of {checkpoint} failed ({notes[-1] if notes else 'no precision left'}); see the logs "
        f"in {out.parent}, or run sparc-bench --quick-export for unvalidated FP32 graphs"
    )


def graph_export(
    checkpoint: Path,
    out: Path,
    overrides: dict,
    graphs: tuple[str, ...] = GRAPH_NAMES,
    link_from: Path | None = None,
    log=print,
) -> Path:
    """FP32 graphs of `checkpoint` with config `overrides` (e.g. max_radar_points, num_queries) through
    the export API, in a subprocess; graphs not in `graphs` are hard-linked (or copied) from the export
    `link_from`. Writes out/manifest.json and returns `out`."""
    spec = {
        "checkpoint": str(checkpoint),
        "out": str(out),
        "overrides": overrides,
        "graphs": list(graphs),
        "link_from": str(link_from) if link_from else None,
    }
    proc = _run(
        [sys.executable, "-m", "sparc.benchmarks.prepare", json.dumps(spec)],
        f"graph export {checkpoint.name} {overrides or ''} {'+'.join(graphs)}",
        log,
    )
    if proc.returncode != 0:
        raise PrepareError(f"graph export of {checkpoint} {overrides} failed: {proc.stderr[-3000:]}")
    return out


def ensure_sweep_export(
    cache: Path, checkpoint: Path, base_export: Path, overrides: dict, graphs: tuple[str, ...], log=print
) -> Path:
    """Cached `graph_export` of a scaling-sweep point (camera graph linked from `base_export`)."""
    tag = "-".join(f"{k}{v}" for k, v in sorted(overrides.items()))
    out = cache / "sweeps" / checkpoint.stem / tag
    if (out / "manifest.json").is_file():
        return out
    shutil.rmtree(out, ignore_errors=True)
    return graph_export(checkpoint, out, overrides, graphs, link_from=base_export, log=log)


# --- the subprocess side of graph_export ---------------------------------------------------------------


def _link_or_copy(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def _fit_state(state: dict, target: dict) -> dict:
    """The checkpoint's tensors, each one whose shape the overrides changed (e.g. the learned query
    embeddings when num_queries changes) tiled/cut to the new shape, so values stay plausible."""
    out = {}
    for k, t in target.items():
        src = state[k]
        if src.shape != t.shape and src.dim() == t.dim():
            reps = [-(-n // m) for n, m in zip(t.shape, src.shape)]  # ceil(n / m) copies per dim
            src = src.repeat(*reps)[tuple(slice(0, n) for n in t.shape)]
        out[k] = src
    return out


def _graph_export_main(spec: dict) -> None:
    import onnx
    import torch

    from sparc.checkpoint import checkpoint_sha256, load_model
    from sparc.export.graphs import export_graph
    from sparc.model import build_model
    from sparc.runtime.engine.manifest import Manifest
    from sparc.runtime.engine.manifest_write import write_manifest
    from sparc.spec import graph_specs

    torch.set_grad_enabled(False)
    model = load_model(spec["checkpoint"])
    if spec["overrides"]:
        state = model.state_dict()
        model = build_model(model.cfg.replace(**spec["overrides"]))
        model.load_state_dict(_fit_state(state, model.state_dict()))
    out = Path(spec["out"])
    tmp = out.parent / f".{out.name}.partial-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    specs = graph_specs(model.cfg, "fp32")
    for g in GRAPH_NAMES:
        dst = tmp / "fp32" / f"{g}.onnx"
        if g in spec["graphs"]:
            dst.parent.mkdir(parents=True, exist_ok=True)
            onnx.save(export_graph(model.stage(g), specs[g]), str(dst))
        else:
            _link_or_copy(Manifest.load(spec["link_from"]).graph_path(g, "fp32"), dst)
    write_manifest(
        tmp,
        cfg=model.cfg,
        graph_files={"fp32": {g: f"fp32/{g}.onnx" for g in GRAPH_NAMES}},
        checkpoint_path=str(Path(spec["checkpoint"]).resolve()),
        checkpoint_sha256=checkpoint_sha256(spec["checkpoint"]),
        validation={"note": "graph-only export for sparc-bench: not validated"},
        tools={"torch": torch.__version__, "onnx": onnx.__version__},
    )
    shutil.rmtree(out, ignore_errors=True)
    os.replace(tmp, out)


if __name__ == "__main__":
    _graph_export_main(json.loads(sys.argv[1]))
