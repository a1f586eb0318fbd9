"""The torch-compile backend of sparc-bench: torch.compile + bf16 autocast + channels_last.

One reduced tiny checkpoint and quick export (shared with conftest.py's run through the same cache), one
compiled worker for the module (the compile is the slow part: ~60 s of CPU with a warm inductor cache,
as the sparc ops' top-k tie check splits the graphs at 39 breaks; minutes cold); the fallback tests
replace torch.compile, so they compile nothing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from sparc.benchmarks import cli, ladder, prepare, report
from sparc.benchmarks.matrix import BenchConfig
from sparc.benchmarks.torch_backend import (
    CompiledTorchBackend,
    DynamoCounts,
    GraphCompile,
    make_torch_backend,
)
from sparc.benchmarks.worker import Worker
from sparc.export.validate import detection_match
from sparc.modules.fusion_decoder import FusionDecoder
from sparc.runtime.manifest import Manifest
from sparc.spec import GRAPH_NAMES, initial_state
from sparc.synth.frames import synthetic_frames

from .conftest import BENCH_ARGS

OVERRIDES = (BENCH_ARGS[BENCH_ARGS.index("--set") + 1],)  # the shared run's, so its cache is reused
# Detection-level agreement of a bf16 torch configuration with torch eager FP32: the export's
# DETECTION_TOLERANCE (its FP16 gate) with the centre distance bf16 allows (an 8-bit mantissa: ~0.4% of a
# coordinate, 0.2 m at 50 m, compounded over the decoder layers). torch-bf16 on this checkpoint, 3 frames:
# matched 96.7%, centre p95 0.42 m, score delta 2.4e-3.
BF16_DETECTION = {"matched": 0.9, "centre_m_p95": 0.5, "score": 0.02}


def _quiet(_msg: str) -> None:
    pass


@pytest.fixture(scope="module")
def bench_cache(request) -> Path:
    return Path(request.config.cache.mkdir("sparc_bench")) / prepare.source_key()


@pytest.fixture(scope="module")
def export(bench_cache) -> prepare.ExportInfo:
    ckpt = prepare.ensure_checkpoint(bench_cache, "tiny", OVERRIDES, reduced=True, log=_quiet)
    return prepare.ensure_export(bench_cache, "tiny", ckpt, bench_cache, ("fp32",), quick=True, log=_quiet)


@pytest.fixture(scope="module")
def manifest(export) -> Manifest:
    return Manifest.load(export.export_dir)


@pytest.fixture(scope="module")
def compiled_run(export, bench_cache) -> dict:
    """A torch-compile worker set up on the generated recording and one repeat of 2 frames:
    {"worker", "setup", "repeat"}."""
    recording = prepare.ensure_recording(bench_cache, scenes=1, frames=3, seed=4242, log=_quiet)
    config = {
        "backend": "torch",
        "mode": "compile",
        "precision": "bf16",
        "schedule": "sequential",
        "device": "cpu",
        "export_dir": str(export.export_dir),
        "data": str(recording),
        "version": cli.VERSION,
        "split": cli.SPLIT,
        "frames": 2,
        "warmup": 1,
    }
    worker = Worker()
    setup = worker.setup(config)
    return {"worker": worker, "setup": setup, "repeat": worker.repeat()}


def _chain(backend, cfg, seed: int = 1) -> list[dict]:
    """The decoder's outputs over 3 synthetic frames (a scene start, then frames with memory)."""
    state, out = initial_state(backend.specs["fusion_decoder"]), []
    for frame in synthetic_frames(cfg, 3, seed=seed):
        feeds = {**frame, **state}
        for g in GRAPH_NAMES:
            feeds.update(backend.run(g, feeds))
        state = {s_in: feeds[s_out] for s_in, s_out in backend.specs["fusion_decoder"].state_pairs()}
        out.append(feeds)
    return out


def _assert_bf16_agreement(backend, manifest: Manifest) -> None:
    eager = make_torch_backend(manifest, "eager")
    d = detection_match(manifest.config, _chain(eager, manifest.config), _chain(backend, manifest.config), "")
    assert d["detections"] > 0
    assert d["matched"] >= BF16_DETECTION["matched"], d
    assert d["centre_m_p95"] <= BF16_DETECTION["centre_m_p95"], d
    assert d["score_delta_max"] <= BF16_DETECTION["score"], d


@pytest.mark.slow  # the compile (see the module docstring)
def test_torch_compile_detections_match_torch_eager_within_the_bf16_tolerance(compiled_run, manifest):
    backend = compiled_run["worker"].backend
    assert all(r.compiled for r in backend.records.values())
    _assert_bf16_agreement(backend, manifest)


def test_torch_bf16_detections_match_torch_eager_within_the_bf16_tolerance(manifest):
    _assert_bf16_agreement(make_torch_backend(manifest, "bf16"), manifest)


@pytest.mark.slow
def test_the_warm_up_leaves_no_recompile_to_the_timed_frames(compiled_run):
    """The recording's frames (after the set-up warm-up on synthetic frames) compile nothing more."""
    record = compiled_run["repeat"]["describe"]["compile"]
    assert record["warmup_frames"] >= 2  # a scene start and a frame with memory
    assert record["recompiles_after_warmup"] == 0
    assert all(g["frames_compiled"] >= 1 and g["compile_s"] > 0 for g in record["graphs"].values())


def test_a_shape_change_after_the_warm_up_counts_as_a_recompile():
    f = torch.compile(lambda x: x * 2, backend="eager", dynamic=False)
    rec = GraphCompile()
    for n, warming in ((3, True), (4, False)):
        before = DynamoCounts.now()
        f(torch.ones(n))
        rec.add(before, DynamoCounts.now(), warming)
    assert (rec.frames_compiled, rec.recompiles, rec.recompiles_after_warmup) == (2, 1, 1)
    assert rec.recompile_reasons and "size" in rec.recompile_reasons[0]


@pytest.mark.slow
def test_the_row_and_report_name_the_compile_time_and_recompiles(compiled_run, export):
    c = BenchConfig("tiny", "torch-compile", "bf16", "sequential")
    res = {"config": c, "verdict": ladder.verdict(c, export), **compiled_run}
    row = cli.make_row({**res, "repeats": [compiled_run["repeat"]]}, export, {}, [], None)
    record = row["compile"]
    assert report.check_schema(record, report.COMPILE) == []
    (line,) = [x for x in report.compile_lines([row]) if x.startswith("- ")]
    assert line.startswith(f"- {c.label}: mode default; compile {record['compile_s']:,.1f} s")
    assert f"{record['recompiles_after_warmup']} in the repeats" in line
    assert "every graph compiled" in line
    assert ladder.ran_as_text(row["ran_as"]) == "all torch/compile"


def _refuse(*args, **kwargs):
    raise RuntimeError("no working C++ compiler")


def test_a_torch_compile_error_runs_every_graph_eager_with_the_reason(manifest, monkeypatch):
    monkeypatch.setattr(torch, "compile", _refuse)
    backend = CompiledTorchBackend(manifest)
    graphs = backend.describe()["graphs"]
    assert {g: s["precision"] for g, s in graphs.items()} == dict.fromkeys(GRAPH_NAMES, "bf16")
    assert all("torch.compile: RuntimeError: no working C++ compiler" in s["reason"] for s in graphs.values())
    (line,) = [
        x
        for x in report.compile_lines([{"label": "x", "compile": backend.compile_record()}])
        if x[:2] == "- "
    ]
    assert "fell back to eager bf16: camera_backbone (torch.compile: RuntimeError" in line


def test_a_fallen_back_graph_computes_what_torch_bf16_computes(manifest, monkeypatch):
    monkeypatch.setattr(torch, "compile", _refuse)
    fell = _chain(CompiledTorchBackend(manifest), manifest.config)
    bf16 = _chain(make_torch_backend(manifest, "bf16"), manifest.config)
    for a, b in zip(fell, bf16):
        for name in ("scores", "labels", "boxes", "box_valid"):
            np.testing.assert_array_equal(a[name], b[name])


class _Broken(torch.nn.Module):
    def forward(self, *args):
        raise RuntimeError("inductor: C++ compile failed")


def test_a_compiled_call_that_fails_falls_back_for_that_graph_only(manifest, monkeypatch):
    """torch.compile is lazy: the error comes at the first call (here the decoder's, at set-up)."""
    monkeypatch.setattr(torch, "compile", lambda m, **k: _Broken() if isinstance(m, FusionDecoder) else m)
    backend = CompiledTorchBackend(manifest)
    plan = {g: (s["precision"], s["reason"]) for g, s in backend.describe()["graphs"].items()}
    assert plan["camera_backbone"][0] == plan["radar_encoder"][0] == "compile"
    assert plan["fusion_decoder"][0] == "bf16"
    assert "compiling at set-up: RuntimeError: inductor: C++ compile failed" in plan["fusion_decoder"][1]
    assert ladder.ran_as(backend.describe())["fusion_decoder"] == "torch/bf16"
