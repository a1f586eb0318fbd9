"""OpenVINO bf16 of a geometry graph: its weight GEMMs in bf16, every other node in f32."""

from __future__ import annotations

import numpy as np
import pytest

from sparc.runtime.engine.backends.base import native_bf16
from sparc.runtime.engine.backends.openvino_graph import compile_config
from sparc.runtime.engine.backends.openvino_precision import (
    MIN_WEIGHT,
    weight_gemms_in_bf16,
    weight_gemms_only,
)

openvino = pytest.importorskip("openvino", reason="the openvino extra is not installed")

ROWS, C = 32, 128  # C * C >= MIN_WEIGHT: the projection is a bf16 GEMM; a 3 x C embedding is not
assert C * C >= MIN_WEIGHT > 3 * C


def _attention_model():
    """x [ROWS, 3] -> a small embedding (3 x C) -> projection (C x C) -> softmax(q q^T) q: one weight
    GEMM to convert, one small-weight MatMul and two activation MatMuls to leave. Outputs "out", "proj"."""
    import openvino.opset13 as ops

    rng = np.random.default_rng(0)
    x = ops.parameter([ROWS, 3], np.float32, name="x")
    emb = ops.matmul(x, ops.constant(rng.standard_normal((3, C)).astype(np.float32)), False, False)
    proj = ops.matmul(emb, ops.constant(rng.standard_normal((C, C)).astype(np.float32) / C**0.5), False, True)
    proj.output(0).get_tensor().set_names({"proj"})
    attn = ops.softmax(ops.matmul(proj, proj, False, True), 1)
    out = ops.matmul(attn, proj, False, False)
    out.output(0).get_tensor().set_names({"out"})
    return openvino.Model([out, proj], [x])


def _runtime_precisions(compiled) -> list[tuple[str, str]]:
    info = [n.get_rt_info() for n in compiled.get_runtime_model().get_ops()]
    return [(i["layerType"].astype(str), i["runtimePrecision"].astype(str)) for i in info]


def test_only_matmuls_with_a_large_constant_weight_are_converted():
    assert weight_gemms_in_bf16(_attention_model()) == 1


def test_graph_output_names_survive_the_rewrite():
    model = _attention_model()
    weight_gemms_in_bf16(model)
    compiled = openvino.Core().compile_model(model, "CPU", {"INFERENCE_PRECISION_HINT": "f32"})
    assert {"out", "proj"} <= {n for o in compiled.outputs for n in o.get_names()}


def test_weight_gemm_graphs_compile_at_the_f32_hint_under_bf16():
    assert compile_config("bf16", 2, "fusion_decoder")["INFERENCE_PRECISION_HINT"] == "f32"
    assert compile_config("bf16", 2, "camera_backbone")["INFERENCE_PRECISION_HINT"] == "bf16"
    assert weight_gemms_only("radar_encoder", "bf16") and not weight_gemms_only("radar_encoder", "fp32")


@pytest.mark.skipif(not native_bf16(), reason="this CPU has no native bf16 (AVX512-BF16 or AMX)")
def test_the_weight_gemm_runs_in_bf16_and_the_attention_in_f32():
    model = _attention_model()
    weight_gemms_in_bf16(model)
    compiled = openvino.Core().compile_model(model, "CPU", {"INFERENCE_PRECISION_HINT": "f32"})
    ran = _runtime_precisions(compiled)
    assert ("FullyConnected", "bf16") in ran
    assert ("MatMul", "bf16") not in ran and ("Softmax", "bf16") not in ran


def test_the_rewritten_graph_stays_within_bf16_rounding_of_f32():
    core, x = openvino.Core(), np.random.default_rng(1).standard_normal((ROWS, 3)).astype(np.float32)
    outs = []
    for rewrite in (False, True):
        model = _attention_model()
        if rewrite:
            weight_gemms_in_bf16(model)
        compiled = core.compile_model(model, "CPU", {"INFERENCE_PRECISION_HINT": "f32"})
        outs.append(compiled({"x": x})["proj"])
    scale = np.abs(outs[0]).max()
    assert np.abs(outs[1] - outs[0]).max() <= 2**-6 * scale
