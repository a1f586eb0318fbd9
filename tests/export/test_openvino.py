"""The yaw decoding as the exporter writes it, compiled by OpenVINO on whatever CPU runs the suite: no
IsNaN guard in the graph, and torch.atan2 to float rounding over every quadrant and the signed zeros."""

from __future__ import annotations

import contextlib
import io
import logging
import warnings

import numpy as np
import pytest
import torch

from sparc.export.graphs import optimize
from sparc.modules.head import atan2

ov = pytest.importorskip("openvino", reason="the openvino extra is not installed")


class _Yaw(torch.nn.Module):
    def forward(self, code: torch.Tensor) -> torch.Tensor:  # (Q, 2): sin, cos
        return atan2(code[:, 0:1], code[:, 1:2])


def _codes() -> torch.Tensor:
    v = torch.tensor([0.0, -0.0, 1e-30, -1e-30, 0.5, -0.5, 1.0, -1.0, 3.0, -3.0])
    y, x = torch.meshgrid(v, v, indexing="ij")
    rand = torch.randn(2000, 2, generator=torch.Generator().manual_seed(0))
    return torch.cat([torch.stack([y.reshape(-1), x.reshape(-1)], 1), rand])  # (Q, 2)


def _exported(code: torch.Tensor):
    logging.getLogger("torch.onnx").setLevel(logging.ERROR)
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")
        program = torch.onnx.export(
            _Yaw(), (code,), dynamo=True, opset_version=18, input_names=["code"], output_names=["yaw"]
        )
    optimize(program.model)
    return program.model_proto


def test_exported_yaw_is_torch_atan2_on_openvino_on_this_cpu():
    from sparc.runtime.engine.backends.openvino_graph import compile_config

    code = _codes()
    model = _exported(code)
    assert "IsNaN" not in {n.op_type for n in model.graph.node}
    core = ov.Core()
    compiled = core.compile_model(
        core.read_model(model.SerializeToString()), "CPU", compile_config("fp32", 2)
    )
    got = compiled({"code": code.numpy()})[compiled.outputs[0]]
    want = torch.atan2(code[:, 0:1], code[:, 1:2]).numpy()
    assert float(np.abs(got - want).max()) <= 4.8e-7


def test_bf16_on_a_cpu_without_native_bf16_is_recorded_not_validated_and_not_run(monkeypatch):
    import sparc.runtime.engine.backends.openvino as backend
    from sparc.export.openvino import validate_openvino
    from sparc.spec import GRAPH_NAMES

    def never(*args, **kwargs):
        raise AssertionError("a bf16 run on a CPU that computes it in f32")

    monkeypatch.setattr("sparc.runtime.engine.backends.base.native_bf16", lambda: False)
    monkeypatch.setattr(backend, "OV_PRECISIONS", ("bf16",))
    monkeypatch.setattr(backend, "validation_runner", never)
    printed = []
    records = validate_openvino(None, {}, [], None, log=printed.append)
    assert {g: r["bf16"]["passed"] for g, r in records.items()} == dict.fromkeys(GRAPH_NAMES, None)
    assert "native bf16" in records["fusion_decoder"]["bf16"]["worst"] and len(printed) == 1
