"""The export tests' shared reduced tiny: one checkpoint and its default export (FP32 + FP16), traced once.

Tests of what the pipeline does after tracing (a reduced precision, a failed rung) load the FP32 graphs
of that export instead of tracing the same checkpoint again (`reuse_fp32_graphs`): torch.onnx's tracing
is ~15 s of a ~25 s export on 2 cores, and the shared export itself traces every graph."""

from __future__ import annotations

import contextlib
from pathlib import Path

import onnx
import pytest
import torch

from sparc.checkpoint import save_model
from sparc.config import reduced_config
from sparc.model import build_model


@pytest.fixture(scope="session")
def shared_checkpoint(tmp_path_factory) -> Path:
    """A reduced tiny with 2 decoder layers, seeded weights (seed 0)."""
    torch.manual_seed(0)
    model = build_model(reduced_config("tiny", num_decoder_layers=2))
    return save_model(tmp_path_factory.mktemp("ckpt") / "tiny.pt", model)


@pytest.fixture(scope="session")
def shared_export(shared_checkpoint, tmp_path_factory) -> tuple[int, Path, list[str]]:
    """(exit code, export folder, console lines) of the default export of `shared_checkpoint`."""
    from sparc.export.pipeline import ExportOptions, run

    out, console = tmp_path_factory.mktemp("export") / "tiny", []
    code = run(ExportOptions(checkpoint=str(shared_checkpoint), out_dir=str(out)), log=console.append)
    return code, out, console


@contextlib.contextmanager
def reuse_fp32_graphs(export_dir: Path):
    """Within: the export's tracing step (build.export_graph) returns EXPORT_DIR's FP32 graph of the
    stage instead of tracing it; only for a checkpoint equal to the one EXPORT_DIR was made from."""
    import sparc.export.build as build

    def load(module, spec, **kw):
        return onnx.load(str(export_dir / "fp32" / f"{spec.name}.onnx"))

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(build, "export_graph", load)
        yield
